"""Detections of a KITTI object folder with a trained checkpoint: label_2, boxes, pictures, scores.

:func:`predict_kitti_object` runs a :class:`~gadet.models.infer.CheckpointDetector` on every
scan of a KITTI object split folder (``velodyne/``, ``calib/``, and where present ``image_2/`` and
``label_2/``) and writes, under ``out``:

- ``label_2/<id>.txt``: KITTI label lines with the score as the 16th column, in the frame's own
  rectified camera frame, 2D boxes clipped to its image: what ``gadet-evaluate`` and KITTI's
  official devkit read;
- ``boxes_lidar/<id>.npy``: ``(K, 9)`` float32 ``[x, y, z, l, w, h, yaw, score, class index]``
  in the lidar frame (docs/design.md's box convention), as ``gadet-train predict`` writes them;
- ``bev/<id>.png`` (with ``pictures=True``): the points from above, the detections in red with
  their scores and, where the folder has labels, the ground truth in green.

The detector sees the whole scan (it was trained on 360° frames); with ``fov="camera"``
(default) only the boxes that reach into the left colour image (centre or a corner,
:func:`camera_view_mask`) are kept, since KITTI's labels cover only that view and its evaluation
counts any other box as a false positive.

:func:`score_kitti_object` then scores a labelled folder the way a user first looks at a model on
new data: recall of the visible Cars and unmatched boxes in the region ahead, and the official AP
(:class:`KittiFolderScore`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from gadet.datasets.frame import Frame

__all__ = ["AP_RANGE_M", "KittiFolderScore", "KittiPrediction", "camera_view_mask",
           "ceiling_score", "official_ap", "pooled_score", "predict_kitti_object",
           "score_kitti_object", "score_table"]

#: (width, height) of a frame without ``image_2/<id>.png``, pixels: KITTI's most common size.
DEFAULT_IMAGE_SIZE = (1242, 375)
#: The picture's extent for camera-view predictions: KITTI labels reach about 70 m ahead.
CAMERA_EXTENT_M = ((0.0, 70.0), (-35.0, 35.0))


@dataclass(frozen=True)
class KittiPrediction:
    """What :func:`predict_kitti_object` wrote.

    Parameters
    ----------
    out : Path
    frame_ids : tuple of str
        The frames, in the order they were read.
    n_detections : int
        Boxes written to ``label_2`` over all frames.
    pictures : tuple of Path
        The BEV pictures (empty without ``pictures=True``).
    """

    out: Path
    frame_ids: tuple[str, ...]
    n_detections: int
    pictures: tuple[Path, ...]


def camera_view_mask(boxes: np.ndarray, frame: Frame) -> np.ndarray:
    """(K,) bool: the lidar-frame boxes that reach into the frame's left image.

    A box reaches in when its centre or any of its eight corners projects into the image: KITTI
    labels the objects that the image's border cuts (truncation up to 1), and such an object's
    centre often projects outside the image. Judged by the centre alone, a detection of a car
    cut by the border is dropped while its label is kept. A frame without an image takes
    KITTI's most common size, :data:`DEFAULT_IMAGE_SIZE`; one without a calibration keeps every
    box ahead (``x > 0``).
    """
    from gadet.datasets.kitti.object import camera_fov_mask
    from gadet.geometry.boxes import corners_3d

    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    if frame.calib is None:
        return boxes[:, 0] > 0
    k = len(boxes)
    probes = np.concatenate([boxes[:, :3], corners_3d(boxes).reshape(-1, 3)])
    inside = camera_fov_mask(probes, frame.calib, _image_size(frame))
    return inside[:k] | inside[k:].reshape(k, 8).any(axis=1)


def _image_size(frame: Frame) -> tuple[int, int]:
    size = frame.extras.get("image_size")
    return DEFAULT_IMAGE_SIZE if size is None else (int(size[0]), int(size[1]))


def _frame_outputs(detector, frame: Frame, fov: str):
    """The detections of one frame: ``(boxes (K, 7), scores (K,), labels (K,) int64)``."""
    det = detector(frame.points, name=f"{frame.source}/{frame.drive}/{frame.frame_id}")
    index = {c: i for i, c in enumerate(detector.classes)}
    labels = np.array([index[n] for n in det.names], np.int64)
    keep = camera_view_mask(det.boxes, frame) if fov == "camera" else np.ones(len(labels), bool)
    return det.boxes[keep], det.scores[keep], labels[keep]


def predict_kitti_object(
    detector,
    root: str | os.PathLike,
    out: str | os.PathLike,
    *,
    fov: Literal["camera", "full"] = "camera",
    pictures: bool = True,
    progress: bool = True,
) -> KittiPrediction:
    """Detect in every scan of a KITTI object folder and write labels, boxes and pictures.

    Parameters
    ----------
    detector : CheckpointDetector
        Or any callable ``(points (N, 4), *, name) -> CloudDetections`` with ``classes``.
    root : path
        A KITTI object split folder (holding ``velodyne/``) or its parent (``training/`` is
        taken); see :class:`~gadet.datasets.kitti.object.KittiObjectDataset`.
    out : path
        The folder to write into (created).
    fov : {"camera", "full"}
        Keep only the boxes in the camera's view (default) or every box.
    pictures : bool
        Also draw ``bev/<id>.png``.
    progress : bool
        A tqdm bar over the frames.

    Returns
    -------
    KittiPrediction

    Raises
    ------
    DataFormatError
        A folder without ``velodyne/``, or a frame that does not read (naming its file).
    """
    from tqdm import tqdm

    from gadet.datasets.kitti.labels import write_label
    from gadet.datasets.kitti.object import KittiObjectDataset
    from gadet.datasets.plots import plot_detections
    from gadet.models.cli import boxes_to_kitti

    if fov not in ("camera", "full"):
        raise ValueError(f"predict_kitti_object: fov must be 'camera' or 'full', got {fov!r}")
    dataset = KittiObjectDataset(root, crop_fov=False)
    out = Path(out)
    for sub in ("label_2", "boxes_lidar") + (("bev",) if pictures else ()):
        (out / sub).mkdir(parents=True, exist_ok=True)
    classes = list(detector.classes)
    n_det, drawn = 0, []
    for fid in tqdm(dataset.frame_ids, desc="frames", unit="frame", disable=not progress):
        frame = dataset[fid]
        boxes, scores, labels = _frame_outputs(detector, frame, fov)
        write_label(out / "label_2" / f"{fid}.txt",
                    boxes_to_kitti(boxes, scores, labels, classes, frame.calib,
                                   _image_size(frame)))
        table = np.concatenate([boxes, scores[:, None], labels[:, None].astype(np.float32)],
                               axis=1).astype(np.float32).reshape(-1, 9)
        np.save(out / "boxes_lidar" / f"{fid}.npy", table)
        n_det += len(boxes)
        if pictures:
            extent = CAMERA_EXTENT_M if fov == "camera" else ((-60.0, 60.0), (-40.0, 40.0))
            drawn.append(plot_detections(
                frame.points, frame.boxes, boxes, scores, out / "bev" / f"{fid}.png",
                extent=extent, title=f"{dataset.folder.name}/{fid}: {len(boxes)} detections"
                + (f", {len(frame.boxes)} labelled objects" if dataset.has_labels else "")))
    return KittiPrediction(out=out, frame_ids=tuple(dataset.frame_ids), n_detections=n_det,
                           pictures=tuple(drawn))


# -- scoring on a labelled folder --------------------------------------------------------------

#: Labels and detections farther than this from the camera (BEV) are left out of the AP.
AP_RANGE_M = 50.0
#: The AP figures :func:`score_kitti_object` reports: (metric, IoU setting, IoU).
AP_KEYS = (("bev", "strict", "0.7"), ("3d", "strict", "0.7"), ("bev", "loose", "0.5"),
           ("3d", "loose", "0.5"))


@dataclass(frozen=True)
class KittiFolderScore:
    """What a detector scores on one labelled KITTI object folder.

    Parameters
    ----------
    recall : RecallReport
        Recall of the Cars with >= 1 point, 0 to 40 m ahead and within 16 m to each side, and
        the detections there with no vehicle under them
        (:func:`gadet.datasets.evaluation.recall.region_recall`).
    ap : dict
        ``{"bev@0.7": {"easy": AP, "moderate": AP, "hard": AP}, "3d@0.7", "bev@0.5", "3d@0.5"}``:
        the official KITTI AP (R40, percent) for Cars within :data:`AP_RANGE_M`.
    recall_frames, gt, pred : list
        Per frame: the recall inputs, the label rows and the detections within range (to pool
        several folders).
    """

    recall: object
    ap: dict
    recall_frames: list
    gt: list
    pred: list


def _within(objects, max_range_m: float) -> list:
    """The label rows whose location lies within ``max_range_m`` of the camera (BEV)."""
    return [o for o in objects if float(np.hypot(o.location[0], o.location[2])) <= max_range_m]


def official_ap(gt: list, pred: list) -> dict:
    """Car AP (R40, percent) per :data:`AP_KEYS` entry and difficulty."""
    from gadet.datasets.evaluation.kitti import evaluate_kitti_settings

    settings = evaluate_kitti_settings(gt, pred, classes=("Car",),
                                       iou_settings=("strict", "loose"))
    return {f"{metric}@{iou}": {d: settings[s].ap("Car", metric, d, recall="R40")
                                for d in ("easy", "moderate", "hard")}
            for metric, s, iou in AP_KEYS}


def score_kitti_object(predicted: str | os.PathLike, root: str | os.PathLike, classes,
                       *, score_threshold: float = 0.0) -> KittiFolderScore:
    """Score what :func:`predict_kitti_object` wrote into ``predicted`` against ``root``'s labels.

    Parameters
    ----------
    predicted : path
        The folder :func:`predict_kitti_object` wrote (``label_2/``, ``boxes_lidar/``).
    root : path
        The labelled KITTI object folder it read.
    classes : sequence of str
        The detector's classes (``boxes_lidar``'s class index).
    score_threshold : float
        Detections below it are left out of both figures.

    Returns
    -------
    KittiFolderScore
    """
    from gadet.datasets.evaluation.files import read_predictions
    from gadet.datasets.evaluation.recall import RecallFrame, region_recall
    from gadet.datasets.kitti.convert import box_to_2d
    from gadet.datasets.kitti.object import KittiObjectDataset

    predicted = Path(predicted)
    dataset = KittiObjectDataset(root, crop_fov=False)
    frames, gt, pred = [], [], []
    for fid in dataset.frame_ids:
        f = dataset[fid]
        table = np.load(predicted / "boxes_lidar" / f"{fid}.npy")
        table = table[table[:, 7] >= score_threshold]
        objects = dataset.read_objects(fid)
        dontcare = np.array([o.bbox for o in objects if o.type == "DontCare"],
                            np.float64).reshape(-1, 4)
        bbox = (box_to_2d(table[:, :7], f.calib, _image_size(f)) if f.calib is not None
                else None)
        frames.append(RecallFrame(points=f.points, gt_boxes=f.boxes, gt_names=f.names,
                                  pred_boxes=table[:, :7],
                                  pred_names=[classes[int(c)] for c in table[:, 8]],
                                  pred_bbox_2d=bbox, dontcare_2d=dontcare))
        gt.append(_within(objects, AP_RANGE_M))
        rows = read_predictions(predicted / "label_2" / f"{fid}.txt")
        pred.append([o for o in _within(rows, AP_RANGE_M) if o.score >= score_threshold])
    return KittiFolderScore(recall=region_recall(frames), ap=official_ap(gt, pred),
                            recall_frames=frames, gt=gt, pred=pred)


def pooled_score(scores) -> KittiFolderScore:
    """One score over several folders' frames."""
    from gadet.datasets.evaluation.recall import region_recall

    frames = [f for s in scores for f in s.recall_frames]
    gt = [g for s in scores for g in s.gt]
    pred = [p for s in scores for p in s.pred]
    return KittiFolderScore(recall=region_recall(frames), ap=official_ap(gt, pred),
                            recall_frames=frames, gt=gt, pred=pred)


