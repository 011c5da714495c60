"""The paper's 360° protocol: hand-worked bins, the bin rules, and a synthetic-like run that fills
every bin.

Working a case by hand: as for KITTI (see test_evaluation_kitti.py), one valid GT with one TP
gives one threshold, and R11 = precision at it / 11 * 100.
"""

from __future__ import annotations

import numpy as np
import pytest

from gadet.datasets.evaluation import evaluate_360
from gadet.datasets.evaluation.protocol360 import BINS, distance_bins, points_bins

ONE = 100.0 / 11.0


def box(x, y, *, yaw=0.0, l=4.0, w=1.8, h=1.5):
    return [x, y, -1.0, l, w, h, yaw]


def frame_case():
    # GT A at 10 m with 1000 points, GT B at 30 m with 200 points.
    gt = np.array([box(10.0, 0.0), box(0.0, 30.0)])
    # Detections: on A (0.9), on B (0.8), a FP at 45 m (0.95), a FP at 60 m (0.99).
    pred = np.array([box(10.0, 0.0), box(0.0, 30.0), box(-45.0, 0.0), box(0.0, -60.0)])
    return gt, np.array([1000, 200]), pred, np.array([0.9, 0.8, 0.95, 0.99])


def run(gt, n_pts, pred, scores, **kw):
    return evaluate_360([gt], [["Car"] * len(gt)], [n_pts], [pred], [["Car"] * len(pred)],
                        [scores], classes=["Car"], **kw)


def test_hand_worked_bins():
    gt, n_pts, pred, scores = frame_case()
    m = run(gt, n_pts, pred, scores)
    r11 = {b: m.ap("Car", "bev@0.7", b, recall="R11") for b in BINS}
    # distance_easy: A valid, B ignored (its detection consumed, not a FP); the FPs at 45 and
    # 60 m lie outside 0-20 m: not counted. Threshold 0.9: precision 1 -> 9.09.
    assert r11["distance_easy"] == pytest.approx(ONE)
    # distance_hard: B valid, A ignored; threshold 0.8: the 45 m FP is in range (20-50 m), the
    # 60 m one is not -> precision 1/2 -> 4.55.
    assert r11["distance_hard"] == pytest.approx(ONE / 2)
    # points bins without pred_n_points: both FPs count. points_easy: A valid, threshold 0.9,
    # dets live 0.9, 0.95, 0.99 -> 1 TP, 2 FP -> 1/3 -> 3.03; points_moderate: B valid, the
    # detection on A consumed by ignored A -> 1/3 -> 3.03; points_hard: no valid GT -> 0.
    assert r11["points_easy"] == pytest.approx(ONE / 3)
    assert r11["points_moderate"] == pytest.approx(ONE / 3)
    assert r11["points_hard"] == 0.0
    assert [m.n_gt("Car", b) for b in BINS] == [1, 1, 1, 1, 0]
    # 3D agrees (same boxes), and so does heading (same yaw).
    for b in BINS:
        assert m.ap("Car", "3d@0.5", b, recall="R11") == pytest.approx(r11[b])
        assert m.ap("Car", "heading@0.7", b, recall="R11") == pytest.approx(r11[b])
    # With the detections' own point counts the two FPs (50 and 5 points) fall in points_hard
    # only, which has no GT: points_easy and points_moderate become 1/1 -> 9.09.
    m = run(gt, n_pts, pred, scores, pred_n_points=[np.array([1000, 200, 50, 5])])
    assert m.ap("Car", "bev@0.7", "points_easy", recall="R11") == pytest.approx(ONE)
    assert m.ap("Car", "bev@0.7", "points_moderate", recall="R11") == pytest.approx(ONE)


def test_heading_similarity():
    # A detection on A turned by pi/2: similarity (1 + cos(pi/2)) / 2 = 0.5 (a square box, so
    # the IoU stays 1) -> heading R11 = 0.5 * 9.09; turned by pi: 0.
    gt = np.array([box(10.0, 0.0, l=2.0, w=2.0)])
    for turn, sim in ((np.pi / 2, 0.5), (np.pi, 0.0), (0.3, (1 + np.cos(0.3)) / 2)):
        pred = np.array([box(10.0, 0.0, yaw=turn, l=2.0, w=2.0)])
        m = run(gt, np.array([800]), pred, np.array([0.9]))
        assert m.ap("Car", "bev@0.7", "distance_easy", recall="R11") == pytest.approx(ONE)
        assert m.ap("Car", "heading@0.7", "distance_easy", recall="R11") == \
            pytest.approx(sim * ONE, abs=1e-9)


def test_iou_thresholds_0_7_and_0_5():
    # A detection moved 1 m along its 4 m length: IoU 3/5 = 0.6 -> a miss at 0.7, a hit at 0.5.
    gt = np.array([box(10.0, 0.0)])
    pred = np.array([box(11.0, 0.0)])
    m = run(gt, np.array([800]), pred, np.array([0.9]))
    assert m.ap("Car", "bev@0.7", "distance_easy", recall="R11") == 0.0
    assert m.ap("Car", "bev@0.5", "distance_easy", recall="R11") == pytest.approx(ONE)
    assert m.ap("Car", "3d@0.5", "distance_easy", recall="R11") == pytest.approx(ONE)


def test_bin_edges():
    assert distance_bins(np.array([20.0, 20.001, 50.0, 50.1])).tolist() == [
        [True, False, False, False], [False, True, True, False]]
    assert points_bins(np.array([685, 684, 127, 126, 0])).tolist() == [
        [True, False, False, False, False],
        [False, True, True, False, False],
        [False, False, False, True, True],
    ]


