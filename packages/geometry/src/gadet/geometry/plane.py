"""The uniplanar ground baseline: one RANSAC plane per frame (AVOD; paper, section 3.1 ablation).

It sits behind the same :class:`~gadet.geometry.ground.GroundModel` interface as the local ground
surface, so anchors, height slices, GT sampling and segmentation run unchanged on either; that is
how the paper's ablation (local surface against one plane) is reproduced.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gadet.geometry.grid import BevGrid
from gadet.geometry.ground import DEFAULT_TOLERANCE_M

__all__ = ["PlaneGround", "fit_ransac_plane", "DEFAULT_SENSOR_HEIGHT_M"]

#: Where a plane cannot be fitted (fewer than 3 usable points), the ground is taken as the
#: horizontal plane this far below the sensor: KITTI's HDL-64E sits 1.73 m above the road.
DEFAULT_SENSOR_HEIGHT_M = 1.73


@dataclass(frozen=True)
class PlaneGround:
    """The ground as one plane ``normal . p + offset = 0`` in the lidar frame.

    Attributes
    ----------
    normal : ndarray of shape (3,), float64
        Unit normal with a positive z component (pointing up).
    offset : float
        Metres; the plane's height at the origin is ``-offset / normal[2]``.
    """

    normal: np.ndarray
    offset: float

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or not np.isfinite(self.offset):
            raise ValueError(f"PlaneGround: expected a finite (3,) normal and offset, got {n!r}")
        norm = np.linalg.norm(n)
        if norm == 0 or abs(n[2]) < 1e-6 * norm:
            raise ValueError(f"PlaneGround: the normal must have a z component, got {n!r}")
        sign = 1.0 if n[2] > 0 else -1.0
        object.__setattr__(self, "normal", sign * n / norm)
        object.__setattr__(self, "offset", float(sign * self.offset / norm))

    @classmethod
    def from_coefficients(cls, abcd) -> PlaneGround:
        """From ``[a, b, c, d]`` with ``a x + b y + c z + d = 0`` (lidar frame)."""
        abcd = np.asarray(abcd, dtype=np.float64)
        if abcd.shape != (4,):
            raise ValueError(f"PlaneGround.from_coefficients: expected (4,), got {abcd.shape}")
        return cls(abcd[:3], float(abcd[3]))

    @classmethod
    def horizontal(cls, height_m: float) -> PlaneGround:
        """The plane ``z = height_m``."""
        return cls(np.array([0.0, 0.0, 1.0]), -float(height_m))

    def height_at(self, xy) -> np.ndarray:
        """Plane height (N,) float32 at BEV positions ``xy`` (N, >=2), metres."""
        q = np.asarray(xy, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] < 2:
            raise ValueError(f"height_at: expected xy of shape (N, >=2), got {q.shape}")
        a, b, c = self.normal
        return (-(a * q[:, 0] + b * q[:, 1] + self.offset) / c).astype(np.float32)

    def is_ground(self, points, *, tolerance_m: float = DEFAULT_TOLERANCE_M) -> np.ndarray:
        """Which points are ground: ``z <= plane height + tolerance_m`` (as for the surface).

        Parameters
        ----------
        points : ndarray of shape (N, >=3)

        Returns
        -------
        ndarray of shape (N,), bool
            False for points with NaN coordinates.
        """
        p = np.asarray(points)
        if p.ndim != 2 or p.shape[1] < 3:
            raise ValueError(f"is_ground: expected points of shape (N, >=3), got {p.shape}")
        return p[:, 2] <= self.height_at(p) + np.float32(tolerance_m)

    def height_grid(self, grid: BevGrid) -> np.ndarray:
        """Plane height at each cell centre of ``grid``: (n_x, n_y) float32."""
        xs, ys = grid.cell_centers()
        a, b, c = self.normal
        h = -(a * xs[:, None] + b * ys[None, :] + self.offset) / c
        return h.astype(np.float32)


def fit_ransac_plane(
    points,
    *,
    rng: np.random.Generator,
    iterations: int = 100,
    threshold_m: float = 0.15,
    max_tilt_rad: float = 0.26,
    grid: BevGrid | None = None,
    max_score_points: int = 8192,
    fallback_height_m: float = -DEFAULT_SENSOR_HEIGHT_M,
) -> PlaneGround:
    """Fit the frame's ground plane by RANSAC (AVOD's uniplanar ground).

    Each iteration draws three points and keeps their plane if it tilts at most ``max_tilt_rad``
    from horizontal (walls and car sides are refused); the plane with the most points within
    ``threshold_m`` wins (scored on a random subset of at most ``max_score_points`` points; all
    hypotheses are scored at once) and is refitted by least squares to all its inliers.

    Parameters
    ----------
    points : ndarray of shape (N, >=3)
        Lidar-frame points; only those inside ``grid``'s region and z band take part.
    rng : numpy.random.Generator
        The only source of randomness.
    iterations : int
    threshold_m : float
        Inlier distance to the plane, metres.
    max_tilt_rad : float
        Largest accepted angle between the plane's normal and +z (0.26 rad = 15 degrees).
    grid : BevGrid, optional
        The region of interest (default ``BevGrid()``).
    max_score_points : int
    fallback_height_m : float
        With fewer than 3 usable points, or no acceptable hypothesis, the horizontal plane at
        this height is returned (default: KITTI's road, 1.73 m below the sensor).

    Returns
    -------
    PlaneGround
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"fit_ransac_plane: rng must be a numpy.random.Generator, got {type(rng)}")
    if iterations < 1 or not threshold_m > 0:
        raise ValueError(
            f"fit_ransac_plane: need iterations >= 1 and threshold_m > 0, got {iterations}, "
            f"{threshold_m}"
        )
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"fit_ransac_plane: expected points of shape (N, >=3), got {p.shape}")
    grid = BevGrid() if grid is None else grid
    xyz = p[:, :3].astype(np.float64)
    keep = (
        np.isfinite(xyz).all(axis=1)
        & (xyz[:, 0] >= grid.x_min_m)
        & (xyz[:, 0] < grid.x_max_m)
        & (xyz[:, 1] >= grid.y_min_m)
        & (xyz[:, 1] < grid.y_max_m)
        & (xyz[:, 2] >= grid.z_min_m)
        & (xyz[:, 2] < grid.z_max_m)
    )
    xyz = xyz[keep]
    fallback = PlaneGround.horizontal(fallback_height_m)
    if len(xyz) < 3:
        return fallback

    # all hypotheses at once: (iterations, 3 points, xyz)
    tri = xyz[rng.integers(0, len(xyz), size=(iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-9
    normals[ok] /= norms[ok, None]
    normals[normals[:, 2] < 0] *= -1
    ok &= normals[:, 2] >= np.cos(max_tilt_rad)
    if not ok.any():
        return fallback
    normals, tri = normals[ok], tri[ok]
    offsets = -np.einsum("ij,ij->i", normals, tri[:, 0])
    score_pts = xyz
    if len(xyz) > max_score_points:
        score_pts = xyz[rng.choice(len(xyz), size=max_score_points, replace=False)]
    dist = np.abs(score_pts @ normals.T + offsets[None, :])  # (S, H)
    best = int(np.argmax((dist <= threshold_m).sum(axis=0)))
    normal, offset = normals[best], offsets[best]

    inliers = xyz[np.abs(xyz @ normal + offset) <= threshold_m]
    if len(inliers) >= 3:
        centre = inliers.mean(axis=0)
        # least squares: the direction of least spread of the inliers
        _, _, vt = np.linalg.svd(inliers - centre, full_matrices=False)
        refit = vt[-1] if vt[-1, 2] >= 0 else -vt[-1]
        if refit[2] >= np.cos(max_tilt_rad):
            normal, offset = refit, -float(refit @ centre)
    return PlaneGround(normal, float(offset))
