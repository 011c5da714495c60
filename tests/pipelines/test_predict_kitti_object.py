"""Tests of ``gadet-predict --kitti-object`` (pipelines/predict.py, gadet.models.kitti_predict).

The tiny detector and its reference detections come from tests/pipelines/test_predict_mcap.py's
``drive`` fixture (``gadet-train predict`` on shards of the same scans). Here the scans become a
KITTI object folder with an identity-like calibration: the camera at the lidar, looking along +x,
a 200 px focal length in a 1242 x 375 image (144 degrees wide). With ``--fov full`` the boxes must
be the reference's, and with the default camera view exactly those whose centre or a corner is in
the image.
"""

from dataclasses import replace

import numpy as np
import pytest
from tests.pipelines.test_predict_mcap import drive  # noqa: F401 - the shared fixture

from gadet.datasets.kitti.calib import write_calib
from gadet.datasets.kitti.labels import read_label
from gadet.datasets.kitti.object import write_velodyne
from gadet.geometry.boxes import corners_3d
from gadet.models.cli import default_calib
from pipelines.predict import main

FOCAL_PX = 200.0


def _in_image(xyz: np.ndarray) -> np.ndarray:
    """(...,) bool for (..., 3) lidar points: in the image of :func:`_wide_calib`, where
    ``|y| / x < 621 / f`` and ``|z| / x < 187.5 / f``."""
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    return (x > 0) & (np.abs(y) * FOCAL_PX < 621 * x) & (np.abs(z) * FOCAL_PX < 187.5 * x)


def _wide_calib():
    calib = default_calib((1242, 375))
    p = calib.P2.copy()
    p[0, 0] = p[1, 1] = FOCAL_PX
    return replace(calib, P0=p, P1=p.copy(), P2=p.copy(), P3=p.copy())


@pytest.fixture(scope="module")
def kitti_folder(drive, tmp_path_factory):  # noqa: F811
    _, _, points, _ = drive
    root = tmp_path_factory.mktemp("kitti_object") / "training"
    for sub in ("velodyne", "calib", "label_2"):
        (root / sub).mkdir(parents=True)
    for i, p in enumerate(points):
        write_velodyne(root / "velodyne" / f"{i:06d}.bin", p)
        write_calib(root / "calib" / f"{i:06d}.txt", _wide_calib())
        (root / "label_2" / f"{i:06d}.txt").write_text("")
    return root


def test_full_view_gives_the_reference_boxes(drive, kitti_folder, tmp_path):  # noqa: F811
    _, ckpt, _, tables = drive
    out = tmp_path / "pred"
    assert main(["--kitti-object", str(kitti_folder.parent), "--out", str(out),
                 "--ckpt_path", str(ckpt), "--fov", "full", "--no-progress"]) == 0
    for i, ref in enumerate(tables):
        got = np.load(out / "boxes_lidar" / f"{i:06d}.npy")
        np.testing.assert_array_equal(got, ref)
        assert len(read_label(out / "label_2" / f"{i:06d}.txt")) == len(ref)
        assert (out / "bev" / f"{i:06d}.png").stat().st_size > 1000


def test_camera_view_keeps_the_boxes_in_the_image(drive, kitti_folder, tmp_path):  # noqa: F811
    _, ckpt, _, tables = drive
    out = tmp_path / "pred"
    assert main(["--kitti-object", str(kitti_folder), "--out", str(out),
                 "--ckpt_path", str(ckpt), "--no-pictures", "--no-progress"]) == 0
    kept_total = 0
    for i, ref in enumerate(tables):
        centre = _in_image(ref[:, :3])
        inside = centre | _in_image(corners_3d(ref[:, :7])).any(axis=1)
        got = np.load(out / "boxes_lidar" / f"{i:06d}.npy")
        np.testing.assert_array_equal(got, ref[inside])
        labels = read_label(out / "label_2" / f"{i:06d}.txt")
        assert [o.score for o in labels] == pytest.approx(ref[inside, 7].tolist(), abs=1e-4)
        kept_total += int(inside.sum())
    assert 0 < kept_total < sum(len(t) for t in tables)  # the filter did something
    assert not (out / "bev").exists()


def test_score_threshold_keeps_the_higher_scores(drive, kitti_folder, tmp_path, capsys):  # noqa: F811
    _, ckpt, _, tables = drive
    scores = np.concatenate([t[:, 7] for t in tables])
    threshold = float(np.median(scores))  # half of the reference boxes, whatever they score
    out = tmp_path / "pred"
    assert main(["--kitti-object", str(kitti_folder), "--out", str(out), "--ckpt_path",
                 str(ckpt), "--fov", "full", "--score-threshold", str(threshold),
                 "--no-pictures", "--no-progress"]) == 0
    kept = 0
    for i, ref in enumerate(tables):
        got = np.load(out / "boxes_lidar" / f"{i:06d}.npy")
        np.testing.assert_array_equal(got, ref[ref[:, 7] >= threshold])
        kept += len(got)
    assert 0 < kept < len(scores)
    assert f"{kept} detections scoring >= {threshold:g}" in capsys.readouterr().err
    assert main(["--kitti-object", str(kitti_folder), "--out", str(tmp_path / "o"),
                 "--ckpt_path", str(ckpt), "--score-threshold", "1.5"]) == 2


