"""Recall and unmatched detections in a BEV region: the first look at a model on new data.

AP folds ranking, localisation and false positives into one number. Before that, a user asks two
plainer questions about a detector on their frames: how many of the visible cars does it find,
and how many of its boxes have no vehicle under them? :func:`region_recall` answers both,
per frame and in total, in the lidar frame (docs/design.md's box convention):

- a **target** is a ground-truth box of the target class (``Car``) whose centre lies in the BEV
  region and that holds at least ``min_points`` lidar points;
- a target is **found at IoU t** when a detection of the class, in the region, overlaps it with a
  BEV IoU >= t (no one-to-one assignment: this is recall of the objects, not AP);
- a detection of the class in the region is **unmatched** when no box of the vehicle classes
  (``Car``, ``Van``, ``Truck``: a car detector that fires on a van is not hallucinating) overlaps
  it with a BEV IoU >= ``unmatched_iou`` (0.3); where the frame gives the detections' image
  boxes and its DontCare regions, an unmatched detection with more than half of its image box
  inside one DontCare region is not counted (KITTI's devkit ignores such detections: the
  annotators marked there objects they did not label, such as a parked car cut by the border).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gadet.geometry.boxes import count_points_in_boxes, iou_bev

__all__ = ["RecallFrame", "RecallReport", "Region", "in_dontcare", "region_recall"]

VEHICLES = ("Car", "Van", "Truck")


@dataclass(frozen=True)
class Region:
    """An axis-aligned BEV region in the lidar frame, metres (KITTI's camera view ahead)."""

    x_m: tuple[float, float] = (0.0, 40.0)
    y_m: tuple[float, float] = (-16.0, 16.0)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """(K,) bool for (K, 2) positions."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        return ((xy[:, 0] >= self.x_m[0]) & (xy[:, 0] <= self.x_m[1])
                & (xy[:, 1] >= self.y_m[0]) & (xy[:, 1] <= self.y_m[1]))


@dataclass(frozen=True)
class RecallFrame:
    """One frame's inputs to :func:`region_recall`.

    Parameters
    ----------
    points : ndarray of shape (N, >=3)
        The frame's lidar points (the whole scan).
    gt_boxes : ndarray of shape (M, 7)
    gt_names : sequence of M str
    pred_boxes : ndarray of shape (K, 7)
    pred_names : sequence of K str
    pred_bbox_2d : ndarray of shape (K, 4), optional
        The detections' image boxes ``[left, top, right, bottom]``, pixels.
    dontcare_2d : ndarray of shape (D, 4), optional
        The frame's DontCare regions, the same way.
    """

    points: np.ndarray
    gt_boxes: np.ndarray
    gt_names: Sequence[str]
    pred_boxes: np.ndarray
    pred_names: Sequence[str]
    pred_bbox_2d: np.ndarray | None = None
    dontcare_2d: np.ndarray | None = None


@dataclass(frozen=True)
class RecallReport:
    """Totals of :func:`region_recall`.

    Parameters
    ----------
    n_frames, n_targets, n_detections : int
        Frames, targets and the class's detections in the region.
    found : dict of float to int
        Targets found at each IoU threshold.
    n_unmatched : int
        Detections in the region with no vehicle under them, outside DontCare regions.
    n_dontcare : int
        Detections with no vehicle under them that lie in a DontCare region (not counted).
    """

    n_frames: int
    n_targets: int
    n_detections: int
    found: dict[float, int]
    n_unmatched: int
    n_dontcare: int = 0

    def recall(self, iou: float) -> float:
        """Share of the targets found at ``iou`` (nan without targets)."""
        return self.found[iou] / self.n_targets if self.n_targets else float("nan")

    @property
    def unmatched_per_frame(self) -> float:
        return self.n_unmatched / self.n_frames if self.n_frames else float("nan")

    def as_dict(self) -> dict:
        out = {"frames": self.n_frames, "targets": self.n_targets,
               "detections": self.n_detections, "unmatched": self.n_unmatched,
               "unmatched_in_dontcare": self.n_dontcare,
               "unmatched_per_frame": self.unmatched_per_frame}
        for t in sorted(self.found):
            out[f"recall_bev{round(100 * t)}"] = self.recall(t)
        return out


def in_dontcare(bbox: np.ndarray, dontcare: np.ndarray) -> np.ndarray:
    """(K,) bool: the image boxes (K, 4) with more than half of their area in one region (D, 4).

    The devkit's test (``boxoverlap`` with criterion 0: the intersection over the detection's own
    area, > 0.5); a box of no area is in none.
    """
    a = np.asarray(bbox, np.float64).reshape(-1, 4)
    d = np.asarray(dontcare, np.float64).reshape(-1, 4)
    if len(a) == 0 or len(d) == 0:
        return np.zeros(len(a), bool)
    w = np.minimum(a[:, None, 2], d[None, :, 2]) - np.maximum(a[:, None, 0], d[None, :, 0])
    h = np.minimum(a[:, None, 3], d[None, :, 3]) - np.maximum(a[:, None, 1], d[None, :, 1])
    inter = np.clip(w, 0, None) * np.clip(h, 0, None)
    area = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.where(area[:, None] > 0, inter / area[:, None], 0.0)
    return (share > 0.5).any(axis=1)


def _max_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a),) the best BEV IoU of each box of ``a`` with any of ``b`` (0 without ``b``)."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros(len(a))
    return np.asarray(iou_bev(a, b)).max(axis=1)


def region_recall(
    frames: Sequence[RecallFrame],
    *,
    cls: str = "Car",
    region: Region = Region(),
    ious: Sequence[float] = (0.5, 0.7),
    min_points: int = 1,
    unmatched_iou: float = 0.3,
) -> RecallReport:
    """Recall of the visible targets and the unmatched detections, over frames.

    Parameters
    ----------
    frames : sequence of RecallFrame
    cls : str
        The target class.
    region : Region
        Targets and detections count where their centre lies in it.
    ious : sequence of float
        BEV IoU thresholds of recall.
    min_points : int
        A target holds at least this many lidar points.
    unmatched_iou : float
        A detection overlapping no vehicle box by this BEV IoU is unmatched.

    Returns
    -------
    RecallReport
    """
    found = dict.fromkeys((float(t) for t in ious), 0)
    n_targets = n_det = n_unmatched = n_dontcare = 0
    for f in frames:
        gt = np.asarray(f.gt_boxes, np.float64).reshape(-1, 7)
        pred = np.asarray(f.pred_boxes, np.float64).reshape(-1, 7)
        gt_names, pred_names = np.asarray(f.gt_names, object), np.asarray(f.pred_names, object)
        target = (gt_names == cls) & region.contains(gt[:, :2])
        if target.any():
            counts = count_points_in_boxes(np.asarray(f.points)[:, :3], gt[target])
            idx = np.flatnonzero(target)[counts >= min_points]
            target = np.zeros(len(gt), bool)
            target[idx] = True
        mine = (pred_names == cls) & region.contains(pred[:, :2])
        best = _max_iou(gt[target], pred[mine])
        for t in found:
            found[t] += int((best >= t).sum())
        vehicles = gt[np.isin(gt_names, VEHICLES)]
        unmatched = _max_iou(pred[mine], vehicles) < unmatched_iou
        if f.pred_bbox_2d is not None and f.dontcare_2d is not None:
            ignored = unmatched & in_dontcare(np.asarray(f.pred_bbox_2d).reshape(-1, 4)[mine],
                                              f.dontcare_2d)
            unmatched &= ~ignored
            n_dontcare += int(ignored.sum())
        n_unmatched += int(unmatched.sum())
        n_targets += int(target.sum())
        n_det += int(mine.sum())
    return RecallReport(n_frames=len(frames), n_targets=n_targets, n_detections=n_det,
                        found=found, n_unmatched=n_unmatched, n_dontcare=n_dontcare)
