"""Tests of validation's protocol choice: the KITTI protocol on KITTI object frames.

The real frames are the 9 shared KITTI object training frames (``kitti_training``), written into
a shard the way the build writes samples (:func:`gadet.datasets.shards.frame_to_sample`).
"""

import math

import numpy as np
import pytest
import webdataset as wds
import yaml
from tests.models.test_cli import CAR, TINY_MODEL

from gadet.datasets.kitti.object import KittiObjectDataset
from gadet.datasets.shards import frame_to_sample, sample_to_frame
from gadet.models.cli import main
from gadet.models.data.encoder import frame_info
from gadet.models.lit import _evaluate_360, _evaluate_kitti, validation_metrics

DIFFICULTIES = ("easy", "moderate", "hard")


@pytest.fixture(scope="module")
def kitti_frames(kitti_training):
    """The 9 real frames as the stream decodes them from a shard."""
    dataset = KittiObjectDataset(kitti_training)
    return [sample_to_frame(frame_to_sample(frame)) for frame in dataset]


def _record(frame, pred_boxes, pred_scores):
    return {
        "gt_boxes": np.zeros((0, 7), np.float32), "gt_classes": np.zeros(0, np.int64),
        "points": np.zeros((0, 4), np.float32), "pred_boxes": pred_boxes,
        "pred_scores": pred_scores, "pred_labels": np.zeros(len(pred_boxes), np.int64),
        "info": frame_info(frame),
    }


def test_the_ground_truth_given_back_scores_the_devkits_numbers(kitti_frames):
    # The evaluator's documented devkit figures for this set: Car 3D AP R40 10 / 25 / 25 and
    # R11 18.18 / 27.27 / 27.27 (5 TPs easy, 11 moderate and hard, under 41 thresholds); the
    # logged values keep 4 decimals.
    records = []
    for frame in kitti_frames:
        car = np.array([n == "Car" for n in frame.names], bool)
        records.append(_record(frame, frame.boxes[car], np.ones(int(car.sum()), np.float32)))
    metrics = validation_metrics(_evaluate_kitti(records, ["Car"]))
    got = [metrics[f"Car/3d_R40/{d}"] for d in DIFFICULTIES]
    np.testing.assert_allclose(got, [10.0, 25.0, 25.0], atol=1e-6)
    got = [metrics[f"Car/3d_R11/{d}"] for d in DIFFICULTIES]
    np.testing.assert_allclose(got, [100 * 2 / 11, 100 * 3 / 11, 100 * 3 / 11], atol=1e-4)
    np.testing.assert_allclose([metrics[f"Car/bev_R40/{d}"] for d in DIFFICULTIES],
                               [10.0, 25.0, 25.0], atol=1e-6)
    # the 2D boxes of the predictions come from the calib's projection, clipped to each image
    assert {f"Car/bbox_R40/{d}" for d in DIFFICULTIES} <= set(metrics)
    assert {f"Car/aos_R40/{d}" for d in DIFFICULTIES} <= set(metrics)


def test_no_detections_score_zero_and_dontcare_is_no_object(kitti_frames):
    records = [_record(f, np.zeros((0, 7), np.float32), np.zeros(0, np.float32))
               for f in kitti_frames]
    assert sum(len(r["info"].dontcare_2d) for r in records) > 0
    assert all("DontCare" not in r["info"].names for r in records)
    metrics = validation_metrics(_evaluate_kitti(records, ["Car"]))
    assert metrics["Car/3d_R40/moderate"] == 0.0


def test_raw_and_synthetic_frames_keep_the_360_bins(kitti_frames):
    frame = kitti_frames[1]
    record = _record(frame, np.zeros((0, 7), np.float32), np.zeros(0, np.float32))
    record["info"] = None  # a batch without frame info (synthetic drives written by hand)
    assert _evaluate_kitti([record], ["Car"]) is None
    names = validation_metrics(_evaluate_360([record], ["Car"]))
    assert "Car/bev@0.7_R40/distance_easy" in names
    assert not any(n.endswith(("/easy", "/moderate", "/hard")) for n in names)


@pytest.fixture(scope="module")
def kitti_shard_config(kitti_frames, tmp_path_factory):
    root = tmp_path_factory.mktemp("kitti_val")
    shard = root / "val-000000.tar"
    with wds.TarWriter(str(shard)) as sink:
        for frame in kitti_frames[:3]:
            sink.write(frame_to_sample(frame))
    cfg = {
        "data": {
            "val_shards": str(shard),
            "transform": {
                "grid": {"x_min_m": 0.0, "x_max_m": 40.0, "y_min_m": -20.0, "y_max_m": 20.0,
                         "cell_size_m": 0.4},
                "classes": ["Car"], "anchor_sizes": {"Car": list(CAR)},
            },
            "loader": {"batch_size": 1, "num_workers": 0},
            "augment": None,
        },
        "model": {**TINY_MODEL, "roi": {**TINY_MODEL["roi"], "score_threshold": 0.0}},
        "trainer": {"accelerator": "cpu", "devices": 1, "logger": False,
                    "enable_progress_bar": False, "enable_model_summary": False},
    }
    path = root / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return root, path


@pytest.mark.slow
def test_validate_on_kitti_object_shards_logs_the_kitti_difficulties(kitti_shard_config):
    root, cfg = kitti_shard_config
    cli = main(["validate", "--config", str(cfg), f"--trainer.default_root_dir={root}"])
    logged = set(cli.trainer.logged_metrics)
    for metric in ("bbox", "bev", "3d", "aos"):
        for recall in ("R11", "R40"):
            for d in DIFFICULTIES:
                assert f"val/Car/{metric}_{recall}/{d}" in logged
    assert "val/recall_bev50" in logged
    assert not any("distance_" in k or "points_" in k for k in logged)
    for key in logged:
        value = float(cli.trainer.logged_metrics[key])
        assert math.isfinite(value) and value >= 0.0
