"""Tests of gadet.datasets.evaluation.recall against hand-worked frames."""

import math

import numpy as np
import pytest

from gadet.datasets.evaluation.recall import RecallFrame, Region, region_recall


def _box(x, y, l=4.0, w=2.0, yaw=0.0):
    return [x, y, -1.0, l, w, 1.5, yaw]


def _points_in(box, n=5):
    x, y, z = box[:3]
    return np.array([[x, y, z, 0.5]] * n, np.float32)


def test_hand_worked_frame():
    gt = np.array([
        _box(10, 0),          # found by an exact box: IoU 1
        _box(20, 5),          # a shifted box: IoU (3 x 2) / (16 - 6) = 0.6, found at 0.5 only
        _box(30, -5),         # no points: not a target
        _box(50, 0),          # beyond 40 m: not a target
        _box(15, -8),         # a Van: not a target, but a vehicle for the unmatched count
    ], np.float64)
    names = ["Car", "Car", "Car", "Car", "Van"]
    points = np.concatenate([_points_in(gt[0]), _points_in(gt[1]), _points_in(gt[3]),
                             _points_in(gt[4])])
    pred = np.array([
        _box(10, 0),          # matches gt 0
        _box(21, 5),          # matches gt 1 at 0.6
        _box(15, -8),         # on the van: matched, not unmatched
        _box(25, 12),         # on nothing: unmatched
        _box(45, 0),          # outside the region: not counted at all
    ], np.float64)
    frame = RecallFrame(points=points, gt_boxes=gt, gt_names=names, pred_boxes=pred,
                        pred_names=["Car"] * 5)
    r = region_recall([frame, frame])
    assert r.n_frames == 2 and r.n_targets == 4 and r.n_detections == 8
    assert r.found == {0.5: 4, 0.7: 2}
    assert r.recall(0.5) == 1.0 and r.recall(0.7) == 0.5
    assert r.n_unmatched == 2 and r.unmatched_per_frame == 1.0
    assert r.as_dict()["recall_bev70"] == 0.5


def test_other_classes_and_rotation():
    gt = np.array([_box(10, 0)], np.float64)
    # the same footprint turned by pi is the same box in BEV; a Pedestrian box does not count
    pred = np.array([_box(10, 0, yaw=math.pi), _box(10, 0)], np.float64)
    frame = RecallFrame(points=_points_in(gt[0]), gt_boxes=gt, gt_names=["Car"],
                        pred_boxes=pred, pred_names=["Car", "Pedestrian"])
    r = region_recall([frame], ious=(0.9,))
    assert r.found == {0.9: 1} and r.n_detections == 1 and r.n_unmatched == 0


def test_min_points_and_region():
    gt = np.array([_box(5, 20)], np.float64)   # 20 m to the side: outside (0..40, -16..16)
    frame = RecallFrame(points=_points_in(gt[0], 1), gt_boxes=gt, gt_names=["Car"],
                        pred_boxes=gt, pred_names=["Car"])
    assert region_recall([frame]).n_targets == 0
    wide = Region(x_m=(0.0, 40.0), y_m=(-25.0, 25.0))
    assert region_recall([frame], region=wide).n_targets == 1
    assert region_recall([frame], region=wide, min_points=2).n_targets == 0
    empty = region_recall([])
    assert math.isnan(empty.recall(0.5)) and math.isnan(empty.unmatched_per_frame)


def test_shifted_box_iou_is_the_hand_worked_value():
    from gadet.geometry.boxes import iou_bev

    a, b = np.array([_box(20, 5)]), np.array([_box(21, 5)])
    assert float(iou_bev(a, b)[0, 0]) == pytest.approx(6 / 10)


def test_in_dontcare_is_more_than_half_of_the_detections_own_box():
    from gadet.datasets.evaluation.recall import in_dontcare

    det = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [3, 3, 3, 8]], np.float64)  # areas 100, 0
    region = np.array([[5, 0, 20, 10]], np.float64)  # holds half of the first box: not more
    np.testing.assert_array_equal(in_dontcare(det, region), [False, False, False])
    region = np.array([[30, 30, 40, 40], [4, 0, 20, 10]], np.float64)  # 60 % in the second
    np.testing.assert_array_equal(in_dontcare(det, region), [True, True, False])
    assert in_dontcare(det, np.zeros((0, 4))).tolist() == [False] * 3


def test_an_unmatched_detection_in_a_dontcare_region_is_not_counted():
    gt = np.array([_box(10, 0)], np.float64)
    pred = np.array([_box(10, 0), _box(25, 12), _box(30, -10)], np.float64)  # 2 on nothing
    bbox = np.array([[500, 150, 600, 250], [0, 200, 100, 300], [1000, 180, 1100, 260]],
                    np.float64)
    dontcare = np.array([[0, 190, 210, 370]], np.float64)  # holds the second detection
    frame = RecallFrame(points=_points_in(gt[0]), gt_boxes=gt, gt_names=["Car"],
                        pred_boxes=pred, pred_names=["Car"] * 3, pred_bbox_2d=bbox,
                        dontcare_2d=dontcare)
    r = region_recall([frame])
    assert r.n_detections == 3 and r.n_unmatched == 1 and r.n_dontcare == 1
    assert r.as_dict()["unmatched_in_dontcare"] == 1
    # without the image boxes every unmatched detection counts
    plain = RecallFrame(points=frame.points, gt_boxes=gt, gt_names=["Car"], pred_boxes=pred,
                        pred_names=["Car"] * 3)
    assert region_recall([plain]).n_unmatched == 2
