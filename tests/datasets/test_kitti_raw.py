"""KITTI raw: tracklets, the object <-> raw mapping, timestamps and drives (a fake drive layout,
as only the tracklets of drive 0001 are on disk)."""

from __future__ import annotations

import shutil
from collections import Counter
from datetime import UTC, datetime

import numpy as np
import pytest

from gadet.datasets.errors import DataFormatError, FrameNotFoundError
from gadet.datasets.kitti.calib import read_calib, write_raw_calib
from gadet.datasets.kitti.convert import boxes_camera_to_lidar
from gadet.datasets.kitti.labels import read_label
from gadet.datasets.kitti.object import write_velodyne
from gadet.datasets.kitti.raw import (
    STATE_INTERPOLATED,
    STATE_LABELED,
    KittiRawDrive,
    drive_folder_name,
    parse_timestamp,
    read_object_raw_mapping,
    read_timestamps,
    read_tracklets,
    tracklet_labels_at,
)

DRIVE = "2011_09_26_drive_0001_sync"


@pytest.fixture(scope="module")
def tracklet_path(kitti_raw):
    return kitti_raw / "2011_09_26" / DRIVE / "tracklet_labels.xml"


@pytest.fixture(scope="module")
def tracklets(tracklet_path):
    return read_tracklets(tracklet_path)


def test_tracklet_counts(tracklets):
    assert len(tracklets) == 15
    assert sum(len(t) for t in tracklets) == 572
    assert Counter(t.object_type for t in tracklets) == {"Car": 12, "Cyclist": 2, "Tram": 1}
    states = Counter(np.concatenate([t.state for t in tracklets]).tolist())
    assert states == {STATE_LABELED: 177, STATE_INTERPOLATED: 395}
    frames = np.concatenate([t.frames for t in tracklets])
    assert frames.min() == 0 and frames.max() == 107
    assert [t.track_id for t in tracklets] == list(range(15))


def test_first_pose_by_hand(tracklets):
    t = tracklets[0]
    assert (t.object_type, t.first_frame) == ("Car", 0)
    assert (t.h, t.w, t.l) == (2.1672349, 1.7057118, 4.3293562)
    assert len(t) == 14 and t.finished
    np.testing.assert_array_equal(t.translation[0], [25.212516037456261, 8.6033915444744817,
                                                      -1.7921571450416216])
    assert t.rotation[0, 2] == -3.1842001424562025
    assert (t.state[0], t.occlusion[0], t.occlusion_kf[0], t.truncation[0]) == (2, 0, 1, 0)
    assert t.amt_border_r[0] == 1 and t.amt_border_kf[0] == -1
    box = t.boxes()[0]
    expected = [25.212516, 8.603392, -1.7921571 + 2.1672349 / 2, 4.3293562, 1.7057118, 2.1672349,
                -3.1842001424562025 + 2 * np.pi]  # yaw wrapped to [-pi, pi)
    np.testing.assert_allclose(box, expected, rtol=1e-6)


def test_mapping(kitti_raw):
    mapping = read_object_raw_mapping(kitti_raw / "devkit")
    assert len(mapping) == 7481
    assert (mapping[45].date, mapping[45].drive, mapping[45].frame) == ("2011_09_26", DRIVE, 21)
    assert mapping[2364].frame == 1 and mapping[2364].object_id == "002364"
    ours = [r for r in mapping if r.date == "2011_09_26" and r.drive == DRIVE]
    assert len(ours) == 51
    # Other dates have a drive 0001 as well: the date must be matched too.
    assert len([r for r in mapping if r.drive_number == "0001"]) > 51


