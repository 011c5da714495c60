"""Detections of a KITTI object folder with a trained checkpoint: label_2, boxes and pictures.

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
(default) only the boxes whose centre projects into the left colour image are kept, since
KITTI's labels cover only that view and its evaluation counts any other box as a false positive.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from gadet.datasets.frame import Frame

__all__ = ["KittiPrediction", "camera_view_mask", "predict_kitti_object"]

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
    """(K,) bool: the lidar-frame boxes whose centre projects into the frame's left image.

    A frame without an image takes KITTI's most common size, :data:`DEFAULT_IMAGE_SIZE`; one
    without a calibration keeps every box ahead (``x > 0``).
    """
    from gadet.datasets.kitti.object import camera_fov_mask

    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    if frame.calib is None:
        return boxes[:, 0] > 0
    return camera_fov_mask(boxes[:, :3], frame.calib, _image_size(frame))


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
