"""The paper's 360° evaluation protocol (section 4, tables 2 to 4), on lidar-frame boxes.

Frames without 2D boxes (KITTI raw tracklets, synthetic drives) have no image height,
occlusion or truncation, so the difficulty comes from bins instead:

- by distance, the BEV range ``hypot(x, y)`` of the box centre from the sensor:
  ``distance_easy`` at most 20 m, ``distance_hard`` more than 20 m and at most 50 m;
- by the number of lidar points inside the GT box: ``points_easy`` at least 685,
  ``points_moderate`` more than 126 and less than 685, ``points_hard`` at most 126.

Metrics, each at IoU 0.7 and 0.5 (a match needs strictly more): ``bev@<iou>`` (rotated BEV IoU),
``3d@<iou>`` (3D IoU) and ``heading@<iou>``, the AOS-style similarity
``sum over TPs of (1 + cos(yaw_gt - yaw_det)) / 2, over TP + FP`` on the BEV matching. All at R11
and R40, with the machinery of the KITTI devkit (:mod:`gadet.datasets.evaluation.matching`):
greedy matching by score for the thresholds, by overlap for the counts, 41 thresholds.

The bin rules (chosen here, mirroring the devkit's treatment of difficulties):

1. A GT of the class inside the bin is valid (TP or FN). A GT of the class outside the bin, or
   of its neighbour class (``Van`` for ``Car``, ``Person_sitting`` for ``Pedestrian``, as in the
   KITTI protocol), is ignored: neither TP nor FN, and a detection matched to it is neither TP
   nor FP.
2. Every detection of the class takes part in the matching in every bin.
3. An unmatched detection is a FP, except when it lies outside the bin's range: for distance bins
   by its own centre's distance (so a detection beyond 50 m is never a FP in a distance bin); for
   points bins by its own point count when ``pred_n_points`` is given (the pipeline counts them
   from ``--velodyne``); without ``pred_n_points`` unmatched detections count as FP in every
   points bin.

Class names compare case-insensitively. A class with no valid GT in a bin gets AP 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gadet.datasets.evaluation.kitti import NEIGHBOURS
from gadet.datasets.evaluation.matching import FrameItems, evaluate_levels, grouped_pairwise
from gadet.datasets.evaluation.report import (
    SMALL_SET_NOTE,
    DetectionMetrics,
    gt_count_table,
    markdown_table,
)
from gadet.geometry.boxes import iou_3d, iou_bev

BINS = ("distance_easy", "distance_hard", "points_easy", "points_moderate", "points_hard")
BIN_HEADERS = {
    "distance_easy": "Dist <= 20 m",
    "distance_hard": "Dist 20-50 m",
    "points_easy": "Pts >= 685",
    "points_moderate": "Pts 126-685",
    "points_hard": "Pts <= 126",
}
DISTANCE_EASY_MAX_M = 20.0
DISTANCE_HARD_MAX_M = 50.0
POINTS_EASY_MIN = 685
POINTS_HARD_MAX = 126
IOU_THRESHOLDS = (0.7, 0.5)


def distance_bins(distance_m: np.ndarray) -> np.ndarray:
    """(2, M) bool: membership in ``distance_easy`` and ``distance_hard``."""
    d = np.asarray(distance_m, np.float64)
    return np.stack([d <= DISTANCE_EASY_MAX_M,
                     (d > DISTANCE_EASY_MAX_M) & (d <= DISTANCE_HARD_MAX_M)])


def points_bins(n_points: np.ndarray) -> np.ndarray:
    """(3, M) bool: membership in ``points_easy``, ``points_moderate`` and ``points_hard``."""
    n = np.asarray(n_points)
    return np.stack([n >= POINTS_EASY_MIN, (n > POINTS_HARD_MAX) & (n < POINTS_EASY_MIN),
                     n <= POINTS_HARD_MAX])


@dataclass(frozen=True)
class Metrics360(DetectionMetrics):
    """The 360° protocol's results (see :class:`DetectionMetrics`); bins as difficulties."""

    iou_thresholds: tuple[float, ...] = IOU_THRESHOLDS

    def to_markdown(self) -> str:
        parts = [
            f"# 360° evaluation ({self.n_frames} frames)",
            "",
            "Layout of the paper's tables 2 to 4: AP in percent by distance of the box centre "
            "and by lidar points inside the GT box; heading = AOS-style (1 + cos dyaw) / 2 on "
            "the BEV matching.",
            "",
        ]
        for recall in ("R40", "R11"):
            n = 40 if recall == "R40" else 11
            parts += [f"## AP at {n} recall points ({recall})", "",
                      markdown_table(self, recall=recall, headers=BIN_HEADERS), ""]
        parts += ["## Valid ground truth per bin", "", gt_count_table(self, headers=BIN_HEADERS),
                  ""]
        parts += ["---", "", *[f"{note}\n" for note in self.notes]]
        return "\n".join(parts)