def test_292_objects_match_their_tracklet_boxes(kitti_raw, tracklets, kitti_labels_calib):
    mapping = read_object_raw_mapping(kitti_raw / "devkit")
    worst = np.zeros(4)
    n = 0
    for ref in (r for r in mapping if r.date == "2011_09_26" and r.drive == DRIVE):
        objects = [o for o in read_label(kitti_labels_calib / "label_2" / f"{ref.object_id}.txt")
                   if o.type != "DontCare"]
        calib = read_calib(kitti_labels_calib / "calib" / f"{ref.object_id}.txt")
        boxes = boxes_camera_to_lidar(objects, calib).astype(np.float64)
        at = tracklet_labels_at(tracklets, ref.frame)
        for obj, box in zip(objects, boxes, strict=True):
            same = np.array([name == obj.type for name in at.names], bool)
            assert same.any(), (ref, obj.type)
            cand = at.boxes[same].astype(np.float64)
            bev = np.hypot(cand[:, 0] - box[0], cand[:, 1] - box[1])
            t = cand[bev.argmin()]
            yaw = abs(np.angle(np.exp(1j * (t[6] - box[6]))))
            worst = np.maximum(worst, [bev.min(), abs(t[2] - box[2]), abs(t[3] - box[3]), yaw])
            n += 1
    assert n == 292
    assert worst[0] <= 0.031 and worst[1] <= 0.008 and worst[2] <= 0.005 and worst[3] <= 0.005


def _line_of(text: str, needle: str) -> int:
    return text[: text.index(needle)].count("\n") + 1


def test_pose_count_differs_from_count(tracklet_path, tmp_path):
    text = tracklet_path.read_text()
    bad = text.replace("<count>14</count>", "<count>13</count>", 1)
    (tmp_path / "t.xml").write_text(bad)
    line = _line_of(bad, "<count>13</count>")
    with pytest.raises(DataFormatError, match=rf"t\.xml:{line}: <poses> says <count>13</count> "
                                              r"but holds 14 items"):
        read_tracklets(tmp_path / "t.xml")


def test_tracklet_count_and_bad_field(tracklet_path, tmp_path):
    text = tracklet_path.read_text()
    (tmp_path / "a.xml").write_text(text.replace("<count>15</count>", "<count>16</count>", 1))
    with pytest.raises(DataFormatError, match=r"a\.xml:5: <tracklets> says <count>16"):
        read_tracklets(tmp_path / "a.xml")
    bad = text.replace("<tx>23.865835133576148</tx>", "<tx>2x</tx>", 1)
    (tmp_path / "b.xml").write_text(bad)
    with pytest.raises(DataFormatError, match=rf"b\.xml:{_line_of(bad, '<tx>2x')}: .*'2x'"):
        read_tracklets(tmp_path / "b.xml")
    (tmp_path / "c.xml").write_text(text[:5000])
    with pytest.raises(DataFormatError, match=r"c\.xml:\d+: malformed XML"):
        read_tracklets(tmp_path / "c.xml")


def test_entity_expansion_bomb_is_refused(tmp_path):
    lols = "".join(
        f'<!ENTITY lol{i} "{f"&lol{i - 1};" * 10}">\n' for i in range(1, 10)
    )
    bomb = (
        '<?xml version="1.0"?>\n<!DOCTYPE lolz [\n<!ENTITY lol0 "lol">\n' + lols + "]>\n"
        "<boost_serialization><tracklets><count>1</count><item><objectType>&lol9;</objectType>"
        "</item></tracklets></boost_serialization>\n"
    )
    (tmp_path / "bomb.xml").write_text(bomb)
    with pytest.raises(DataFormatError, match=r"bomb\.xml:\d+: refused unsafe XML"):
        read_tracklets(tmp_path / "bomb.xml")


def test_timestamps(tmp_path):
    expected = datetime(2011, 9, 26, 13, 2, 25, tzinfo=UTC).timestamp() + 0.964389445
    assert parse_timestamp("2011-09-26 13:02:25.964389445") == pytest.approx(expected, abs=1e-6)
    (tmp_path / "ts.txt").write_text("2011-09-26 13:02:25.5\n2011-09-26 13:02:25.6\n")
    np.testing.assert_allclose(np.diff(read_timestamps(tmp_path / "ts.txt")), [0.1], atol=1e-6)
    (tmp_path / "bad.txt").write_text("2011-09-26 13:02:25.5\n26/09/2011\n")
    with pytest.raises(DataFormatError, match=r"bad\.txt:2: expected 'YYYY-MM-DD"):
        read_timestamps(tmp_path / "bad.txt")


def test_drive_folder_name():
    assert drive_folder_name("2011_09_26", "0001") == DRIVE
    assert drive_folder_name("2011_09_26", 1) == DRIVE
    assert drive_folder_name("2011_09_26", DRIVE) == DRIVE
    with pytest.raises(ValueError):
        drive_folder_name("2011_09_26", "one")


