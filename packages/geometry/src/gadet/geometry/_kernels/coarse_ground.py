"""Kernels of :mod:`gadet.geometry.coarse_ground`, the same steps compiled.

The pit closing of the cells (``fill_pits``) and of the blocks, the blocks' lowest tops, the
window min and the slope limit, as :mod:`gadet.geometry.coarse_ground` does them in numpy;
``_kernels.ground.filter_decode`` lowers each decoded row onto the result and caps it.
Integer minima and float32 comparisons: the result is the numpy code's, bit for bit
(tests/geometry/test_coarse_ground.py).

The closing streams over the rows once (:func:`close_pits`): each 3 x 3 step is separable, a
3-cell step along the row and then a 3-row step, so three rows of each stage in a ring stand in
for the numpy code's three full-grid scratch arrays, and the blocks' lowest tops are taken from
the closed rows as they are written.
"""

from __future__ import annotations

import numpy as np

from gadet.geometry._kernels import kernel
from gadet.geometry._kernels.records import Lowering

_EMPTY_BIN = np.int16(-32768)
_EMPTY = np.int16(32767)


@kernel
def _max3(a, b, c, out, n):
    """``out[:n] = maximum(a, b, c)[:n]``."""
    for j in range(n):
        x = a[j]
        y = b[j]
        z = c[j]
        m = x if x > y else y
        out[j] = m if m > z else z


@kernel
def _min3(a, b, c, out, n):
    """``out[:n] = minimum(a, b, c)[:n]``."""
    for j in range(n):
        x = a[j]
        y = b[j]
        z = c[j]
        m = x if x < y else y
        out[j] = m if m < z else z


@kernel
def _along_row(src, out, n, use_max):
    """``out[j]`` = the max (or min) of ``src[j - 1 : j + 2]`` within the row of ``n`` cells."""
    if n == 1:
        out[0] = src[0]
    elif use_max:
        _max3(src[: n - 2], src[1 : n - 1], src[2:n], out[1 : n - 1], n - 2)
        out[0] = max(src[0], src[1])
        out[n - 1] = max(src[n - 1], src[n - 2])
    else:
        _min3(src[: n - 2], src[1 : n - 1], src[2:n], out[1 : n - 1], n - 2)
        out[0] = min(src[0], src[1])
        out[n - 1] = min(src[n - 1], src[n - 2])


@kernel
def _dilated_row(lo, mid, hi, out, n):
    """``out`` = the max of three rows, with ``INT16_MIN`` (no point within one cell) made
    ``INT16_MAX``, the identity of the erosion's min."""
    for j in range(n):
        a = lo[j]
        b = mid[j]
        c = hi[j]
        m = a if a > b else b
        m = m if m > c else c
        out[j] = _EMPTY if m == _EMPTY_BIN else m


@kernel
def _closed_row(lo, mid, hi, row, n):
    """Row ``row`` of the height map, closed in place: a cell with a point takes the min of
    the three eroded rows where that is higher."""
    for j in range(n):
        a = lo[j]
        b = mid[j]
        c = hi[j]
        m = a if a < b else b
        m = m if m < c else c
        v = row[j]
        row[j] = m if (v != _EMPTY_BIN) & (m > v) else v


@kernel
def _lowest_in_row(row, acc, n):
    """``acc[j] = min(acc[j], row[j] - 1)``, wrapping: an empty cell (``INT16_MIN``) counts as
    ``INT16_MAX``, a code ``c`` as the surface's shifted ``c - 1``."""
    one = np.int16(1)
    for j in range(n):
        v = np.int16(row[j] - one)
        a = acc[j]
        acc[j] = v if v < a else a


