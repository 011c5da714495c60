"""The coarse ground: the surface's method at a coarser scale, which the surface may not rise far
above (paper, section 3.1, extended).

The min filter reaches the ground only within half its window. Under the middle of an object
wider than the window (a truck, a van, a car whose far side is in shadow) the surface rides on the
object, and the object's points within the tolerance of it are called ground. The coarse ground is
the same method, a height map of the max z and then a min filter, on a coarser grid with a wider
window, built from the same height map:

1. Blocks of ``block`` x ``block`` cells (:data:`COARSE_BLOCK_CELLS`, 0.4 m at 0.1 m cells) keep
   their lowest cell top: the min of the cells' max z, empty cells ignored.
2. Pits of one or two blocks are closed (a 3 x 3 closing, as ``fill_pits`` does for cells), so
   that one low block (multipath under a car, a drain) does not pull a whole window down.
3. A min filter over ``w`` x ``w`` blocks (:data:`DEFAULT_COARSE_WINDOW_M`, 9 blocks) gives the
   coarse ground of each block; optionally a wider one, ``far_window_blocks``
   (:data:`DEFAULT_COARSE_FAR_WINDOW_M`), for the blocks beyond ``far_range_m`` of the sensor
   (:data:`DEFAULT_COARSE_FAR_RANGE_M`, the block's centre, BEV): a spinning lidar's rings lie
   on the road about ``r**2 * dtheta / h`` apart, 2.6 m at 28 m and 5 m at 40 m for the
   HDL-64E's upper block (1/3 degree, 1.73 m up), so far out the nearest ground before an
   object is often beyond the narrow window's reach.
4. With a slope ``g`` (:data:`DEFAULT_COARSE_SLOPE`), the slope-limited coarse ground: the
   lowest of every block's coarse ground plus ``g`` times the distance to it,
   :func:`slope_limit`. It reaches the ground past the window's edge, where the window sees
   only the object: the far half of a truck or a wall whose foot the lidar does not see.

:func:`lower_onto_coarse` then gives every surface cell that lies more than ``max_rise_m`` above
its block's coarse ground that coarse ground's height: such a cell lies on an object (the ground
does not rise that much within half a coarse window), and the ground beside the object is the
best estimate of the ground under it. Last, no cell may lie more than ``max_rise_m`` above the
slope-limited coarse ground: the ground does not rise faster than ``g`` beyond a step of
``max_rise_m``. A cap, not a lowering: a drop steeper than ``g`` beside the road (an embankment)
lowers the road beside it by at most the drop less ``max_rise_m`` and the slope's allowance.

Heights are the int16 codes of :mod:`gadet.geometry.ground` (its docstring): the coarse ground is
computed exactly on codes, and decoded as the surface is, so the compiled path
(:mod:`gadet.geometry._kernels.coarse_ground`) equals this code bit for bit.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from gadet.geometry.grid import BevGrid

__all__ = [
    "COARSE_BLOCK_CELLS", "DEFAULT_COARSE_WINDOW_M", "DEFAULT_MAX_RISE_M",
    "DEFAULT_COARSE_SLOPE", "DEFAULT_COARSE_FAR_RANGE_M", "DEFAULT_COARSE_FAR_WINDOW_M",
    "CoarseSetting", "close_pits", "coarse_setting", "coarse_window_blocks",
    "coarse_ground_codes", "close_and_filter", "block_min_filter", "far_blocks",
    "lower_onto_coarse", "coarse_heights", "slope_caps", "slope_steps", "slope_limit",
]

#: Cells per block edge of the coarse grid (0.4 m at 0.1 m cells).
COARSE_BLOCK_CELLS = 4
#: The coarse min filter's window, metres: 9 blocks of 0.4 m. With ``DEFAULT_MAX_RISE_M``, the
#: setting of least leak on the 9 frames of ``kitti_object`` whose flat recall stays >= 99 %
#: (BENCHMARKS.md, ground); wider windows leak less and lower more road beside low ground.
DEFAULT_COARSE_WINDOW_M = 3.6
#: How far the surface may rise above the coarse ground, metres, where the coarse ground is on:
#: above a kerb (0.15 m) and the roughness of a road within 1.8 m, below a car's sill.
DEFAULT_MAX_RISE_M = 0.3
#: The slope limit of the coarse ground, rise per metre of distance: above the grades and
#: banking of roads (10 % and 4 % in the synthetic hilly world), below a wall or a truck's side.
#: The setting of least leak on long synthetic trucks (``bench/ground_trucks.py``) whose flat
#: recall on ``kitti_object`` stays >= 99 % (BENCHMARKS.md, ground); gentler slopes cap the road
#: beside embankments and ditches.
DEFAULT_COARSE_SLOPE = 0.15
#: Beyond this range of the sensor (metres, BEV, a block's centre) the coarse window is
#: :data:`DEFAULT_COARSE_FAR_WINDOW_M` (step 3). With it, the setting of least leak on
#: ``bench/ground_trucks.py``'s synthetic trucks whose flat recall on ``kitti_object`` stays >=
#: 99 %, of far ranges 20 to 40 m and windows 6.0 to 12.0 m (BENCHMARKS.md, ground): nearer, or
#: wider, the wide window lowers ``kitti_object``'s sidewalks (0.3 m above the road 2.5 to 3 m
#: away, 20 to 37 m out) below their points.
DEFAULT_COARSE_FAR_RANGE_M = 32.0
#: The coarse window beyond :data:`DEFAULT_COARSE_FAR_RANGE_M`, metres (15 blocks of 0.4 m).
DEFAULT_COARSE_FAR_WINDOW_M = 6.0
#: The slope limit's empty block and the int32 code it works in: far above any height code.
_FAR = np.int32(1 << 30)

_EMPTY_BIN = np.int16(np.iinfo(np.int16).min)
_EMPTY = np.int16(np.iinfo(np.int16).max)


def coarse_window_blocks(window_m: float, cell_size_m: float,
                         block: int = COARSE_BLOCK_CELLS, *, name: str = "coarse_window_m") -> int:
    """The coarse window's edge in blocks: ``window_m`` over the block edge, rounded, made odd.

    Raises
    ------
    ValueError
        When ``window_m`` is not finite or smaller than one block (the message says ``name``).
    """
    edge = block * cell_size_m
    if not np.isfinite(window_m) or window_m < edge * (1 - 1e-9):
        raise ValueError(
            f"{name} must be at least one block ({edge:g} m) and finite, got {window_m}"
        )
    return int(round(window_m / edge)) | 1


class CoarseSetting(NamedTuple):
    """The coarse ground's parameters (:func:`coarse_setting`).

    Attributes
    ----------
    block : int
        Cells per block edge.
    window_blocks : int
        The window of step 3, blocks (odd).
    max_rise_m : float
    slope : float or None
        Step 4's slope; None: no slope limit.
    far_window_blocks : int or None
        Step 3's window beyond ``far_range_m``, blocks (odd); None: one window everywhere.
    far_range_m : float
        Where that window begins, metres.
    """

    block: int
    window_blocks: int
    max_rise_m: float
    slope: float | None
    far_window_blocks: int | None = None
    far_range_m: float = DEFAULT_COARSE_FAR_RANGE_M


def coarse_setting(max_rise_m: float | None, coarse_window_m: float, cell_size_m: float,
                   slope: float | None = None, far_window_m: float | None = None,
                   far_range_m: float = DEFAULT_COARSE_FAR_RANGE_M) -> CoarseSetting | None:
    """The coarse ground's setting, or None when it is off (``max_rise_m`` None); ``slope``
    None: no slope limit (step 4 of the docstring); ``far_window_m`` None: one window everywhere
    (step 3).

    Raises
    ------
    ValueError
        For a negative or NaN ``max_rise_m``, ``slope`` or ``far_range_m``, or a bad
        ``coarse_window_m`` or ``far_window_m`` (:func:`coarse_window_blocks`).
    """
    if max_rise_m is None:
        return None
    if not (np.isfinite(max_rise_m) and max_rise_m >= 0):
        raise ValueError(f"max_rise_m must be >= 0 and finite, got {max_rise_m}")
    if slope is not None and not (np.isfinite(slope) and slope >= 0):
        raise ValueError(f"coarse_slope must be >= 0 and finite, got {slope}")
    if not (np.isfinite(far_range_m) and far_range_m >= 0):
        raise ValueError(f"coarse_far_range_m must be >= 0 and finite, got {far_range_m}")
    window = coarse_window_blocks(coarse_window_m, cell_size_m)
    far = (None if far_window_m is None
           else coarse_window_blocks(far_window_m, cell_size_m, name="coarse_far_window_m"))
    return CoarseSetting(COARSE_BLOCK_CELLS, window, float(max_rise_m),
                         None if slope is None else float(slope), far, float(far_range_m))


@functools.lru_cache(maxsize=8)
def far_blocks(grid: BevGrid, block: int, far_range_m: float) -> np.ndarray:
    """Which blocks lie beyond ``far_range_m`` of the sensor (their centres, BEV; step 3).

    Returns
    -------
    ndarray of shape (ceil(n_x / block), ceil(n_y / block)), bool
        Read-only (one array per grid, cached).
    """
    n_x, n_y = grid.shape
    edge = block * grid.cell_size_m
    x = grid.x_min_m + (np.arange(-(-n_x // block)) + 0.5) * edge
    y = grid.y_min_m + (np.arange(-(-n_y // block)) + 0.5) * edge
    out = np.hypot(x[:, None], y[None, :]) > far_range_m
    out.setflags(write=False)
    return out


def coarse_ground_codes(hmap: np.ndarray, block: int, window_blocks: int, *,
                        far_window_blocks: int | None = None,
                        far: np.ndarray | None = None) -> np.ndarray:
    """The coarse ground of each block, as shifted height codes (steps 1-3 of the docstring).

    Parameters
    ----------
    hmap : ndarray of shape (n_x, n_y), int16
        The binned height map (after the pit fill, where on): height codes, ``INT16_MIN`` where
        a cell is empty (``gadet.geometry.ground``'s binning convention).
    block : int
        Cells per block edge.
    window_blocks : int
        The min filter's edge in blocks (odd).
    far_window_blocks : int, optional
        The min filter's edge in the ``far`` blocks (step 3).
    far : ndarray of the blocks' shape, bool, optional
        :func:`far_blocks`; with ``far_window_blocks``.

    Returns
    -------
    ndarray of shape (ceil(n_x / block), ceil(n_y / block)), int16
        ``code - 1`` of the coarse ground (the surface's filtered codes are shifted the same
        way), ``INT16_MAX`` where no block of the window holds a point.
    """
    n_x, n_y = hmap.shape
    b_x, b_y = -(-n_x // block), -(-n_y // block)
    shifted = np.full((b_x * block, b_y * block), _EMPTY, dtype=np.int16)
    with np.errstate(over="ignore"):  # empty (INT16_MIN) wraps to INT16_MAX, ignored by min
        np.subtract(hmap, np.int16(1), out=shifted[:n_x, :n_y])
    # 1. the lowest cell top of each block
    blocks = shifted.reshape(b_x, block, b_y, block).min(axis=(1, 3))
    return close_and_filter(blocks, window_blocks, far_window_blocks=far_window_blocks, far=far)


def close_and_filter(blocks: np.ndarray, window_blocks: int, *,
                     far_window_blocks: int | None = None,
                     far: np.ndarray | None = None) -> np.ndarray:
    """Steps 2 and 3 of :func:`coarse_ground_codes` on the blocks' lowest tops (shifted
    codes, ``INT16_MAX`` where empty; closed in place), the small coarse grid's part."""
    # 2. close pits of one or two blocks (the cells' pit fill, on codes with INT16_MIN empty)
    with np.errstate(over="ignore"):
        blocks += np.int16(1)
    close_pits(blocks, *(np.empty_like(blocks) for _ in range(3)))
    with np.errstate(over="ignore"):
        blocks -= np.int16(1)
    # 3. the min filter over window_blocks x window_blocks blocks
    out = block_min_filter(blocks, window_blocks)
    if far_window_blocks is not None:  # and a wider one far out
        np.copyto(out, block_min_filter(blocks, far_window_blocks), where=far)
    return out


