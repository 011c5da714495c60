"""Detections of raw clouds with a trained checkpoint: the one adapter between gadet.models and
the recording pipelines.

:class:`CheckpointDetector` loads a Lightning checkpoint (``weights_only=True``), encodes each
cloud as the data module encodes a predicted frame (the checkpoint's own input settings, the
frame's ground model, the same per-frame rng for the RANSAC plane), runs the detector in eval
mode and returns :class:`gadet.datasets.shards.detections_mcap.CloudDetections`: boxes in the
frame the points came in, and the ground heights the model used.
"""

from __future__ import annotations

import os
import zlib

import numpy as np
import torch

from gadet.datasets.shards.detections_mcap import CloudDetections, GroundLayer

__all__ = ["CheckpointDetector", "kitti_objects"]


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
        threshold is :func:`gadet.models.pretrained.default_score_threshold`.
    """

    def __init__(self, ckpt_path: str | os.PathLike, *, device: str = "cpu", seed: int = 0,
                 score_threshold: float = 0.0):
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
        from gadet.models.data.encoder import collate

        enc = self.encoder
        rng = np.random.default_rng([self.seed, zlib.crc32(name.encode())])
        pts = enc.crop_points(np.asarray(points, np.float32).reshape(-1, 4))
        model = enc.ground_model(pts, rng=rng, filled=False)
        encoded = enc.encode(pts, np.zeros((0, 7), np.float32), [], frame_id=name,
                             ground=model, cropped=True)
        batch = collate([encoded]).to(self.device)
        (det,) = self.module(batch)
        boxes, scores, labels = det.numpy()
        keep = scores >= self.score_threshold
        boxes, scores, labels = boxes[keep], scores[keep], labels[keep]
        return CloudDetections(boxes=boxes, scores=scores,
                               names=tuple(self.classes[int(c)] for c in labels),
                               ground=self.ground_layer(model))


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