def test_missing_shipped_weights_name_the_path(kitti_folder, tmp_path, capsys, monkeypatch):
    import gadet.models.pretrained as pretrained

    monkeypatch.setattr(pretrained, "PRETRAINED_CAR", tmp_path / "nowhere" / "car.ckpt")
    assert main(["--kitti-object", str(kitti_folder), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'nowhere' / 'car.ckpt'}: the pretrained weights are not" in err
    assert "--ckpt_path" in err


def test_not_a_kitti_folder_is_exit_2_naming_it(drive, tmp_path, capsys):  # noqa: F811
    _, ckpt, _, _ = drive
    assert main(["--kitti-object", str(tmp_path), "--out", str(tmp_path / "o"),
                 "--ckpt_path", str(ckpt)]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "training") in err and "velodyne/" in err


def test_stripped_checkpoint_predicts_the_same_and_is_smaller(drive, kitti_folder, tmp_path):  # noqa: F811
    import torch

    from gadet.models.pretrained import KEPT_KEYS, strip_checkpoint

    _, ckpt, _, tables = drive
    small = strip_checkpoint(ckpt, tmp_path / "small.ckpt")
    assert small.stat().st_size < ckpt.stat().st_size
    assert set(torch.load(small, weights_only=True)) <= set(KEPT_KEYS)
    out = tmp_path / "pred"
    assert main(["--kitti-object", str(kitti_folder), "--out", str(out), "--ckpt_path",
                 str(small), "--fov", "full", "--no-pictures", "--no-progress"]) == 0
    for i, ref in enumerate(tables):
        np.testing.assert_array_equal(np.load(out / "boxes_lidar" / f"{i:06d}.npy"), ref)


def test_labels_as_detections_score_full_recall_on_real_frames(kitti_training, tmp_path):
    """The 9 real frames' own Car labels, written as detections (distinct scores), find every
    target at 0.7 and leave nothing unmatched. Their official AP is the devkit's ceiling on so few
    labels: its R40 sampling moves one recall step (1/40) per true positive, so n valid labels
    fill n - 1 of the 40 points: (5 - 1) / 40 = 10 % easy, (11 - 1) / 40 = 25 % moderate."""
    from gadet.datasets.kitti.labels import write_label
    from gadet.datasets.kitti.object import KittiObjectDataset
    from gadet.models.kitti_predict import score_kitti_object

    ds = KittiObjectDataset(kitti_training, crop_fov=False)
    (tmp_path / "label_2").mkdir()
    (tmp_path / "boxes_lidar").mkdir()
    k = 0
    for fid in ds.frame_ids:
        f = ds[fid]
        cars = [i for i, n in enumerate(f.names) if n == "Car"]
        rows = [o for o in ds.read_objects(fid) if o.type == "Car"]
        scores = 1.0 - 0.01 * (k + np.arange(len(rows)))
        k += len(rows)
        write_label(tmp_path / "label_2" / f"{fid}.txt",
                    [replace(o, score=float(s)) for o, s in zip(rows, scores, strict=True)])
        table = np.zeros((len(cars), 9), np.float32)
        table[:, :7], table[:, 7] = f.boxes[cars], scores
        np.save(tmp_path / "boxes_lidar" / f"{fid}.npy", table)
    score = score_kitti_object(tmp_path, kitti_training, ["Car"])
    r = score.recall
    assert r.n_frames == 9 and r.n_targets == 13  # the independent tool counts 13 too
    assert r.recall(0.7) == 1.0 and r.n_unmatched == 0
    assert score.ap["bev@0.7"]["easy"] == pytest.approx(100 * 4 / 40)
    assert score.ap["bev@0.7"]["moderate"] == pytest.approx(100 * 10 / 40)
    assert score.ap["3d@0.5"]["hard"] == pytest.approx(100 * 10 / 40)


def test_stripped_checkpoint_names_no_init_path(tmp_path):
    import torch

    from gadet.models.pretrained import strip_checkpoint

    src = tmp_path / "full.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(2)}, "optimizer_states": [{}],
                "hyper_parameters": {"seed": 0, "init_from": "/home/someone/runs/a.ckpt"}}, src)
    kept = torch.load(strip_checkpoint(src, tmp_path / "small.ckpt"), weights_only=True)
    assert kept["hyper_parameters"] == {"seed": 0, "init_from": None}
    assert "optimizer_states" not in kept and torch.equal(kept["state_dict"]["w"], torch.zeros(2))
    # the shipped weights name none either
    from gadet.models.pretrained import PRETRAINED_CAR

    shipped = torch.load(PRETRAINED_CAR, weights_only=True)["hyper_parameters"]
    assert shipped.get("init_from") is None