def block_min_filter(blocks: np.ndarray, window_blocks: int) -> np.ndarray:
    """The min of ``blocks`` (int16) over the ``window_blocks`` x ``window_blocks`` blocks
    around each (odd; blocks past the edge count as empty), rows then columns."""
    b_x, b_y = blocks.shape
    r = window_blocks // 2
    padded = np.full((b_x + 2 * r, b_y + 2 * r), _EMPTY, dtype=np.int16)
    padded[r : r + b_x, r : r + b_y] = blocks
    rows = padded[:b_x, :].copy()
    for a in range(1, window_blocks):
        np.minimum(rows, padded[a : a + b_x, :], out=rows)
    out = rows[:, :b_y].copy()
    for b in range(1, window_blocks):
        np.minimum(out, rows[:, b : b + b_y], out=out)
    return out


def lower_onto_coarse(height: np.ndarray, coarse_codes: np.ndarray, block: int, *,
                      z0: np.float32, quantum: np.float32, max_rise_m: float,
                      slope_cap: np.ndarray | None = None) -> np.ndarray:
    """Give each cell more than ``max_rise_m`` above its block's coarse ground that height;
    then cap it at its block's ``slope_cap``.

    Parameters
    ----------
    height : ndarray of shape (n_x, n_y), float32
        The surface; changed in place (NaN cells stay NaN).
    coarse_codes : ndarray of shape (ceil(n_x / block), ceil(n_y / block)), int16
        :func:`coarse_ground_codes`.
    block : int
    z0, quantum : float32
        The height codes' ``z_min`` and quantum: a shifted code ``c`` decodes to
        ``c * quantum + (z0 + 1.5 quantum)`` in float32, as the surface's codes do.
    max_rise_m : float
    slope_cap : ndarray of the blocks' shape, float32, optional
        :func:`slope_caps`: the slope-limited coarse ground plus ``max_rise_m``.

    Returns
    -------
    ndarray
        ``height``.
    """
    coarse, limit = coarse_heights(coarse_codes, z0=z0, quantum=quantum, max_rise_m=max_rise_m)
    n_x, n_y = height.shape
    rows = np.arange(n_x) // block
    cols = np.arange(n_y) // block
    cell_coarse = coarse[rows[:, None], cols[None, :]]
    above = height > limit[rows[:, None], cols[None, :]]  # False where the cell is NaN
    np.copyto(height, cell_coarse, where=above)
    if slope_cap is not None:
        cell_cap = slope_cap[rows[:, None], cols[None, :]]
        np.copyto(height, cell_cap, where=height > cell_cap)  # NaN stays NaN
    return height


