"""The typed records that the kernels take: small NamedTuples of arrays and scalars.

numba passes a NamedTuple into a kernel as a tuple, so a kernel takes a few records instead of
dozens of positional arguments. The scalars are numpy float32 where the numpy code computes in
float32 (a Python float would make the kernel compute in float64 and lose bit parity). This
module does not import numba: the numpy modules build the records.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["CodeGrid", "FilterScratch", "Labeller", "Lookup", "Lowering", "Slices"]


class CodeGrid(NamedTuple):
    """A BEV grid as the binning sees it: cell ``(x - x0) * inv_cell`` along x (the same along
    y), height code ``(z - z0) * inv_q``; inside when ``0 <= f < n`` on each axis."""

    x0: np.float32
    y0: np.float32
    inv_cell: np.float32
    z0: np.float32
    inv_q: np.float32
    n_x: int
    n_y: int
    n_codes: int


class Lookup(NamedTuple):
    """A surface's height look-up (``GroundSurface.height_at``): the region's corner, ``1 /
    cell_size``, the grid's shape and the (n_x, n_y) float32 heights (NaN where invalid)."""

    x0: np.float32
    y0: np.float32
    inv_cell: np.float32
    n_x: int
    n_y: int
    height: np.ndarray


class Labeller(NamedTuple):
    """``GroundSurface.is_ground`` of one point (``_kernels.ground.point_is_ground``): the
    :class:`CodeGrid` scalars with ``bx, by, bz`` the float32 bit patterns of ``n_x, n_y,
    n_codes`` (the region test is an unsigned compare of the bits), the heights, the tolerance."""

    x0: np.float32
    y0: np.float32
    inv_cell: np.float32
    z0: np.float32
    inv_q: np.float32
    bx: np.uint32
    by: np.uint32
    bz: np.uint32
    height: np.ndarray
    tolerance: np.float32


class Lowering(NamedTuple):
    """The coarse ground for ``_kernels.ground.filter_decode`` (``block`` 0: none): a decoded
    cell above its block's ``limit`` takes its block's ``ground``, and then no more than its
    block's ``cap`` (+inf: no cap); ``ground``, ``limit`` and ``cap`` (b_x * b_y,) float32 row
    by row, ``b_y`` blocks a row; ``ground_row``, ``limit_row``, ``cap_row`` (n_y,) float32
    scratch, one output row's values."""

    block: int
    b_y: int
    ground: np.ndarray
    limit: np.ndarray
    cap: np.ndarray
    ground_row: np.ndarray
    limit_row: np.ndarray
    cap_row: np.ndarray


class FilterScratch(NamedTuple):
    """The compiled min filter's work rows (``_kernels.ground.filter_decode``), int16 but for
    the flags: the ring of y-passes (2 r + 1, n_y) and its flags (2 r + 1,) bool, two rows
    of the y-pass (n_y + 2 r,), one output row and the running prefix (n_y,), and a ring of
    (2 r + 1,) bool flags of which grid rows hold a point."""

    ring: np.ndarray
    ring_full: np.ndarray
    row_a: np.ndarray
    row_b: np.ndarray
    acc: np.ndarray
    prefix: np.ndarray
    seen: np.ndarray


class Slices(NamedTuple):
    """The BEV height slices: the bottom (metres above ground, float32), the thickness of one
    slice (float32), their number, and the density table (float32, indexed by a capped count)."""

    bottom: np.float32
    thickness: np.float32
    n_slices: int
    density: np.ndarray
