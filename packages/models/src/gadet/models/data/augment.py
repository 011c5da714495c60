"""Training augmentation of one frame (DESIGN.md, "Data flow"): GT sampling onto free ground,
then a random flip, a global rotation and a global scale.

The operations themselves live in :mod:`gadet.geometry.augment` (numpy, rng in, parameters out);
this module only chains them with the data module's settings. GT sampling needs a ground model
of the scene: the encoder's (surface or plane), so that pasted objects stand on the same ground
the detector is trained on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["AugmentSettings", "AugmentParams", "augment_frame"]


@dataclass(frozen=True)
class AugmentSettings:
    """What :func:`augment_frame` does.

    Attributes
    ----------
    gt_samples : mapping of str to int
        GT-sampling quota per class (``{"Car": 15}``); empty for no GT sampling.
    gt_min_points : int
        Database objects with fewer points are never pasted.
    flip_p : float
        Probability of the mirror across the x-z plane.
    rotation_max_rad : float
        Global rotation about +z drawn uniformly in ``[-rotation_max_rad, rotation_max_rad]``.
    scale_range : (float, float)
        Global scale factor drawn uniformly in this range.
    """

    gt_samples: Mapping[str, int] = field(default_factory=dict)
    gt_min_points: int = 5
    flip_p: float = 0.5
    rotation_max_rad: float = np.pi / 4
    scale_range: tuple[float, float] = (0.95, 1.05)

    def __post_init__(self) -> None:
        if not 0.0 <= self.flip_p <= 1.0:
            raise ValueError(f"AugmentSettings: flip_p must be in [0, 1], got {self.flip_p}")
        if self.rotation_max_rad < 0:
            raise ValueError(
                f"AugmentSettings: rotation_max_rad must be >= 0, got {self.rotation_max_rad}"
            )
        lo, hi = self.scale_range
        if not 0 < lo <= hi:
            raise ValueError(
                f"AugmentSettings: scale_range must be 0 < min <= max, got {self.scale_range}"
            )
        bad = {k: v for k, v in self.gt_samples.items() if int(v) < 0}
        if bad:
            raise ValueError(f"AugmentSettings: gt_samples quotas must be >= 0, got {bad}")


@dataclass(frozen=True)
class AugmentParams:
    """What :func:`augment_frame` drew (for logging and replay)."""

    sampled: object | None
    flip: object
    rotation: object
    scale: object


def augment_frame(
    points: np.ndarray,
    boxes: np.ndarray,
    names: Sequence[str],
    *,
    settings: AugmentSettings,
    encoder,
    gt_database,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...], AugmentParams]:
    """Augment one frame; the inputs are not changed.

    Parameters
    ----------
    points : ndarray of shape (N, 4), float32
    boxes : ndarray of shape (M, 7), float32
    names : sequence of str, length M
    settings : AugmentSettings
    encoder : FrameEncoder
        Gives the ground model that GT sampling places objects on.
    gt_database : GtDatabase or None
        Source of pasted objects (``gadet.datasets.shards.read_gt_database``); ``None`` skips GT
        sampling.
    rng : numpy.random.Generator

    Returns
    -------
    points : ndarray of shape (N', 4), float32
    boxes : ndarray of shape (M', 7), float32
    names : tuple of str, length M'
    params : AugmentParams
    """
    from gadet.geometry import augment as aug

    names = tuple(names)
    sampled = None
    if gt_database is not None and any(int(v) > 0 for v in settings.gt_samples.values()):
        ground = encoder.ground_model(encoder.crop_points(points), rng=rng, filled=False)
        points, boxes, new_names, sampled = aug.sample_ground_truth(
            points, boxes, names, ground, gt_database.points, gt_database.boxes, gt_database.names,
            quotas={k: int(v) for k, v in settings.gt_samples.items()},
            min_points=settings.gt_min_points, rng=rng,
            copy=False,  # flip_rotate_scale below makes the new array; the input is only read
        )
        names = tuple(new_names)
    # random_flip, random_rotation and random_scale in one pass (the same draws and arrays)
    points, boxes, drawn = aug.flip_rotate_scale(
        points, boxes, rng=rng, flip_p=settings.flip_p, max_angle_rad=settings.rotation_max_rad,
        min_factor=settings.scale_range[0], max_factor=settings.scale_range[1],
    )
    return (
        np.asarray(points, dtype=np.float32), np.asarray(boxes, dtype=np.float32), names,
        AugmentParams(sampled=sampled, flip=drawn.flip, rotation=drawn.rotation,
                      scale=drawn.scale),
    )
