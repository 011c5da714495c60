"""Flip test-time augmentation: the mirrored view's boxes back in the cloud's frame, and the
fusion of the two views (gadet.models.infer), on hand-worked boxes."""

import math

import numpy as np
import pytest

from gadet.models.infer import fuse_flip_views, unflip_boxes

CAR = [3.9, 1.6, 1.5]


def box(x, y, yaw=0.0):
    return [x, y, -0.9, *CAR, yaw]


def test_unflip_mirrors_y_and_yaw():
    out = unflip_boxes(np.array([box(1.0, 2.0, 0.3), box(5.0, -1.0, -math.pi)], np.float32))
    np.testing.assert_allclose(out[0], box(1.0, -2.0, -0.3), atol=1e-6)
    assert out[1, 1] == 1.0 and out[1, 6] == pytest.approx(-math.pi)  # pi wraps to -pi


def test_pairs_keep_the_better_box_and_the_mean_score_unpaired_boxes_half():
    plain = (np.array([box(10.0, 0.0), box(20.0, 5.0)], np.float32),
             np.array([0.9, 0.6], np.float32), np.array([0, 0]))
    mirrored = (np.array([box(10.1, 0.0), box(30.0, -5.0), box(20.0, 5.0)], np.float32),
                np.array([0.7, 0.8, 0.5], np.float32), np.array([0, 0, 1]))
    boxes, scores, labels = fuse_flip_views(plain, mirrored)
    # the car at 10 m: both views (0.9, 0.7) -> 0.8, the plain view's box; the car at 30 m: the
    # mirrored view alone, 0.4; the one at 20 m: its mirrored twin is another class, so 0.3 and
    # 0.25 apart
    np.testing.assert_allclose(scores, [0.8, 0.4, 0.3, 0.25], atol=1e-6)
    np.testing.assert_allclose(boxes[0], box(10.0, 0.0))
    np.testing.assert_allclose(boxes[1], box(30.0, -5.0))
    assert labels.tolist() == [0, 0, 0, 1]


def test_a_box_pairs_once_and_never_within_its_own_view():
    # two plain boxes on one mirrored box: the better plain box takes it, the other stays alone;
    # the plain boxes overlap each other but come from the same view
    plain = (np.array([box(10.0, 0.0), box(10.2, 0.0)], np.float32),
             np.array([0.9, 0.8], np.float32), np.array([0, 0]))
    mirrored = (np.array([box(10.1, 0.0)], np.float32), np.array([0.6], np.float32),
                np.array([0]))
    _, scores, _ = fuse_flip_views(plain, mirrored)
    np.testing.assert_allclose(scores, [0.75, 0.4], atol=1e-6)
    empty = (np.zeros((0, 7), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64))
    assert len(fuse_flip_views(empty, empty)[0]) == 0