def coarse_heights(coarse_codes: np.ndarray, *, z0: np.float32, quantum: np.float32,
                   max_rise_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The coarse ground's heights (float32, decoded as the surface's codes) and the limits
    ``height + max_rise_m`` above which a cell takes it; both of the blocks' shape."""
    coarse = np.multiply(coarse_codes, quantum, dtype=np.float32)
    coarse += z0 + np.float32(1.5) * quantum
    return coarse, coarse + np.float32(max_rise_m)


def slope_caps(coarse_codes: np.ndarray, coarse: CoarseSetting, *, cell_size_m: float,
               z0: np.float32, quantum: np.float32) -> np.ndarray | None:
    """The slope-limited coarse ground plus ``max_rise_m`` (float32 heights, the blocks' shape),
    the cap of :func:`lower_onto_coarse`; None when ``coarse`` (:func:`coarse_setting`) has no
    slope."""
    block, max_rise_m, slope = coarse.block, coarse.max_rise_m, coarse.slope
    if slope is None:
        return None
    limited = slope_limit(coarse_codes, *slope_steps(slope, block * cell_size_m, quantum))
    return coarse_heights(limited, z0=z0, quantum=quantum, max_rise_m=max_rise_m)[1]


def slope_steps(slope: float, block_m: float, quantum: float) -> tuple[int, int]:
    """The slope limit's rise over one block along a row or column and over one diagonal step,
    in height codes (rounded): ``slope * block_m / quantum`` and ``sqrt(2)`` times that."""
    step = slope * block_m / float(quantum)
    return int(round(step)), int(round(step * np.sqrt(2.0)))