def test_neighbour_and_other_classes():
    gt = np.array([box(10.0, 0.0), box(0.0, 12.0)])
    pred = np.array([box(10.0, 0.0), box(0.0, 12.0)])
    # A Car detection on a Van: Van is Car's neighbour, ignored -> precision 1 -> 9.09.
    m = evaluate_360([gt], [["Car", "Van"]], [np.array([900, 900])], [pred], [["Car", "Car"]],
                     [np.array([0.9, 0.95])], classes=["Car"])
    assert m.ap("Car", "bev@0.7", "distance_easy", recall="R11") == pytest.approx(ONE)
    # On a Truck it is a FP -> 1/2.
    m = evaluate_360([gt], [["Car", "Truck"]], [np.array([900, 900])], [pred], [["car", "car"]],
                     [np.array([0.9, 0.95])], classes=["Car"])
    assert m.ap("Car", "bev@0.7", "distance_easy", recall="R11") == pytest.approx(ONE / 2)


def test_bad_inputs():
    gt, n_pts, pred, scores = frame_case()
    with pytest.raises(ValueError, match="expected 1 frames in pred_boxes"):
        evaluate_360([gt], [["Car"] * 2], [n_pts], [], [], [], classes=["Car"])
    with pytest.raises(ValueError, match=r"gt_boxes\[0\]: expected an \(M, 7\)"):
        evaluate_360([gt[:, :6]], [["Car"] * 2], [n_pts], [pred], [["Car"] * 4], [scores])
    bad = pred.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"pred_boxes\[0\]: expected finite"):
        evaluate_360([gt], [["Car"] * 2], [n_pts], [bad], [["Car"] * 4], [scores])
    with pytest.raises(ValueError, match=r"pred_scores\[0\]"):
        evaluate_360([gt], [["Car"] * 2], [n_pts], [pred], [["Car"] * 4], [scores[:2]])


def synthetic_drive(rng: np.random.Generator, n_frames: int = 40):
    """Arrays like a synthetic 360° drive: cars all around at 4 to 49 m, their point counts
    falling with distance, detections jittered, with misses and false alarms."""
    gt_boxes, gt_names, gt_pts, pred_boxes, pred_names, pred_scores = [], [], [], [], [], []
    for _ in range(n_frames):
        m = 12
        r = rng.uniform(4.0, 49.0, m)
        a = rng.uniform(-np.pi, np.pi, m)
        gt = np.stack([r * np.cos(a), r * np.sin(a), np.full(m, -0.9), rng.uniform(3.8, 4.6, m),
                       rng.uniform(1.6, 1.9, m), rng.uniform(1.4, 1.7, m),
                       rng.uniform(-np.pi, np.pi, m)], axis=1)
        names = ["Car"] * (m - 2) + ["Pedestrian"] * 2
        gt[-2:, 3:6] = [0.8, 0.6, 1.7]
        pts = np.round(30000.0 / r**1.5 * rng.uniform(0.5, 2.0, m)).astype(int)
        found = rng.uniform(size=m) < 0.85
        det = gt[found] + rng.normal(0.0, 1.0, (found.sum(), 7)) * [0.15, 0.15, 0.05, 0.1,
                                                                      0.05, 0.05, 0.05]
        n_fa = 2
        fa = np.stack([rng.uniform(-45, 45, n_fa), rng.uniform(-45, 45, n_fa), np.full(n_fa, -0.9),
                       np.full(n_fa, 4.2), np.full(n_fa, 1.8), np.full(n_fa, 1.5),
                       np.zeros(n_fa)], axis=1)
        gt_boxes.append(gt)
        gt_names.append(names)
        gt_pts.append(pts)
        pred_boxes.append(np.concatenate([det, fa]))
        pred_names.append([n for n, f in zip(names, found, strict=True) if f] + ["Car"] * n_fa)
        pred_scores.append(np.r_[rng.uniform(0.5, 1.0, found.sum()), rng.uniform(0.0, 0.6, n_fa)])
    return gt_boxes, gt_names, gt_pts, pred_boxes, pred_names, pred_scores


def test_synthetic_run_fills_every_bin():
    data = synthetic_drive(np.random.default_rng(7))
    m = evaluate_360(*data, classes=["Car", "Pedestrian"])
    for b in BINS:
        assert m.n_gt("Car", b) >= 41, b  # enough for the full 41-point sampling
        for metric in ("bev@0.5", "3d@0.5", "heading@0.5", "bev@0.7"):
            assert 30.0 < m.ap("Car", metric, b, recall="R40") <= 100.0, (metric, b)
    # Looser matching never loses AP; heading similarity never exceeds AP.
    for b in BINS:
        assert m.ap("Car", "bev@0.5", b) >= m.ap("Car", "bev@0.7", b)
        assert m.ap("Car", "heading@0.7", b) <= m.ap("Car", "bev@0.7", b) + 1e-9
    d = m.to_dict()
    assert set(d) == {"Car", "Pedestrian"}
    assert set(d["Car"]) == {f"{k}@{t}" for k in ("bev", "3d", "heading") for t in (0.7, 0.5)}
    assert set(d["Car"]["bev@0.7"]["R40"]) == set(BINS)
    md = m.to_markdown()
    assert "Dist <= 20 m" in md and "Pts <= 126" in md


def test_gt_given_back_scores_100():
    gb, gn, gp, _, _, _ = synthetic_drive(np.random.default_rng(3), n_frames=60)
    scores = [np.arange(len(b), dtype=float) + 100.0 * f for f, b in enumerate(gb)]
    m = evaluate_360(gb, gn, gp, gb, gn, scores, classes=["Car"])
    for b in BINS:
        for metric in m.metrics:
            assert m.ap("Car", metric, b, recall="R40") == pytest.approx(100.0), (metric, b)
