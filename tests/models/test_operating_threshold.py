"""The shipped weights' operating threshold: where it comes from and where it applies."""

import json
from pathlib import Path

import pytest

from gadet.models import pretrained

RECORD = Path(__file__).resolve().parents[2] / "bench" / "results" / "operating_point.json"


def test_the_threshold_is_the_one_the_held_out_synthetic_sweep_chose():
    record = json.loads(RECORD.read_text())
    assert record["chosen_threshold"] == pretrained.OPERATING_THRESHOLD
    assert record["budget"] == pretrained.UNMATCHED_BUDGET
    # the rule: the lowest threshold of the sweep whose unmatched boxes per frame are in budget
    within = [r["threshold"] for r in record["rows"]
              if r["unmatched_per_frame"] <= record["budget"]]
    assert min(within) == record["chosen_threshold"]
    # and recall only falls as the threshold rises
    recalls = [r["recall_bev50"] for r in record["rows"]]
    assert recalls == sorted(recalls, reverse=True)
    # never the real frames: the world is synthetic, with a seed the training drives did not use
    assert record["world"]["style"] == "kitti" and record["world"]["seed"] != 0


def test_the_default_threshold_is_the_shipped_weights_own(tmp_path):
    assert pretrained.default_score_threshold(None) == pretrained.OPERATING_THRESHOLD
    assert (pretrained.default_score_threshold(pretrained.PRETRAINED_CAR)
            == pretrained.OPERATING_THRESHOLD)
    assert pretrained.default_score_threshold(tmp_path / "mine.ckpt") == 0.0


@pytest.mark.parametrize("threshold", [-0.1, 1.0])
def test_a_threshold_outside_0_1_is_refused(threshold):
    from gadet.models.infer import CheckpointDetector

    with pytest.raises(ValueError, match="score_threshold must be in"):
        CheckpointDetector(pretrained.PRETRAINED_CAR, score_threshold=threshold)
