"""The local ground surface (paper, section 3.1) and the ground-model interface.

Algorithm (``docs/design.md``, "The ground surface"):

1. Bin the points into the BEV grid (0.1 m cells over the region of interest; points outside the
   region's x/y extent or its z band are ignored) and keep the maximum z of each cell: the height
   map. Empty cells are invalid.
2. Min-filter the height map over a square window of ``window_m`` (the method's only parameter),
   ignoring invalid cells. The result, the ground surface, is a local ground height for every
   valid cell: under an object, the window reaches past the object's footprint to lower cells, the
   tops of ground cells.
   With ``max_rise_m`` (off by default), a cell more than that above the coarse ground, the same
   method on 0.4 m blocks with a wider window (:mod:`gadet.geometry.coarse_ground`), lies on an
   object wider than the window and takes the coarse ground's height (a wider window far out,
   ``coarse_far_window_m``); no cell lies more than that above the coarse ground limited to a
   slope (``coarse_slope``).
3. A point is ground when ``z <= surface(cell) + tolerance_m`` (:meth:`GroundSurface.is_ground`).
4. :meth:`GroundSurface.fill` grows the valid surface into empty cells (needed for anchors).

The numpy code below (int16 height codes, a separable min filter by doubling) is the definition,
not the naive float version (bench/_reference.py), because the compiled path reproduces it bit
for bit; the naive surface equals it up to the quantisation (half a 0.2 mm code). Where numba is
installed the same functions run :mod:`gadet.geometry._kernels.ground` (tests/geometry/
test_jit.py). Three choices make the numpy code fast:

- Heights are binned as int16 codes, ``floor((z - z_min) / quantum)`` with ``quantum = (z_max -
  z_min) / N_HEIGHT_CODES``: ``np.maximum.at`` on int16 is fast, and the filter moves half the
  bytes of float32. Quantisation is monotone, so it commutes with max and min: the surface is
  exactly the quantised float surface (the torch twin in ``gadet.models.twins.ground`` relies
  on this).
- An empty cell holds ``INT16_MIN`` while binning (the identity of max) and becomes ``INT16_MAX``
  (the identity of min) by one wrapping ``- 1``: the min filter ignores it without a mask.
- The min filter is separable and done by doubling (windows 1, 2, 4, 8, 16, then two overlapping
  16-windows make 31), each step one contiguous ``np.minimum`` over the flat, padded buffer.

Cell assignment uses float32 ``(x - x_min) * (1 / cell_size)`` (shared by binning, look-ups and
the torch twin, so a point always looks up the cell it was binned in); it can differ from
:meth:`BevGrid.cell_index` (float64) only for points within float32 rounding of a cell edge.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from gadet.geometry._kernels import numba_enabled
from gadet.geometry.coarse_ground import (
    DEFAULT_COARSE_FAR_RANGE_M,
    DEFAULT_COARSE_FAR_WINDOW_M,
    DEFAULT_COARSE_SLOPE,
    DEFAULT_COARSE_WINDOW_M,
    coarse_ground_codes,
    coarse_setting,
    far_blocks,
    lower_onto_coarse,
    slope_caps,
)
from gadet.geometry.coarse_ground import close_pits as _fill_pits_numpy
from gadet.geometry.fill import fill_nearest, fill_within
from gadet.geometry.grid import BevGrid

__all__ = [
    "N_HEIGHT_CODES", "DEFAULT_FILL_PITS", "DEFAULT_WINDOW_M", "DEFAULT_TOLERANCE_M", "GroundModel",
    "GroundSurface", "estimate_ground_surface", "segment_ground", "window_cells",
    "height_codes_scale", "point_cells",
]

#: Default min-filter window, metres (19 cells at 0.1 m). The window must reach from any cell on
#: an object to a ground cell beside it (its half covers a car's half-width), and stay local: on
#: a slope or beside a kerb the surface drops by the height difference within half a window.
#: Wider windows leak less and recall less flat road; the trade-off is the window sweep of
#: bench/bench_ground.py (BENCHMARKS.md).
DEFAULT_WINDOW_M = 1.9

#: Default tolerance of :meth:`GroundSurface.is_ground`, metres: above the lidar's range noise
#: (~2 cm) plus the roughness and camber of a road within one window, and below the 0.3 m above
#: an object's bottom from which the benchmark counts leaks (0.3 m itself doubles the leak).
DEFAULT_TOLERANCE_M = 0.25

#: Whether :func:`estimate_ground_surface` raises the height map's pits narrower than 3 cells
#: before the min filter (a 3 x 3 closing): one cell whose only returns lie below the road
#: (multipath under cars, a drain) pulls the surface down for a whole window around it. Off by
#: default, the paper's method as published and what the detector uses;
#: ``segment_ground(..., window_m=1.7, fill_pits=True)`` is the segmentation setting.
DEFAULT_FILL_PITS = False

#: Heights are binned as int16 codes over the grid's z band: ``quantum = (z_max - z_min) /
#: N_HEIGHT_CODES`` (0.2 mm for a 6 m band, far below the lidar's ~2 cm noise), inside int16.
N_HEIGHT_CODES = 30000

_EMPTY_BIN = np.int16(np.iinfo(np.int16).min)
_EMPTY = np.int16(np.iinfo(np.int16).max)


@runtime_checkable
class GroundModel(Protocol):
    """What every ground model offers: the surface and the plane behave the same downstream."""

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """Ground height (N,) float, metres, at BEV positions ``xy`` (N, >=2); NaN where unknown."""
        ...

    def is_ground(self, points: np.ndarray, *, tolerance_m: float) -> np.ndarray:
        """(N,) bool: which of the points (N, >=3) are ground (``z <= height + tolerance_m``)."""
        ...

    def height_grid(self, grid: BevGrid) -> np.ndarray:
        """(n_x, n_y) float32: ground height at the cell centres of ``grid``; NaN where unknown."""
        ...


def window_cells(window_m: float, cell_size_m: float) -> int:
    """The min filter's half-width ``r`` in cells; the window spans ``2 r + 1`` cells.

    ``r = floor(window_m / (2 cell_size_m))``: an odd cell count of ``window_m / cell_size_m``
    is kept, an even one is rounded up to the next odd count (3.0 m at 0.1 m: 31 cells).

    Raises
    ------
    ValueError
        When ``window_m`` is smaller than one cell, or not finite.
    """
    if not np.isfinite(window_m) or window_m < cell_size_m * (1 - 1e-9):
        raise ValueError(
            f"window_m must be at least one cell ({cell_size_m} m) and finite, got {window_m}"
        )
    return int(np.floor(window_m / (2.0 * cell_size_m) + 1e-6))


def height_codes_scale(grid: BevGrid) -> tuple[np.float32, np.float32]:
    """The int16 height code's ``(z_min, 1 / quantum)`` as float32, shared with the torch twin.

    ``code = floor((z - z_min) * (1 / quantum))`` for z in the band; the code's height is
    ``z_min + (code + 0.5) * quantum``.
    """
    quantum = (grid.z_max_m - grid.z_min_m) / N_HEIGHT_CODES
    return np.float32(grid.z_min_m), np.float32(1.0 / quantum)


def _check_xyz(p: np.ndarray, what: str) -> None:
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"{what}: expected points of shape (N, >=3) [x, y, z, ...], got {p.shape}")


def _xyz(points, what: str) -> np.ndarray:
    p = np.asarray(points)
    _check_xyz(p, what)
    return p if p.dtype == np.float32 else p.astype(np.float32)


def _float_bits(x: float) -> np.uint32:
    return np.array(x, dtype=np.float32).view(np.uint32)[()]


def point_cells(p: np.ndarray, grid: BevGrid) -> tuple[np.ndarray, ...]:
    """The cell and height code each point bins into: the surface's, the BEV's and the anchors'.

    Parameters
    ----------
    p : ndarray of shape (N, >=3), float32
    grid : BevGrid

    Returns
    -------
    i, j : ndarray of shape (N,), int32
        ``(x - x_min) * (1 / cell_size)`` in float32, truncated (the same along y).
    codes : ndarray of shape (N,), int16
        ``floor((z - z_min) / quantum)`` (:func:`height_codes_scale`).
    outside : ndarray of shape (N,), bool
        Outside the region or z band, or a NaN coordinate; ``i, j, codes`` are garbage there.
    """
    n_x, n_y = grid.shape
    inv = np.float32(1.0 / grid.cell_size_m)
    z0, inv_q = height_codes_scale(grid)
    fx = p[:, 0] - np.float32(grid.x_min_m)
    fx *= inv
    fy = p[:, 1] - np.float32(grid.y_min_m)
    fy *= inv
    fz = p[:, 2] - z0
    fz *= inv_q
    # 0 <= f < n in one unsigned compare: non-negative floats order like their bit patterns,
    # and negative floats (sign bit set) and NaN compare above every bound.
    outside = fx.view(np.uint32) >= _float_bits(n_x)
    outside |= fy.view(np.uint32) >= _float_bits(n_y)
    outside |= fz.view(np.uint32) >= _float_bits(N_HEIGHT_CODES)
    with np.errstate(invalid="ignore"):  # garbage where outside, never used
        return fx.astype(np.int32), fy.astype(np.int32), fz.astype(np.int16), outside


def _decode(
    codes: np.ndarray, grid: BevGrid, *, empty: np.ndarray, nan_bits: np.ndarray
) -> np.ndarray:
    """Heights (float32, NaN where ``empty``) of the filtered, shifted (code - 1) int16 codes."""
    z0, inv_q = height_codes_scale(grid)
    q = np.float32(1.0) / inv_q
    out = np.empty(codes.shape, dtype=np.float32)
    np.multiply(codes, q, out=out, casting="unsafe")
    # a code's height is z0 + (code + 0.5) q; the stored codes are shifted by -1
    out += z0 + np.float32(1.5) * q
    # NaN where empty, branch-free: OR-ing the quiet-NaN exponent bits into a float makes it NaN
    np.multiply(empty, np.int32(0x7FC00000), out=nan_bits)
    bits = out.view(np.int32)
    np.bitwise_or(bits, nan_bits, out=bits)
    return out


@dataclass(frozen=True)
class GroundSurface:
    """A local ground height per BEV cell (paper, section 3.1).

    Attributes
    ----------
    grid : BevGrid
    height : ndarray of shape (n_x, n_y), float32
        Ground height in metres (lidar frame); NaN where the cell is invalid (no points, or not
        yet filled).
    """

    grid: BevGrid
    height: np.ndarray

    def __post_init__(self) -> None:
        if self.height.shape != self.grid.shape:
            raise ValueError(
                f"GroundSurface: height must have the grid's shape {self.grid.shape}, "
                f"got {self.height.shape}"
            )

    @property
    def valid(self) -> np.ndarray:
        """(n_x, n_y) bool: cells with a ground height."""
        return ~np.isnan(self.height)

    def _lookup(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i, j, _, outside = point_cells(p, self.grid)
        lin = i * self.grid.shape[1]
        lin += j
        np.copyto(lin, 0, where=outside)
        h = self.height.reshape(-1)[lin]
        np.copyto(h, np.float32(np.nan), where=outside)
        return h, outside

    def height_at(self, xy) -> np.ndarray:
        """Ground height at BEV positions.

        Parameters
        ----------
        xy : ndarray of shape (N, >=2)
            Lidar-frame positions, metres.

        Returns
        -------
        ndarray of shape (N,), float32
            The surface height of each position's cell; NaN outside the region or in invalid cells.
        """
        q = np.asarray(xy)
        if q.ndim != 2 or q.shape[1] < 2:
            raise ValueError(f"height_at: expected xy of shape (N, >=2), got {q.shape}")
        return self._height_at(q)

    def _height_at(self, q: np.ndarray, *, compiled: bool | None = None) -> np.ndarray:
        """:meth:`height_at` of checked positions; ``compiled`` picks the numba kernel (default:
        :func:`gadet.geometry._kernels.numba_enabled`) or the numpy code, the reference."""
        if (numba_enabled() if compiled is None else compiled) and self._compiles(q):
            from gadet.geometry._kernels import ground as kernels  # imports numba

            lookup = kernels.lookup(self)
            if lookup is not None:
                out = np.empty(len(q), dtype=np.float32)
                kernels.heights_at(q, lookup, out)
                return out
        z_mid = np.float32(0.5 * (self.grid.z_min_m + self.grid.z_max_m))  # any z inside the band
        p = np.zeros((len(q), 3), dtype=np.float32)
        p[:, :2] = q[:, :2]
        p[:, 2] = z_mid
        return self._lookup(p)[0]

    def _compiles(self, q: np.ndarray) -> bool:
        """Whether the compiled look-ups take these coordinates: native float32 or float64 (the
        numpy code handles every other dtype) on a native float32 surface."""
        return (q.dtype == np.float32 or q.dtype == np.float64) and self.height.dtype == np.float32

    def is_ground(self, points, *, tolerance_m: float = DEFAULT_TOLERANCE_M) -> np.ndarray:
        """Which points are ground: ``z <= surface(cell) + tolerance_m``.

        The test is one-sided. The surface is the lowest cell top in the window, so real ground
        points lie at or just above it, and points below it are ground too (range noise under the
        cell's max, the far side of a dip); an object's points lie well above it. A two-sided
        ``|z - s| <= tol`` would only lose such ground points and gains nothing against the leak
        metric, which counts points well above the ground.

        Parameters
        ----------
        points : ndarray of shape (N, >=3)
        tolerance_m : float

        Returns
        -------
        ndarray of shape (N,), bool
            False for points outside the region or z band, in invalid cells, or with NaN coords.
        """
        p = np.asarray(points)
        _check_xyz(p, "is_ground")
        return self._is_ground(p, tolerance_m)

    def _is_ground(
        self, p: np.ndarray, tolerance_m: float, *, compiled: bool | None = None
    ) -> np.ndarray:
        """:meth:`is_ground` of checked points; ``compiled`` as in :meth:`_height_at`."""
        if (numba_enabled() if compiled is None else compiled) and self._compiles(p):
            from gadet.geometry._kernels import ground as kernels  # imports numba

            out = np.empty(len(p), dtype=bool)
            kernels.ground_labels(p, kernels.labeller(self, tolerance_m), out)
            return out
        p = _xyz(p, "is_ground")
        h, _ = self._lookup(p)
        return p[:, 2] <= h + np.float32(tolerance_m)

    def fill(self, k_cells: int) -> GroundSurface:
        """Morphological interpolation: grow the valid surface into empty cells out to k cells.

        :func:`gadet.geometry.fill.fill_within` of the heights (``fill_nearest`` for ``np.inf``);
        the design takes ``k = d / 2`` (:func:`gadet.geometry.fill.half_diagonal_cells`).

        Parameters
        ----------
        k_cells : int or float
            ``>= 0``; ``np.inf`` fills every cell (when any cell is valid).

        Returns
        -------
        GroundSurface
            A new surface; valid cells keep their heights.
        """
        if not k_cells >= 0:
            raise ValueError(f"fill: k_cells must be >= 0, got {k_cells}")
        if np.isinf(k_cells):
            return GroundSurface(self.grid, fill_nearest(self.height))
        return GroundSurface(self.grid, fill_within(self.height, k_cells))

    def height_grid(self, grid: BevGrid | None = None) -> np.ndarray:
        """Ground height at each cell centre of ``grid`` (default: the surface's own grid).

        The surface filled everywhere (``fill(np.inf)``), so anchors and height slices have a
        ground height in occluded places too: it covers the design's ``k = d / 2`` fill for any
        anchor size, and beyond it the nearest valid height is the best local guess. NaN only
        when no cell is valid (an empty frame). Centres of ``grid`` outside this surface's region
        take the nearest cell at the region's edge.

        Returns
        -------
        ndarray of shape grid.shape, float32
        """
        full = self.fill(np.inf).height
        if grid is None or grid == self.grid:
            return full
        xs, ys = grid.cell_centers()
        n_x, n_y = self.grid.shape
        i = np.clip(np.floor((xs - self.grid.x_min_m) / self.grid.cell_size_m), 0, n_x - 1)
        j = np.clip(np.floor((ys - self.grid.y_min_m) / self.grid.cell_size_m), 0, n_y - 1)
        return full[np.ix_(i.astype(np.int64), j.astype(np.int64))].astype(np.float32)


def estimate_ground_surface(
    points,
    grid: BevGrid | None = None,
    *,
    window_m: float = DEFAULT_WINDOW_M,
    fill_pits: bool = DEFAULT_FILL_PITS,
    max_rise_m: float | None = None,
    coarse_window_m: float = DEFAULT_COARSE_WINDOW_M,
    coarse_slope: float | None = DEFAULT_COARSE_SLOPE,
    coarse_far_window_m: float | None = DEFAULT_COARSE_FAR_WINDOW_M,
    coarse_far_range_m: float = DEFAULT_COARSE_FAR_RANGE_M,
) -> GroundSurface:
    """Estimate the local ground surface of one frame (paper, section 3.1).

    Parameters
    ----------
    points : ndarray of shape (N, >=3)
        Lidar-frame points, metres (float32 is fastest; other dtypes are converted).
        Points outside the grid's x/y region or z band are ignored.
    grid : BevGrid, optional
        The BEV grid (default ``BevGrid()``: 0.1 m cells over 100 x 60 m, z in [-3, 3) m).
    window_m : float
        The min filter's square window edge, metres (see ``DEFAULT_WINDOW_M``; the exact cell
        count is given by :func:`window_cells`).
    fill_pits : bool
        Raise pits of the height map narrower than 3 cells before the min filter (a 3 x 3
        closing; see ``DEFAULT_FILL_PITS``). Off by default: the paper's method.
    max_rise_m : float, optional
        Lower every cell more than this above the coarse ground (the same method on 0.4 m blocks
        with a ``coarse_window_m`` window) to the coarse ground: the surface no longer rides on
        objects wider than its window (:mod:`gadet.geometry.coarse_ground`). None (default):
        off, the paper's method.
    coarse_window_m : float
        The coarse ground's window, metres (``DEFAULT_COARSE_WINDOW_M``, 9 blocks).
    coarse_slope : float, optional
        With ``max_rise_m``: no cell lies more than ``max_rise_m`` above the coarse ground
        limited to this rise per metre (``DEFAULT_COARSE_SLOPE``); None: no such cap.
    coarse_far_window_m : float, optional
        With ``max_rise_m``: the coarse ground's window beyond ``coarse_far_range_m`` of the
        sensor, metres (``DEFAULT_COARSE_FAR_WINDOW_M``), where the lidar's rings lie far apart
        on the road; None: ``coarse_window_m`` everywhere.
    coarse_far_range_m : float
        Where that window begins, metres (``DEFAULT_COARSE_FAR_RANGE_M``).

    Returns
    -------
    GroundSurface
        Valid exactly in the cells that hold at least one point of the region.

    Raises
    ------
    ValueError
        For points not shaped (N, >=3), a NaN coordinate, a window smaller than one cell (one
        block for ``coarse_window_m``), or a negative ``max_rise_m`` or ``coarse_slope``.
    """
    return _estimate(points, grid, window_m, tolerance_m=None, fill_pits=fill_pits,
                     coarse=coarse_setting(max_rise_m, coarse_window_m, _cell(grid),
                                           coarse_slope, coarse_far_window_m,
                                           coarse_far_range_m))[0]


def segment_ground(
    points,
    grid: BevGrid | None = None,
    *,
    window_m: float = DEFAULT_WINDOW_M,
    tolerance_m: float = DEFAULT_TOLERANCE_M,
    fill_pits: bool = DEFAULT_FILL_PITS,
    max_rise_m: float | None = None,
    coarse_window_m: float = DEFAULT_COARSE_WINDOW_M,
    coarse_slope: float | None = DEFAULT_COARSE_SLOPE,
    coarse_far_window_m: float | None = DEFAULT_COARSE_FAR_WINDOW_M,
    coarse_far_range_m: float = DEFAULT_COARSE_FAR_RANGE_M,
) -> tuple[GroundSurface, np.ndarray]:
    """Estimate the surface and label the points in one pass (paper, section 3.1, steps 1-3).

    The same result as ``s = estimate_ground_surface(...); s, s.is_ground(points, ...)``, but the
    points' cells are computed once and the labels read the filtered codes directly.

    Returns
    -------
    surface : GroundSurface
    is_ground : ndarray of shape (N,), bool
    """
    return _estimate(points, grid, window_m, tolerance_m=tolerance_m, fill_pits=fill_pits,
                     coarse=coarse_setting(max_rise_m, coarse_window_m, _cell(grid),
                                           coarse_slope, coarse_far_window_m,
                                           coarse_far_range_m))


def _cell(grid: BevGrid | None) -> float:
    return (BevGrid() if grid is None else grid).cell_size_m


def _estimate(points, grid, window_m, *, tolerance_m, fill_pits=DEFAULT_FILL_PITS,
              coarse=None, compiled=None):
    """The surface (and labels when ``tolerance_m`` is given); ``compiled`` picks the numba
    kernels (default: :func:`gadet.geometry._kernels.numba_enabled`) or the numpy code."""
    grid = BevGrid() if grid is None else grid
    r = window_cells(window_m, grid.cell_size_m)
    p = _xyz(points, "estimate_ground_surface")
    n_x, n_y = grid.shape
    if len(p) == 0:
        empty_surface = GroundSurface(grid, np.full((n_x, n_y), np.nan, dtype=np.float32))
        return empty_surface, np.zeros(0, dtype=bool)
    if numba_enabled() if compiled is None else compiled:
        return _estimate_compiled(p, grid, r, tolerance_m, fill_pits, coarse)
    i, j, codes, outside = point_cells(p, grid)
    _refuse_non_finite(p)

    # 1. the height map, int16 codes, in a flat buffer padded by r cells of "empty" on each side
    y_p = n_y + 2 * r
    size = (n_x + 2 * r) * y_p
    lin = i * y_p
    lin += j
    lin += r * y_p + r
    np.copyto(lin, size, where=outside)  # outside points go to a spare slot past the grid
    work = _workspace(n_x, n_y, r)
    hmap = work.hmap
    hmap.fill(_EMPTY_BIN)
    np.maximum.at(hmap, lin, codes)
    if fill_pits:
        grid_cells = hmap[:size].reshape(n_x + 2 * r, y_p)[r : r + n_x, r : r + n_y]
        _fill_pits_numpy(grid_cells, *work.pits)
    if coarse is not None:  # the coarse ground, from the same (pit-filled) height map
        bins = hmap[:size].reshape(n_x + 2 * r, y_p)[r : r + n_x, r : r + n_y]
        far = (None if coarse.far_window_blocks is None
               else far_blocks(grid, coarse.block, coarse.far_range_m))
        coarse_codes = coarse_ground_codes(bins, coarse.block, coarse.window_blocks,
                                           far_window_blocks=coarse.far_window_blocks, far=far)
    # INT16_MIN - 1 wraps to INT16_MAX: empty cells become the min filter's identity.
    with np.errstate(over="ignore"):
        np.subtract(hmap, np.int16(1), out=hmap)
    hmap = hmap[:size]

    # 2. separable min filter over (2r+1) x (2r+1) cells, by doubling on the flat buffer;
    # the result for cell (i, j) sits at i * y_p + j
    surf = _min_filter_flat(hmap, window=2 * r + 1, stride=y_p, bufs=work.bufs)
    surf_codes = surf[: n_x * y_p].reshape(n_x, y_p)[:, :n_y]
    own = hmap.reshape(n_x + 2 * r, y_p)[r : r + n_x, r : r + n_y]
    empty = np.equal(own, _EMPTY, out=work.empty)
    surface = GroundSurface(grid, _decode(surf_codes, grid, empty=empty, nan_bits=work.nan_bits))
    if coarse is not None:  # cells on an object take the coarse ground; label against those
        z0, inv_q = height_codes_scale(grid)
        q = np.float32(1.0) / inv_q
        cap = slope_caps(coarse_codes, coarse, cell_size_m=grid.cell_size_m, z0=z0, quantum=q)
        lower_onto_coarse(surface.height, coarse_codes, coarse.block, z0=z0, quantum=q,
                          max_rise_m=coarse.max_rise_m, slope_cap=cap)
        if tolerance_m is None:
            return surface, None
        return surface, surface._is_ground(p, tolerance_m, compiled=False)
    if tolerance_m is None:
        return surface, None

    # 3. labels: each point against its own cell's surface, decoded as in _decode
    lin -= r * y_p + r
    np.copyto(lin, 0, where=outside)  # any slot inside the result: masked below
    z0, inv_q = height_codes_scale(grid)
    q = np.float32(1.0) / inv_q
    h = np.multiply(surf[lin], q, dtype=np.float32)
    h += z0 + np.float32(1.5) * q
    h += np.float32(tolerance_m)
    labels = p[:, 2] <= h
    labels &= ~outside
    return surface, labels


def _filter_shifts(window: int) -> np.ndarray:
    """The doubling shifts of one axis of :func:`_min_filter_flat` (31 cells: 1, 2, 4, 8, 15; the
    last makes two overlapping 16-windows cover the whole window)."""
    s, shifts = 1, []
    while 2 * s <= window:
        shifts.append(s)
        s *= 2
    if window - s:
        shifts.append(window - s)
    return np.array(shifts, dtype=np.int64)


def _estimate_compiled(p, grid, r, tolerance_m, fill_pits, coarse=None):
    """:func:`_estimate` with :func:`gadet.geometry._kernels.ground.estimate` (bit-equal)."""
    from gadet.geometry._kernels import ground as kernels  # imports numba

    out = kernels.estimate(p, grid, r, _filter_shifts(2 * r + 1), tolerance_m, fill_pits,
                           coarse)
    if out is None:
        _refuse_non_finite(p)
    return GroundSurface(grid, out[0]), out[1]


def _refuse_non_finite(p: np.ndarray) -> None:
    # a NaN or inf coordinate makes the column sums non-finite: cheaper than an isfinite pass
    with np.errstate(invalid="ignore", over="ignore"):
        s = np.float64(np.add.reduce(p[:, 0])) + np.add.reduce(p[:, 1]) + np.add.reduce(p[:, 2])
    if np.isfinite(s):
        return
    bad = np.flatnonzero(~np.isfinite(p[:, :3]).all(axis=1))
    if len(bad):
        raise ValueError(
            "estimate_ground_surface: expected finite point coordinates, got NaN or inf in "
            f"{len(bad)} points (first at row {bad[0]})"
        )


@dataclass(frozen=True)
class _Workspace:
    hmap: np.ndarray  # (size + 1,) int16: padded height map plus a spare slot
    bufs: tuple[np.ndarray, np.ndarray]  # (size,) int16 each: the filter's ping-pong buffers
    empty: np.ndarray  # (n_x, n_y) bool
    nan_bits: np.ndarray  # (n_x, n_y) int32
    pits: tuple[np.ndarray, ...]  # three (n_x, n_y) int16: the pit fill's scratch


_WORK = threading.local()


def _workspace(n_x: int, n_y: int, r: int) -> _Workspace:
    """Per-thread work buffers, reused from call to call: fresh multi-megabyte arrays are
    page-faulted in on every call, which costs as much as the whole computation."""
    key = (n_x, n_y, r)
    cached = getattr(_WORK, "cache", None)
    if cached is None or cached[0] != key:
        size = (n_x + 2 * r) * (n_y + 2 * r)
        work = _Workspace(
            hmap=np.empty(size + 1, dtype=np.int16),
            bufs=(np.empty(size, dtype=np.int16), np.empty(size, dtype=np.int16)),
            empty=np.empty((n_x, n_y), dtype=bool),
            nan_bits=np.empty((n_x, n_y), dtype=np.int32),
            pits=tuple(np.empty((n_x, n_y), dtype=np.int16) for _ in range(3)),
        )
        _WORK.cache = cached = (key, work)
    return cached[1]


def _min_filter_flat(
    buf: np.ndarray, *, window: int, stride: int, bufs: tuple[np.ndarray, np.ndarray]
) -> np.ndarray:
    """Windowed min along the rows (step ``stride``) then along the columns (step 1).

    ``out[p] = min(buf[p + a * stride + b])`` for ``0 <= a, b < window``, for every p whose
    window lies inside the buffer; the tail of the result past that is garbage.
    """
    a = buf  # only read; the steps ping-pong between the two work buffers
    k = 0
    for step in (stride, 1):
        n = len(a)
        for sh in _filter_shifts(window).tolist():
            out = bufs[k]
            np.minimum(a[: n - sh * step], a[sh * step : n], out=out[: n - sh * step])
            a, k = out, 1 - k
            n -= sh * step
    return a
