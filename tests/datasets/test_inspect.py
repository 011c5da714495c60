"""``python -m gadet.datasets inspect``: summaries of the real sample data."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from gadet.datasets.__main__ import main
from gadet.datasets.kitti.raw import read_tracklets

FULL_POINTS = [115384, 120268, 126891, 113110, 115976, 125086, 110089, 122798, 122555]


def _run(capsys, *argv) -> dict:
    assert main(["inspect", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_kitti_object_nine_frames(capsys, kitti_training):
    s = _run(capsys, "--format", "kitti-object", "--root", str(kitti_training.parent))
    t = s["splits"]["training"]
    assert (t["frames"], t["scans"], t["label_files"], t["calib_files"]) == (9, 9, 9, 9)
    assert t["points_per_frame"] == {"min": 110089, "median": 120268.0, "max": 126891,
                                     "total": sum(FULL_POINTS)}
    lines = [line.split()[0] for i in range(9)
             for line in (kitti_training / "label_2" / f"{i:06d}.txt").read_text().splitlines()]
    assert t["objects"] == len(lines) and t["objects_per_class"]["Pedestrian"] == lines.count(
        "Pedestrian")
    assert sum(t["objects_per_class"].values()) == t["objects"]


def test_kitti_object_full_label_set(capsys, kitti_labels_calib):
    s = _run(capsys, "--format", "kitti-object", "--root", str(kitti_labels_calib))
    t = s["splits"]["training"]
    assert t["frames"] == 7481 and t["scans"] == 0 and t["points_per_frame"] is None
    assert t["objects"] == 51865 and t["objects_per_class"]["Car"] == 28742
    assert list(t["objects_per_class"])[:2] == ["Car", "DontCare"]  # sorted by count


def test_kitti_raw_tracklets(capsys, kitti_raw):
    s = _run(capsys, "--format", "kitti-raw", "--root", str(kitti_raw))
    d = s["drives"]["2011_09_26_drive_0001_sync"]
    assert (d["tracklets"], d["poses"], d["poses_labelled"], d["poses_interpolated"]) == (
        15, 572, 177, 395)
    assert d["tracklets_per_class"] == {"Car": 12, "Cyclist": 2, "Tram": 1}
    tracklets = read_tracklets(kitti_raw / "2011_09_26" / "2011_09_26_drive_0001_sync"
                               / "tracklet_labels.xml")
    assert d["poses_per_class"]["Tram"] == sum(len(t) for t in tracklets if t.object_type == "Tram")
    assert d["frames"] == 0 and d["frames_with_tracklets"] == 108
    assert s["total"] == {"frames": 0, "tracklets": 15, "poses": 572}


def test_semantickitti_text(capsys, shared_data):
    assert main(["inspect", "--format", "semantickitti", "--root",
                 str(shared_data / "semantickitti")]) == 0
    out = capsys.readouterr().out
    assert "sequence 00: 3 frames (0 labelled)" in out
    assert "min 124,478  median 124,605  max 124,668" in out


def test_malformed_file_reports_path_and_line(capsys, tmp_path):
    (tmp_path / "label_2").mkdir()
    (tmp_path / "label_2" / "000000.txt").write_text("Car 0 0 0 1 2 3 4 1 1 1 1 1 1\n")
    assert main(["inspect", "--format", "kitti-object", "--root", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert f"{tmp_path / 'label_2' / '000000.txt'}:1: expected 15 or 16 columns" in err
    assert main(["inspect", "--format", "kitti-raw", "--root", str(tmp_path)]) == 1
    with pytest.raises(SystemExit):
        main(["inspect", "--format", "nuscenes", "--root", str(tmp_path)])


def test_module_entry_point(kitti_raw):
    result = subprocess.run(
        [sys.executable, "-m", "gadet.datasets", "inspect", "--format", "kitti-raw",
         "--root", str(kitti_raw), "--json"],
        capture_output=True, text=True, check=True, timeout=60,
    )
    assert json.loads(result.stdout)["total"]["poses"] == 572
