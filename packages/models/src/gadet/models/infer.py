"""Detections of raw clouds with a trained checkpoint: the one adapter between gadet.models and
the recording pipelines.

:class:`CheckpointDetector` loads a Lightning checkpoint (``weights_only=True``), encodes each
cloud as the data module encodes a predicted frame (the checkpoint's own input settings, the
frame's ground model, the same per-frame rng for the RANSAC plane), runs the detector in eval
mode and returns :class:`gadet.datasets.shards.detections_mcap.CloudDetections`: boxes in the
frame the points came in, and the ground heights the model used.

``flip_tta`` also runs the detector on the cloud mirrored across the x-z plane (``y -> -y``,
the training flip) and fuses the two views (:func:`fuse_flip_views`): a box found in both keeps
the better-scoring view's geometry and the mean of the two scores, a box found in one view half
its score. Twice the time a frame.
"""

from __future__ import annotations

import os
import zlib

import numpy as np
import torch

from gadet.datasets.shards.detections_mcap import CloudDetections, GroundLayer

__all__ = ["CheckpointDetector", "fuse_flip_views", "kitti_objects", "unflip_boxes"]

#: BEV IoU at which a box of the mirrored view is the same object as one of the plain view.
FLIP_MATCH_IOU = 0.5


class CheckpointDetector:
    """A trained detector on ``(N, 4)`` clouds.

    Parameters
    ----------
    ckpt_path : path
        A checkpoint written by gadet's training (``gadet-train fit``).
    device : str
        Torch device, ``"cpu"`` by default.
    seed : int
        The data module's seed (0 by default): the RANSAC plane's per-frame rng derives from it
        and the frame's name, as in ``gadet-train predict``.
    score_threshold : float
        Detections scoring below it are dropped (default 0: all that the model returns, whose
        own floor is its second stage's ``score_threshold``). The shipped weights' operating
        threshold is :func:`gadet.models.pretrained.default_score_threshold`; with
        ``flip_tta``, applied to the fused scores.
    flip_tta : bool
        Fuse the detections of the cloud and of its mirror image (module docstring).
    """

    def __init__(self, ckpt_path: str | os.PathLike, *, device: str = "cpu", seed: int = 0,
                 score_threshold: float = 0.0, flip_tta: bool = False):
        from gadet.models.data.encoder import FrameEncoder
        from gadet.models.lit import GroundAwareDetector

        if not 0.0 <= score_threshold < 1.0:
            raise ValueError(f"score_threshold must be in [0, 1), got {score_threshold}")
        try:
            module = GroundAwareDetector.load_from_checkpoint(
                str(ckpt_path), map_location=device, weights_only=True)
        except Exception as err:  # noqa: BLE001 - any load failure is reported the same way
            raise ValueError(f"checkpoint {ckpt_path} does not load as a gadet detector "
                             f"(weights_only=True): {err}") from err
        self.module = module.eval()
        self.device = torch.device(device)
        self.seed = int(seed)
        self.score_threshold = float(score_threshold)
        self.flip_tta = bool(flip_tta)
        self.encoder = FrameEncoder(module.transform_settings, seed=seed)
        self.classes: tuple[str, ...] = tuple(module.classes)

    def ground_layer(self, model) -> GroundLayer:
        """The heights of a frame's ground model on the grid (filled as the anchors see it)."""
        from gadet.geometry.fill import fill_nearest
        from gadet.geometry.ground import GroundSurface

        grid = self.encoder.grid
        if isinstance(model, GroundSurface):
            heights = fill_nearest(model.height)
        else:
            heights = model.height_grid(grid)
        return GroundLayer(np.asarray(heights, np.float32), (grid.x_min_m, grid.y_min_m),
                           float(grid.cell_size_m))

    @torch.no_grad()
    def __call__(self, points: np.ndarray, *, name: str = "") -> CloudDetections:
        """Detect in one cloud.

        Parameters
        ----------
        points : ndarray of shape (N, 4)
            ``[x, y, z, intensity]`` in the frame the model was trained in (the level lidar
            frame), metres.
        name : str
            ``source/drive/frame_id`` of the frame: seeds the RANSAC plane's rng as the
            predict stream does.

        Returns
        -------
        CloudDetections
        """
        pts = np.asarray(points, np.float32).reshape(-1, 4)
        boxes, scores, labels, model = self._detect(pts, name)
        if self.flip_tta:
            mirrored = pts.copy()
            mirrored[:, 1] *= -1
            b, s, c, _ = self._detect(mirrored, name)
            boxes, scores, labels = fuse_flip_views((boxes, scores, labels),
                                                    (unflip_boxes(b), s, c))
        keep = scores >= self.score_threshold
        boxes, scores, labels = boxes[keep], scores[keep], labels[keep]
        return CloudDetections(boxes=boxes, scores=scores,
                               names=tuple(self.classes[int(c)] for c in labels),
                               ground=self.ground_layer(model))

    def _detect(self, points: np.ndarray, name: str):
        """``(boxes, scores, labels, ground model)`` of one (N, 4) cloud, unthresholded."""
        from gadet.models.data.encoder import collate

        enc = self.encoder
        rng = np.random.default_rng([self.seed, zlib.crc32(name.encode())])
        pts = enc.crop_points(points)
        model = enc.ground_model(pts, rng=rng, filled=False)
        encoded = enc.encode(pts, np.zeros((0, 7), np.float32), [], frame_id=name,
                             ground=model, cropped=True)
        batch = collate([encoded]).to(self.device)
        (det,) = self.module(batch)
        boxes, scores, labels = det.numpy()
        return boxes, scores, labels, model