def score_table(rows: dict) -> str:
    """Markdown: one row per ``{name: KittiFolderScore}``."""
    head = ("| folder | frames | Cars | recall @0.5 | recall @0.7 | unmatched / frame | "
            "BEV AP@0.7 R40 e/m/h | 3D AP@0.7 R40 e/m/h | BEV AP@0.5 R40 e/m/h |\n"
            "|---|---:|---:|---:|---:|---:|---|---|---|")
    lines = [head]
    for name, s in rows.items():
        r = s.recall
        cells = [name, str(r.n_frames), str(r.n_targets), f"{100 * r.recall(0.5):.1f}",
                 f"{100 * r.recall(0.7):.1f}", f"{r.unmatched_per_frame:.2f}"]
        cells += ["/".join(f"{s.ap[key][d]:.1f}" for d in ("easy", "moderate", "hard"))
                  for key in ("bev@0.7", "3d@0.7", "bev@0.5")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ceiling_score(root: str | os.PathLike) -> KittiFolderScore:
    """The score of a perfect Car detector on ``root``: its Car labels as detections.

    On a few frames the official AP is far below 100 even then: the devkit's R40 sampling moves
    one recall step (1/40) per true positive, so ``n`` valid labels fill ``n - 1`` of the 40
    points. This row tells what the AP of a real detector on the same frames can reach.
    """
    from dataclasses import replace

    from gadet.datasets.evaluation.recall import RecallFrame, region_recall
    from gadet.datasets.kitti.object import KittiObjectDataset

    dataset = KittiObjectDataset(root, crop_fov=False)
    frames, gt, pred, k = [], [], [], 0
    for fid in dataset.frame_ids:
        f = dataset[fid]
        cars = [i for i, n in enumerate(f.names) if n == "Car"]
        frames.append(RecallFrame(points=f.points, gt_boxes=f.boxes, gt_names=f.names,
                                  pred_boxes=f.boxes[cars], pred_names=["Car"] * len(cars)))
        rows = _within(dataset.read_objects(fid), AP_RANGE_M)
        gt.append(rows)
        mine = [o for o in rows if o.type == "Car"]
        pred.append([replace(o, score=1.0 - 1e-3 * (k + i)) for i, o in enumerate(mine)])
        k += len(mine)
    return KittiFolderScore(recall=region_recall(frames), ap=official_ap(gt, pred),
                            recall_frames=frames, gt=gt, pred=pred)