@pytest.fixture()
def fake_drive(tmp_path, kitti_training, tracklet_path):
    """A KITTI raw layout for drive 0001 with 3 sweeps, written with the project's writers."""
    date_dir = tmp_path / "2011_09_26"
    drive_dir = date_dir / DRIVE
    (drive_dir / "velodyne_points" / "data").mkdir(parents=True)
    calib = read_calib(kitti_training / "calib" / "000000.txt")
    write_raw_calib(date_dir, calib)
    rng = np.random.default_rng(0)
    for i in range(3):
        points = rng.normal(size=(100 + i, 4)).astype(np.float32)
        write_velodyne(drive_dir / "velodyne_points" / "data" / f"{i:010d}.bin", points)
    (drive_dir / "velodyne_points" / "timestamps.txt").write_text(
        "2011-09-26 13:02:25.964389445\n2011-09-26 13:02:26.067700323\n"
        "2011-09-26 13:02:26.171028226\n"
    )
    shutil.copy(tracklet_path, drive_dir / "tracklet_labels.xml")
    return tmp_path, calib


def test_fake_drive_frames(fake_drive, tracklets):
    root, calib = fake_drive
    drive = KittiRawDrive(root, "2011_09_26", "0001")
    assert drive.frame_ids == ["0000000000", "0000000001", "0000000002"] and len(drive) == 3
    assert drive.calib == calib and len(drive.tracklets) == 15
    frame = drive[1]
    assert (frame.source, frame.drive, frame.frame_id, frame.fov) == ("kitti-raw", DRIVE,
                                                                      "0000000001", "360")
    assert frame.points.shape == (101, 4)
    expected = datetime(2011, 9, 26, 13, 2, 26, tzinfo=UTC).timestamp() + 0.067700323
    assert frame.timestamp_s == pytest.approx(expected, abs=1e-6)
    at = tracklet_labels_at(tracklets, 1)
    np.testing.assert_array_equal(frame.boxes, at.boxes)
    assert frame.names == at.names and len(frame.names) > 0
    # Every tracklet alive at frame 1 appears once, with its own id and pose box.
    alive = [t for t in tracklets if t.first_frame <= 1 < t.first_frame + len(t)]
    assert frame.meta.track_id.tolist() == [t.track_id for t in alive]
    np.testing.assert_array_equal(frame.boxes[0], alive[0].boxes()[1 - alive[0].first_frame])
    assert set(frame.meta.occlusion.tolist()) <= {0, 1, 2, 3}
    assert np.isnan(frame.meta.score).all() and frame.point_labels is None
    assert frame.extras["tracklet_state"].shape == (len(alive),)
    assert [f.frame_id for f in drive] == drive.frame_ids


def test_fake_drive_point_labels_and_missing_frame(fake_drive):
    root, _ = fake_drive
    drive_dir = root / "2011_09_26" / DRIVE
    (drive_dir / "labels").mkdir()
    labels = (np.arange(100, dtype=np.uint32) << 16) | 40
    labels.tofile(drive_dir / "labels" / "0000000000.label")
    np.zeros(5, np.uint32).tofile(drive_dir / "labels" / "0000000001.label")
    drive = KittiRawDrive(root, "2011_09_26", 1)
    np.testing.assert_array_equal(drive[0].point_labels, labels)
    with pytest.raises(DataFormatError, match=r"0000000001\.label: 5 point labels for 101"):
        drive[1]
    with pytest.raises(FrameNotFoundError, match="no frame '0000000007'"):
        drive["0000000007"]
    with pytest.raises(ValueError, match="out of range"):
        drive[3]


def test_fake_drive_without_tracklets_or_timestamps(fake_drive):
    root, _ = fake_drive
    drive_dir = root / "2011_09_26" / DRIVE
    (drive_dir / "tracklet_labels.xml").unlink()
    frame = KittiRawDrive(root, "2011_09_26", "0001")[0]
    assert frame.boxes.shape == (0, 7) and frame.names == ()
    (drive_dir / "velodyne_points" / "timestamps.txt").write_text("2011-09-26 13:02:25.9\n")
    with pytest.raises(DataFormatError, match="1 timestamps, but frames run to 2"):
        KittiRawDrive(root, "2011_09_26", "0001")
    with pytest.raises(DataFormatError, match="velodyne_points/data/"):
        KittiRawDrive(root, "2011_09_26", "0002")