def _check_frame(f: int, boxes, names, extra, extra_name: str, kind: str):
    b = np.asarray(boxes, np.float64)
    if b.ndim != 2 or b.shape[1] != 7:
        raise ValueError(f"evaluate_360: {kind}_boxes[{f}]: expected an (M, 7) array, "
                         f"got shape {b.shape}")
    if not np.isfinite(b).all():
        raise ValueError(f"evaluate_360: {kind}_boxes[{f}]: expected finite values, got NaN/inf")
    n = np.array([str(x).lower() for x in names], dtype=object)
    if n.shape != (b.shape[0],):
        raise ValueError(f"evaluate_360: {kind}_names[{f}]: expected {b.shape[0]} names, "
                         f"got {n.shape[0]}")
    e = None
    if extra is not None:
        e = np.asarray(extra, np.float64).reshape(-1)
        if e.shape != (b.shape[0],) or not np.isfinite(e).all():
            raise ValueError(f"evaluate_360: {extra_name}[{f}]: expected {b.shape[0]} finite "
                             f"values, got shape {e.shape}")
    return b, n, e


def evaluate_360(
    gt_boxes: Sequence[np.ndarray],
    gt_names: Sequence[Sequence[str]],
    gt_n_points: Sequence[np.ndarray],
    pred_boxes: Sequence[np.ndarray],
    pred_names: Sequence[Sequence[str]],
    pred_scores: Sequence[np.ndarray],
    *,
    classes: Sequence[str] = ("Car", "Pedestrian", "Cyclist"),
    pred_n_points: Sequence[np.ndarray] | None = None,
    iou_thresholds: Sequence[float] = IOU_THRESHOLDS,
) -> Metrics360:
    """Evaluate lidar-frame detections with the paper's 360° protocol (see the module doc).

    Parameters
    ----------
    gt_boxes : sequence of F arrays of shape (M_f, 7)
        GT boxes ``[x, y, z, l, w, h, yaw]`` in the lidar frame (centre; metres, radians).
    gt_names : sequence of F sequences of M_f str
    gt_n_points : sequence of F arrays of shape (M_f,)
        Lidar points inside each GT box (``gadet.geometry.boxes.count_points_in_boxes``).
    pred_boxes : sequence of F arrays of shape (K_f, 7)
    pred_names : sequence of F sequences of K_f str
    pred_scores : sequence of F arrays of shape (K_f,)
    classes : sequence of str
    pred_n_points : sequence of F arrays of shape (K_f,), optional
        Points inside each detection, to place unmatched detections in the points bins.
    iou_thresholds : sequence of float
        Default (0.7, 0.5), as the paper.

    Returns
    -------
    Metrics360
        Metrics ``bev@t``, ``3d@t``, ``heading@t`` per threshold ``t``; difficulties = BINS.

    Raises
    ------
    ValueError
        Mismatched lengths or shapes, non-finite values, no classes.
    """
    n_frames = len(gt_boxes)
    seqs = {"gt_names": gt_names, "gt_n_points": gt_n_points, "pred_boxes": pred_boxes,
            "pred_names": pred_names, "pred_scores": pred_scores}
    if pred_n_points is not None:
        seqs["pred_n_points"] = pred_n_points
    for name, seq in seqs.items():
        if len(seq) != n_frames:
            raise ValueError(f"evaluate_360: expected {n_frames} frames in {name} (as gt_boxes), "
                             f"got {len(seq)}")
    classes = tuple(classes)
    if not classes:
        raise ValueError("evaluate_360: expected at least one class, got none")
    thresholds = tuple(float(t) for t in iou_thresholds)
    wanted = {c.lower() for c in classes}
    wanted_gt = wanted | {NEIGHBOURS[c] for c in wanted if c in NEIGHBOURS}

    frames = []
    for f in range(n_frames):
        gb, gn, gp = _check_frame(f, gt_boxes[f], gt_names[f], gt_n_points[f], "gt_n_points", "gt")
        db, dn, ds = _check_frame(f, pred_boxes[f], pred_names[f], pred_scores[f], "pred_scores",
                                  "pred")
        dp = None
        if pred_n_points is not None:
            dp = np.asarray(pred_n_points[f], np.float64).reshape(-1)
            if dp.shape != (db.shape[0],):
                raise ValueError(f"evaluate_360: pred_n_points[{f}]: expected {db.shape[0]} "
                                 f"values, got shape {dp.shape}")
        g_rel = np.flatnonzero(np.isin(gn, list(wanted_gt)))
        d_rel = np.flatnonzero(np.isin(dn, list(wanted)))
        frames.append((gb[g_rel], gn[g_rel], gp[g_rel], db[d_rel], dn[d_rel], ds[d_rel],
                       None if dp is None else dp[d_rel]))
    d_boxes = [fr[3] for fr in frames]
    g_boxes = [fr[0] for fr in frames]
    ious = {"bev": grouped_pairwise(iou_bev, d_boxes, g_boxes),
            "3d": grouped_pairwise(iou_3d, d_boxes, g_boxes)}

    items: dict[tuple[str, str, float], list[FrameItems]] = {
        (c, m, t): [] for c in classes for m in ("bev", "3d") for t in thresholds
    }
    n_levels = len(BINS)
    for f, (gb, gn, gp, db, dn, ds, dp) in enumerate(frames):
        if gb.shape[0] == 0 and db.shape[0] == 0:
            continue
        g_in = np.concatenate([distance_bins(np.hypot(gb[:, 0], gb[:, 1])), points_bins(gp)])
        d_out = np.concatenate([
            ~distance_bins(np.hypot(db[:, 0], db[:, 1])),
            ~points_bins(dp) if dp is not None else np.zeros((3, db.shape[0]), bool),
        ])
        for c in classes:
            key = c.lower()
            gsel = np.flatnonzero(gn == key) if key not in NEIGHBOURS else \
                np.flatnonzero((gn == key) | (gn == NEIGHBOURS[key]))
            dsel = np.flatnonzero(dn == key)
            if gsel.size == 0 and dsel.size == 0:
                continue
            valid_class = gn[gsel] == key
            ignored_gt = np.where(valid_class[None] & g_in[:, gsel], 0, 1).astype(np.int8)
            for m in ("bev", "3d"):
                ov = ious[m][f][np.ix_(dsel, gsel)]
                for t in thresholds:
                    items[(c, m, t)].append(FrameItems(
                        overlaps=ov,
                        ignored_gt=ignored_gt,
                        ignored_det=np.zeros((n_levels, dsel.size), np.int8),
                        exempt_det=d_out[:, dsel],
                        scores=ds[dsel],
                        angle_gt=gb[gsel, 6],
                        angle_det=db[dsel, 6],
                    ))

    curves = {}
    metric_names = []
    min_overlaps: dict[str, dict[str, float]] = {c: {} for c in classes}
    for t in thresholds:
        metric_names += [f"bev@{t:g}", f"3d@{t:g}", f"heading@{t:g}"]
    for c in classes:
        for t in thresholds:
            for m in ("bev", "3d"):
                with_heading = m == "bev"
                result = evaluate_levels(items[(c, m, t)], n_levels=n_levels, min_overlap=t,
                                         compute_similarity=with_heading)
                min_overlaps[c][f"{m}@{t:g}"] = t
                if with_heading:
                    min_overlaps[c][f"heading@{t:g}"] = t
                for lv, (prec, sim) in enumerate(result):
                    curves[(c, f"{m}@{t:g}", BINS[lv])] = prec
                    if with_heading:
                        curves[(c, f"heading@{t:g}", BINS[lv])] = sim
    return Metrics360(
        protocol="360",
        classes=classes,
        metrics=tuple(metric_names),
        difficulties=BINS,
        curves=curves,
        min_overlaps=min_overlaps,
        n_frames=n_frames,
        notes=(SMALL_SET_NOTE.split(" Example")[0]
               + " (the 360° protocol inherits this from the devkit's machinery).",),
        iou_thresholds=thresholds,
    )


__all__ = ["BINS", "Metrics360", "distance_bins", "evaluate_360", "points_bins"]