@kernel
def _block_minima(acc, n, block, out):
    """``out[b]`` = the min of ``acc[b * block : (b + 1) * block]`` (the last block may be
    short)."""
    b_y = (n + block - 1) // block
    for b in range(b_y):
        out[b] = acc[b * block]
    for u in range(1, block):
        for b in range((n - u + block - 1) // block):
            v = acc[b * block + u]
            out[b] = v if v < out[b] else out[b]


@kernel
def close_pits(hmap, n_x, n_y, r, rows, block, blocks):
    """Raise pits narrower than 3 cells: a 3 x 3 closing of the binned height map, in place.

    The same operations as ``coarse_ground.close_pits`` (see there), on int16 codes, in one
    pass over the rows: padded row ``k`` is dilated along the row, row ``k - 1`` across the
    rows and eroded along the row, row ``k - 2`` eroded across the rows and written back. Row
    ``k - 2`` is overwritten only once rows ``k - 1`` and ``k`` no longer need it.

    Parameters
    ----------
    hmap : ndarray of shape ((n_x + 2 r) * (n_y + 2 r) + 1,), int16
        The binned height map, padded by ``r`` cells (``INT16_MIN`` where empty); its grid
        cells are updated.
    rows : ndarray of shape (8, n_y), int16
        Scratch: three rows along-row dilated, three eroded, one across-row dilated, one
        running block minimum.
    block : int
        With ``block > 0``, also the lowest tops of the ``block`` x ``block`` blocks of the
        closed map (:func:`lowest_tops`) into ``blocks``.
    blocks : ndarray of shape (ceil(n_x / block) * ceil(n_y / block),), int16
        Out where ``block > 0``, the blocks row by row.
    """
    y_p = n_y + 2 * r
    acc = rows[7]
    b_y = (n_y + block - 1) // block if block > 0 else 0
    for k in range(n_x + 2):
        if k < n_x:
            _along_row(hmap[(k + r) * y_p + r :], rows[k % 3], n_y, True)
        kd = k - 1
        if 0 <= kd < n_x:
            lo = rows[(kd - 1) % 3] if kd > 0 else rows[kd % 3]
            hi = rows[(kd + 1) % 3] if kd + 1 < n_x else rows[kd % 3]
            _dilated_row(lo, rows[kd % 3], hi, rows[6], n_y)
            _along_row(rows[6], rows[3 + kd % 3], n_y, False)
        kc = k - 2
        if 0 <= kc < n_x:
            lo = rows[3 + (kc - 1) % 3] if kc > 0 else rows[3 + kc % 3]
            hi = rows[3 + (kc + 1) % 3] if kc + 1 < n_x else rows[3 + kc % 3]
            row = hmap[(kc + r) * y_p + r :]
            _closed_row(lo, rows[3 + kc % 3], hi, row, n_y)
            if block > 0:
                if kc % block == 0:
                    for j in range(n_y):
                        acc[j] = _EMPTY
                _lowest_in_row(row, acc, n_y)
                if kc % block == block - 1 or kc == n_x - 1:
                    _block_minima(acc, n_y, block, blocks[(kc // block) * b_y :])
    return 0


@kernel
def lowest_tops(hmap, n_x, n_y, r, block, rows, out):
    """``out[I, J]``: the min over block ``(I, J)`` of ``hmap - 1``, wrapping (an empty cell,
    ``INT16_MIN``, counts as ``INT16_MAX``; an empty block stays ``INT16_MAX``), read from the
    padded flat height map of ``gadet.geometry._kernels.ground`` (cell ``(i, j)`` at
    ``(i + r) * (n_y + 2 r) + j + r``). :func:`close_pits` gives the same as it closes.

    Parameters
    ----------
    hmap : ndarray of shape ((n_x + 2 r) * (n_y + 2 r) + 1,), int16
    n_x, n_y, r, block : int
    rows : ndarray of shape (n_y,), int16
        Scratch.
    out : ndarray of shape (ceil(n_x / block) * ceil(n_y / block),), int16
        Out, the blocks row by row.
    """
    y_p = n_y + 2 * r
    b_y = (n_y + block - 1) // block
    for i in range(n_x):
        if i % block == 0:
            for j in range(n_y):
                rows[j] = _EMPTY
        _lowest_in_row(hmap[(i + r) * y_p + r :], rows, n_y)
        if i % block == block - 1 or i == n_x - 1:
            _block_minima(rows, n_y, block, out[(i // block) * b_y :])
    return 0


@kernel
def _min_in_place(acc, b, n):
    """``acc[:n] = minimum(acc[:n], b[:n])``."""
    for j in range(n):
        x = acc[j]
        y = b[j]
        acc[j] = y if y < x else x


@kernel
def window_min(src, b_x, b_y, w, rows, out):
    """``out[I, J]`` = the min of ``src`` over the ``w`` x ``w`` blocks around ``(I, J)`` (odd
    ``w``; blocks past the edge ignored): the numpy code's min filter, rows then columns. All
    (b_x * b_y,) int16, row by row; ``rows`` scratch of that size. Whole rows at a time (slices),
    so that the mins vectorise."""
    r = w // 2
    for i in range(b_x):
        lo, hi = max(i - r, 0), min(i + r + 1, b_x)
        acc = rows[i * b_y :]
        first = src[lo * b_y :]
        for j in range(b_y):
            acc[j] = first[j]
        for a in range(lo + 1, hi):
            _min_in_place(acc, src[a * b_y :], b_y)
    for i in range(b_x):
        row = rows[i * b_y :]
        o = out[i * b_y :]
        for j in range(b_y):
            o[j] = row[j]
        for b in range(1, min(r, b_y - 1) + 1):  # the neighbours b to each side
            _min_in_place(o, row[b:], b_y - b)
            _min_in_place(o[b:], row, b_y - b)
    return 0


@kernel
def _from_row(prev, row, n, step, diagonal):
    """``row[j] = min(row[j], prev[j] + step, prev[j -+ 1] + diagonal)``, the edges apart so
    that the middle vectorises."""
    if n == 1:
        row[0] = min(row[0], prev[0] + step)
        return
    row[0] = min(row[0], min(prev[0] + step, prev[1] + diagonal))
    for j in range(1, n - 1):
        v = min(prev[j] + step, min(prev[j - 1], prev[j + 1]) + diagonal)
        row[j] = min(row[j], v)
    row[n - 1] = min(row[n - 1], min(prev[n - 1] + step, prev[n - 2] + diagonal))


@kernel
def slope_limit(a, b_x, b_y, step, diagonal):
    """``gadet.geometry.coarse_ground.slope_limit`` in place on int32 codes ``a`` (b_x * b_y,)
    row by row (empty: a large value), the same two raster passes cell by cell."""
    step = np.int32(step)
    diagonal = np.int32(diagonal)
    for i in range(b_x):  # down, down-left, down-right, then right
        row = a[i * b_y :]
        if i > 0:
            _from_row(a[(i - 1) * b_y :], row, b_y, step, diagonal)
        for j in range(1, b_y):
            row[j] = min(row[j], row[j - 1] + step)
    for i in range(b_x - 1, -1, -1):  # up, up-left, up-right, then left
        row = a[i * b_y :]
        if i + 1 < b_x:
            _from_row(a[(i + 1) * b_y :], row, b_y, step, diagonal)
        for j in range(b_y - 2, -1, -1):
            row[j] = min(row[j], row[j + 1] + step)
    return 0


def lowering_of(blocks, b_x, b_y, n_y, coarse, z0, q, grid) -> Lowering:
    """The :class:`~gadet.geometry._kernels.records.Lowering` of the blocks' lowest tops
    (:func:`lowest_tops` or :func:`close_pits`, after the pit fill):
    :func:`gadet.geometry.coarse_ground.lower_onto_coarse`'s coarse ground, limits and caps,
    which ``_kernels.ground.filter_decode`` applies as it decodes.

    Parameters
    ----------
    blocks : ndarray of shape (b_x * b_y,), int16
        The lowest tops, shifted codes, row by row; changed (closed) in place.
    b_x, b_y, n_y : int
        The coarse grid's shape and the cells per row.
    coarse : CoarseSetting
        :func:`gadet.geometry.coarse_ground.coarse_setting`.
    z0, q : float32
        The height codes' ``z_min`` and quantum.
    grid : BevGrid
    """
    from gadet.geometry.coarse_ground import _EMPTY as empty
    from gadet.geometry.coarse_ground import _FAR, coarse_heights, far_blocks, slope_steps

    block, max_rise_m, slope = coarse.block, coarse.max_rise_m, coarse.slope
    # close_and_filter: the pit fill on unshifted codes (INT16_MIN empty), then the window min
    with np.errstate(over="ignore"):
        blocks += np.int16(1)
    close_pits(blocks, b_x, b_y, 0, np.empty((8, b_y), np.int16), 0, blocks)
    with np.errstate(over="ignore"):
        blocks -= np.int16(1)
    codes = np.empty_like(blocks)
    scratch = np.empty_like(blocks)
    window_min(blocks, b_x, b_y, coarse.window_blocks, scratch, codes)
    if coarse.far_window_blocks is not None:  # a wider window far out
        wide = np.empty_like(blocks)
        window_min(blocks, b_x, b_y, coarse.far_window_blocks, scratch, wide)
        far = far_blocks(grid, block, coarse.far_range_m).reshape(-1)
        np.copyto(codes, wide, where=far)
    ground, limit = coarse_heights(codes, z0=z0, quantum=q, max_rise_m=max_rise_m)
    if slope is None:
        cap = np.full(len(codes), np.inf, np.float32)
    else:
        limited = np.where(codes == empty, _FAR, codes.astype(np.int32))
        slope_limit(limited, b_x, b_y, *slope_steps(slope, block * grid.cell_size_m, q))
        limited = np.minimum(limited, np.int32(empty)).astype(np.int16)
        cap = coarse_heights(limited, z0=z0, quantum=q, max_rise_m=max_rise_m)[1]
    return Lowering(block, b_y, ground, limit, cap, *(np.empty(n_y, np.float32) for _ in range(3)))