def unflip_boxes(boxes: np.ndarray) -> np.ndarray:
    """Boxes found in a cloud mirrored across the x-z plane, in the cloud's own frame:
    ``y -> -y`` and ``yaw -> -yaw`` (wrapped to [-pi, pi)); a copy."""
    from gadet.geometry.boxes import wrap_angle

    out = np.array(boxes, dtype=np.float32, copy=True).reshape(-1, 7)
    out[:, 1] *= -1
    out[:, 6] = wrap_angle(-out[:, 6])
    return out


def fuse_flip_views(plain: tuple, mirrored: tuple, *,
                    iou: float = FLIP_MATCH_IOU) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fuse the detections of a cloud and of its mirror image (both in the cloud's frame).

    The boxes of both views, best score first, are taken greedily: each takes the best-scoring
    box of the other view with the same class and BEV IoU >= ``iou`` that no box has taken. A
    pair keeps the better box and the mean of its two scores; a box that pairs with none keeps
    half its score (the other view's score for it is 0).

    Parameters
    ----------
    plain, mirrored : (boxes (M, 7), scores (M,), labels (M,))

    Returns
    -------
    boxes (K, 7) float32, scores (K,) float32, labels (K,) int64
        Best fused score first.
    """
    from gadet.geometry.boxes import iou_bev

    boxes = np.concatenate([np.asarray(plain[0], np.float32).reshape(-1, 7),
                            np.asarray(mirrored[0], np.float32).reshape(-1, 7)])
    scores = np.concatenate([np.asarray(plain[1], np.float32), np.asarray(mirrored[1], np.float32)])
    labels = np.concatenate([np.asarray(plain[2], np.int64), np.asarray(mirrored[2], np.int64)])
    view = np.repeat([0, 1], [len(plain[1]), len(mirrored[1])])
    if len(boxes) == 0:
        return boxes, scores, labels
    overlap = np.asarray(iou_bev(boxes.astype(np.float64), boxes.astype(np.float64)))
    taken = np.zeros(len(boxes), dtype=bool)
    keep, fused = [], []
    for k in np.argsort(-scores, kind="stable"):
        if taken[k]:
            continue
        taken[k] = True
        other = ((view != view[k]) & (labels == labels[k]) & ~taken & (overlap[k] >= iou))
        partner = 0.0
        if other.any():
            j = np.flatnonzero(other)[np.argmax(scores[other])]
            taken[j] = True
            partner = float(scores[j])
        keep.append(k)
        fused.append(0.5 * (float(scores[k]) + partner))
    order = np.argsort(-np.asarray(fused), kind="stable")
    idx = np.asarray(keep)[order]
    return boxes[idx], np.asarray(fused, np.float32)[order], labels[idx]


def kitti_objects(det: CloudDetections, classes, calib=None,
                  image_size: tuple[int, int] = (1242, 375)) -> tuple[list, object]:
    """KITTI ``label_2`` objects (with scores) of one cloud's detections.

    ``calib`` (a :class:`~gadet.datasets.kitti.calib.KittiCalib`) takes the boxes to the
    camera frame; without one, the identity-like default of ``gadet-train predict`` (the
    camera at the lidar, looking along +x). Returns ``(objects, calib used)``.
    """
    from gadet.models.cli import boxes_to_kitti, default_calib

    calib = default_calib(image_size) if calib is None else calib
    index = {c: i for i, c in enumerate(classes)}
    labels = np.array([index[n] for n in det.names], np.int64)
    return boxes_to_kitti(det.boxes, det.scores, labels, list(classes), calib, image_size), calib
