"""Ground-relative BEV input features (paper, section 3.2; AVOD's BEV maps).

Heights are measured from the ground model, not from the sensor: that is the paper's change to
AVOD, so a car on a slope fills the same slices as a car on flat road. AVOD's defaults are kept:
5 slices from -0.2 to 2.3 m above the ground, each holding the max height of its points in each
cell, normalised to [0, 1] within the slice, plus one density channel
``min(1, log(n + 1) / log(16))`` over the points of the whole slice range.

Shapes: ``C = n_slices + 1`` channels over the grid, ``(C, n_x, n_y)``, channel-first.
"""

from __future__ import annotations

import numpy as np

from gadet.geometry.grid import BevGrid
from gadet.geometry.ground import GroundModel, _cells

__all__ = ["bev_features"]


def bev_features(
    points,
    grid: BevGrid,
    ground: GroundModel,
    *,
    slice_min_m: float = -0.2,
    slice_max_m: float = 2.3,
    n_slices: int = 5,
) -> np.ndarray:
    """Height slices above the ground and a density channel.

    Parameters
    ----------
    points : ndarray of shape (N, >=3)
        Lidar-frame points; those outside the grid's region or z band are ignored.
    grid : BevGrid
    ground : GroundModel
        Its ``height_at`` gives each point's ground height; where that is NaN (a position the
        model knows nothing about), ``height_grid(grid)`` (the filled surface) is used.
    slice_min_m, slice_max_m : float
        The slice range, metres above the ground.
    n_slices : int

    Returns
    -------
    ndarray of shape (n_slices + 1, n_x, n_y), float32
        Channels ``0 .. n_slices - 1``: in each cell, ``(max height above ground - slice bottom)
        / slice thickness`` of the slice's points, in [0, 1], and 0 in cells without points in
        the slice. Channel ``n_slices``: density of the points in the whole slice range.
    """
    if n_slices < 1 or not slice_max_m > slice_min_m:
        raise ValueError(
            f"bev_features: need n_slices >= 1 and slice_max_m > slice_min_m, got {n_slices}, "
            f"[{slice_min_m}, {slice_max_m}]"
        )
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"bev_features: expected points of shape (N, >=3), got {p.shape}")
    p = p.astype(np.float32, copy=False)
    n_x, n_y = grid.shape
    n_cells = n_x * n_y
    out = np.zeros((n_slices + 1, n_x, n_y), dtype=np.float32)
    i, j, _, outside = _cells(p, grid)
    inside = ~outside
    if not inside.any():
        return out
    p, i, j = p[inside], i[inside], j[inside]
    lin = i.astype(np.int64) * n_y + j

    h_ground = np.asarray(ground.height_at(p[:, :2]), dtype=np.float32)
    missing = np.isnan(h_ground)
    if missing.any():
        filled = np.asarray(ground.height_grid(grid), dtype=np.float32).reshape(-1)
        h_ground = np.where(missing, filled[lin], h_ground)
    above = p[:, 2] - h_ground
    thickness = (slice_max_m - slice_min_m) / n_slices
    rel = (above - np.float32(slice_min_m)) / np.float32(thickness)  # slice k: k <= rel < k + 1
    in_range = (rel >= 0) & (rel < n_slices)  # NaN ground (no height anywhere) drops out here
    rel, lin = rel[in_range], lin[in_range]
    k = np.floor(rel).astype(np.int64)
    heights = out[:n_slices].reshape(-1)
    np.maximum.at(heights, k * n_cells + lin, (rel - k).astype(np.float32))

    counts = np.bincount(lin, minlength=n_cells).astype(np.float32)
    out[n_slices] = np.minimum(1.0, np.log1p(counts) / np.log(16.0)).reshape(n_x, n_y)
    return out