def slope_limit(codes: np.ndarray, step: int, diagonal: int) -> np.ndarray:
    """``out[B] = min over blocks B' of codes[B'] + cost(B', B)``: the coarse ground that rises
    at most ``step`` per block (``diagonal`` per diagonal block) away from any block.

    ``cost`` is the cheapest path of straight and diagonal steps (the 3 x 3 chamfer distance);
    two raster passes give it exactly, since a cheapest path can be ordered into moves the first
    pass makes (down, down-left, down-right, right) and then moves the second makes. Along a
    row, ``x[j] = min(y[j], x[j - 1] + step)`` is a running minimum of ``y - step * j``.
    Integer codes: the compiled path (:mod:`gadet.geometry._kernels.coarse_ground`) equals it.

    Parameters
    ----------
    codes : ndarray of shape (b_x, b_y), int16
        Shifted codes (:func:`coarse_ground_codes`), ``INT16_MAX`` where empty.
    step, diagonal : int
        :func:`slope_steps`, ``0 <= step <= diagonal <= 2 step``.

    Returns
    -------
    ndarray of shape (b_x, b_y), int16
        At most ``codes``; ``INT16_MAX`` where every block is empty or the cost exceeds it.
    """
    a = np.where(codes == _EMPTY, _FAR, codes.astype(np.int32))
    b_x, b_y = a.shape
    ramp = np.arange(b_y, dtype=np.int32) * np.int32(step)
    for forward, rows in ((True, range(b_x)), (False, range(b_x - 1, -1, -1))):
        prev = None
        for i in rows:
            row = a[i]
            if prev is not None:  # from the row passed: straight and the two diagonals
                np.minimum(row, prev + np.int32(step), out=row)
                np.minimum(row[1:], prev[:-1] + np.int32(diagonal), out=row[1:])
                np.minimum(row[:-1], prev[1:] + np.int32(diagonal), out=row[:-1])
            if forward:  # along the row, left to right
                row[:] = np.minimum.accumulate(row - ramp) + ramp
            else:  # right to left
                row[:] = np.minimum.accumulate((row + ramp)[::-1])[::-1] - ramp
            prev = row
    return np.minimum(a, np.int32(_EMPTY)).astype(np.int16)


