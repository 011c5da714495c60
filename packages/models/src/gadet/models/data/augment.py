"""Training augmentation of one frame (docs/design.md, "Data flow"): optionally the frame's own
objects lose or thin one part (off by default), then GT sampling onto free ground, then a random
flip, a global rotation and a global scale.

The operations themselves live in :mod:`gadet.geometry.augment` (numpy, rng in, parameters out);
this module only chains them with the data module's settings. GT sampling needs a ground model
of the scene: the encoder's (surface or plane), so that pasted objects stand on the same ground
the detector is trained on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "AugmentSettings", "AugmentParams", "augment_frame", "bridge_ring_gaps", "ring_gap_cells",
]


@dataclass(frozen=True)
class AugmentSettings:
    """What :func:`augment_frame` does.

    Attributes
    ----------
    gt_samples : mapping of str to int
        GT-sampling quota per class (default: Car 15, Pedestrian 10, Cyclist 10); empty for no
        GT sampling.
    gt_min_points : int
        Database objects with fewer points are never pasted.
    gt_ground_gap_m : float
        GT sampling's ground surface is grown into empty cells up to this far from an observed
        ground cell before the "ground under the whole footprint" test (``GroundSurface.fill``).
        A spinning lidar leaves empty cells between its rings: a 64-beam sensor's rings lie
        0.5 to 1.5 m apart on the road at 15 to 40 m, so at 0.1 or 0.2 m cells every footprint
        there holds empty cells, and on the 9 KITTI frames the unfilled surface let GT sampling
        place nothing at all (0 of 35 quota slots per frame, at either resolution). Growing it by
        1.0 m places 7.5 objects per frame at 0.2 m and 7.5 at 0.1 m (3 to 12; the 9 frames x 4
        seeds, the data module's default quotas); occlusion shadows wider
        than 2 m (behind cars, walls) stay unfilled, and the free-space and ground-point tests
        (steps 3 and 4 of :mod:`gadet.geometry.augment`) still read only observed points.
        0 keeps the unfilled surface. The plane has no empty cells and ignores it.
    flip_p : float
        Probability of the mirror across the x-z plane.
    rotation_max_rad : float
        Global rotation about +z drawn uniformly in ``[-rotation_max_rad, rotation_max_rad]``.
    scale_range : (float, float)
        Global scale factor drawn uniformly in this range.
    part_drop_p, part_sparsify_p : float
        Per labelled object of the frame (not the pasted ones), the probability that one of its
        six parts loses its points, and that one keeps each point with a probability drawn in
        ``part_keep_range`` (:func:`gadet.geometry.augment.drop_object_parts`, SE-SSD's
        shape-aware dropout and sparsify). 0 (default): off, and no draw is made.
    part_keep_range : (float, float)
        See ``part_sparsify_p``.
    """

    gt_samples: Mapping[str, int] = field(
        default_factory=lambda: {"Car": 15, "Pedestrian": 10, "Cyclist": 10}
    )
    gt_min_points: int = 5
    gt_ground_gap_m: float = 1.0
    flip_p: float = 0.5
    rotation_max_rad: float = np.pi / 4
    scale_range: tuple[float, float] = (0.95, 1.05)
    part_drop_p: float = 0.0
    part_sparsify_p: float = 0.0
    part_keep_range: tuple[float, float] = (0.2, 0.8)

    def __post_init__(self) -> None:
        from gadet.geometry.augment.parts import check_part_settings

        check_part_settings(self.part_drop_p, self.part_sparsify_p, self.part_keep_range,
                            owner="AugmentSettings", prefix="part_")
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
        if not self.gt_ground_gap_m >= 0:
            raise ValueError(
                f"AugmentSettings: gt_ground_gap_m must be >= 0, got {self.gt_ground_gap_m}"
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
    parts: object | None = None


def bridge_ring_gaps(ground, gap_m: float):
    """A ground surface grown ``gap_m`` into its empty cells (see ``gt_ground_gap_m``).

    Other ground models (the plane) and ``gap_m = 0`` come back as they are.
    """
    from gadet.geometry.ground import GroundSurface
    from gadet.models.data.encoder import fill_within

    if gap_m <= 0 or not isinstance(ground, GroundSurface):
        return ground
    return GroundSurface(ground.grid, fill_within(ground.height, gap_m / ground.grid.cell_size_m))


def ring_gap_cells(ground, gap_m: float) -> float:
    """``gt_ground_gap_m`` in cells of ``ground`` (a surface; 0 for other models): the
    ``bridge_cells`` of :func:`gadet.geometry.augment.sample_ground_truth`, which reads the
    surface of :func:`bridge_ring_gaps` only at the footprints, not over the whole grid."""
    from gadet.geometry.ground import GroundSurface

    if gap_m <= 0 or not isinstance(ground, GroundSurface):
        return 0.0
    return gap_m / ground.grid.cell_size_m


def augment_frame(
    points: np.ndarray,
    boxes: np.ndarray,
    names: Sequence[str],
    *,
    settings: AugmentSettings,
    encoder,
    gt_database,
    rng: np.random.Generator,
    crop: bool = False,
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
    crop : bool
        Also crop the points to the encoder's grid, in the global transforms' pass: the result
        is then ``encoder.crop_points`` of the augmented points (the same rows), ready for
        ``encoder.encode(..., cropped=True)``, without a second pass over the frame. The boxes
        are not cropped (``FrameEncoder.filter_gt`` does that).

    Returns
    -------
    points : ndarray of shape (N', 4), float32
    boxes : ndarray of shape (M', 7), float32
    names : tuple of str, length M'
    params : AugmentParams
    """
    from gadet.geometry import augment as aug

    names = tuple(names)
    parts = None
    if settings.part_drop_p > 0 or settings.part_sparsify_p > 0:
        points, parts = aug.drop_object_parts(
            points, boxes, rng=rng, drop_p=settings.part_drop_p,
            sparsify_p=settings.part_sparsify_p, keep_range=settings.part_keep_range,
            min_points=settings.gt_min_points)
    sampled = None
    if gt_database is not None and any(int(v) > 0 for v in settings.gt_samples.values()):
        ground = encoder.scene_ground(points, rng=rng)
        # the points stay in parts: flip_rotate_scale below writes the frame in its own pass
        points, boxes, new_names, sampled = aug.sample_ground_truth_parts(
            points, boxes, names, ground, gt_database.points, gt_database.boxes, gt_database.names,
            quotas={k: int(v) for k, v in settings.gt_samples.items()},
            min_points=settings.gt_min_points, rng=rng,
            bridge_cells=ring_gap_cells(ground, settings.gt_ground_gap_m),
        )
        names = tuple(new_names)
    # random_flip, random_rotation and random_scale in one pass (the same draws and arrays)
    points, boxes, drawn = aug.flip_rotate_scale(
        points, boxes, rng=rng, flip_p=settings.flip_p, max_angle_rad=settings.rotation_max_rad,
        min_factor=settings.scale_range[0], max_factor=settings.scale_range[1],
        region=encoder.grid if crop else None,
    )
    return (
        np.asarray(points, dtype=np.float32), np.asarray(boxes, dtype=np.float32), names,
        AugmentParams(sampled=sampled, flip=drawn.flip, rotation=drawn.rotation,
                      scale=drawn.scale, parts=parts),
    )