def close_pits(h: np.ndarray, g: np.ndarray, d: np.ndarray, e: np.ndarray) -> None:
    """Raise the pits of a binned height map narrower than 3 cells, in place (3 x 3 closing).

    A closing (a 3 x 3 max, then a 3 x 3 min) fills every dip that a 3 x 3 square cannot enter,
    i.e. pits at most 2 cells wide, and leaves steps, slopes and plateaus (objects) as they are.
    Empty cells are ignored by both (``INT16_MIN`` is the identity of max; cells with no point
    within one cell become ``INT16_MAX`` for the min), cells beyond the grid count as empty, and
    only cells with points are raised. ``gadet.geometry.ground`` closes the cells' pits with it
    (``fill_pits``, see ``DEFAULT_FILL_PITS`` there for why), the coarse ground its blocks' pits.

    Parameters
    ----------
    h : ndarray of shape (n_x, n_y), int16
        The height codes, ``INT16_MIN`` where empty (a view into the padded buffer).
    g, d, e : ndarray of shape (n_x, n_y), int16
        Scratch (contiguous).
    """
    np.copyto(g, h)
    for op, src in ((np.maximum, g), (np.minimum, e)):
        np.copyto(d, src)
        op(d[1:], src[:-1], out=d[1:])
        op(d[:-1], src[1:], out=d[:-1])
        np.copyto(e, d)
        op(e[:, 1:], d[:, :-1], out=e[:, 1:])
        op(e[:, :-1], d[:, 1:], out=e[:, :-1])
        if op is np.maximum:
            # INT16_MIN (empty) -> INT16_MAX for the min: a wrapping -1 shifts every code by the
            # same -1, which the min commutes with; the +1 below restores them
            with np.errstate(over="ignore"):
                np.subtract(e, np.int16(1), out=e)
    with np.errstate(over="ignore"):
        np.add(e, np.int16(1), out=e)  # INT16_MAX (no point within two cells) wraps back
    np.maximum(g, e, out=e)
    np.copyto(h, e, where=g != _EMPTY_BIN)
