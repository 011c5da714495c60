"""Compiled kernels of the ground surface (behind :mod:`gadet.geometry.ground`).

Each kernel fuses a chain of numpy passes of :func:`gadet.geometry.ground._estimate` into one
loop and reproduces it bit for bit: the same float32 arithmetic in the same order (no fused
multiply-add: numba compiles without ``fastmath``), the same int16 codes, and an exact integer
min filter. ``tests/geometry/test_jit.py`` compares both paths on real and random frames.

The height map is the numpy path's int16 codes without its padding, ``(n_x, n_y)`` flattened
plus one spare slot that points outside the region go to, so that a point's cell index is its
slot (:func:`bin_max`). The filter is laid out differently from the numpy path (one streaming
pass over the rows, van Herk / Gil-Werman along x; see :func:`filter_decode`): a min is exact in
any order, so only the decoding has to match.

This module imports numba; ``gadet.geometry.ground`` imports it only when
:func:`gadet.geometry._kernels.numba_enabled`. No kernel here allocates (the caller passes every
buffer), so all are compiled without numba's runtime (:func:`gadet.geometry._kernels.kernel`).
The inner loops are small functions over 1-D arrays with offsets taken as slices: an index
computed inside the loop (``a[c + sh]``) keeps LLVM from vectorising it, a slice (``a[sh:][c]``)
does not. The per-point loops index with unsigned integers, which spares numba's wrap-around of
negative indices. Scalars come grouped in the records of :mod:`gadet.geometry._kernels.records`.
"""

from __future__ import annotations

import sys
import threading
from typing import NamedTuple

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from gadet.geometry._kernels import kernel
from gadet.geometry._kernels.records import CodeGrid, FilterScratch, Labeller, Lookup, Lowering
from gadet.geometry._kernels.scatter import scatter_max

_EMPTY_BIN = np.int16(np.iinfo(np.int16).min)
_EMPTY = np.int16(np.iinfo(np.int16).max)

@kernel(inline=True)
def _min_into(a, b, out, n):
    """``out[:n] = minimum(a[:n], b[:n])`` for distinct int16 arrays."""
    for c in range(n):
        x = a[c]
        y = b[c]
        out[c] = y if y < x else x


@kernel(inline=True)
def _min_in_place(acc, b, n):
    """``acc[:n] = minimum(acc[:n], b[:n])`` for distinct int16 arrays (vectorised: the
    same-index update needs no overlap check, which ``_min_into(acc, b, acc)`` would fail)."""
    for c in range(n):
        x = acc[c]
        y = b[c]
        acc[c] = y if y < x else x


@intrinsic
def _bits(typingctx, f):
    """The bit pattern of a float32 as uint32 (a register move)."""
    if f != types.float32:
        return None

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.IntType(32))

    return types.uint32(types.float32), codegen


_EXPONENT = np.uint32(0x7F800000)


@kernel(inline=True)
def _not_finite(x):
    """Whether a float32 is inf or NaN (all exponent bits set), branch-free."""
    return (_bits(x) & _EXPONENT) == _EXPONENT


@kernel(inline=True)
def _chunk_cells(q, ncol, m, codes, cells, chunk_codes, zs):
    """The cell, height code and z of each of the ``m`` points in ``q`` (rows of ``ncol``
    floats); 1 when a coordinate is not finite, else 0. Branch-free, so that the loop
    vectorises."""
    x0, y0, inv_cell, z0, inv_q, n_x, n_y, n_codes = codes
    bx = _bits(np.float32(n_x))
    by = _bits(np.float32(n_y))
    bz = _bits(np.float32(n_codes))
    spare = np.int32(n_x * n_y)
    row = np.int32(n_y)
    bad = np.int32(0)  # an int32 max, not an |= (numba widens that to 64 bits: half the lanes)
    for k in range(m):
        x = q[k * ncol]
        y = q[k * ncol + 1]
        z = q[k * ncol + 2]
        fx = (x - x0) * inv_cell
        fy = (y - y0) * inv_cell
        fz = (z - z0) * inv_q
        # the numpy path's unsigned compare of the bits; non-short-circuit &
        inside = (_bits(fx) < bx) & (_bits(fy) < by) & (_bits(fz) < bz)
        bad = max(bad, np.int32(_not_finite(x) | _not_finite(y) | _not_finite(z)))
        cell = np.int32(fx) * row + np.int32(fy)
        cells[k] = cell if inside else spare
        chunk_codes[k] = np.int16(fz) if inside else _EMPTY_BIN
        zs[k] = z
    return bad


@kernel
def bin_max(flat, ncol, codes, hmap, cell_of, z_of, chunk_codes):
    """Bin points into the int16 height map, keeping each cell's max code.

    The points go in chunks: the cells and codes of a chunk in one branch-free, vectorised loop
    (with the usual 4 columns as a constant stride), then the scatter of its maxima
    (:func:`gadet.geometry._kernels.scatter.scatter_max`).

    Parameters
    ----------
    flat : ndarray of shape (N * ncol,), float32
        The points' rows (x, y, z, ...), C order.
    ncol : int
        Columns per point (>= 3).
    codes : CodeGrid
        The grid as the binning sees it.
    hmap : ndarray of shape (n_x * n_y + 1,), int16
        Filled with ``INT16_MIN`` (empty) by the caller; updated in place. The last slot is
        the spare that points outside the region or z band go to.
    cell_of : ndarray of shape (N,), int32
        Out: each point's cell ``i * n_y + j``, or ``n_x * n_y`` (the spare) outside.
    z_of : ndarray of shape (N,), float32
        Out: each point's z, for :func:`label_points` (the points are not read twice).
    chunk_codes : ndarray of shape (chunk,), int16
        Scratch: one chunk's codes.

    Returns
    -------
    int
        1 when some coordinate is not finite (such points are outside), else 0.
    """
    n = flat.shape[0] // ncol
    chunk = chunk_codes.shape[0]
    bad = np.int32(0)
    for s in range(0, n, chunk):
        m = min(chunk, n - s)
        cells, zs = cell_of[s:], z_of[s:]
        if ncol == 4:  # x, y, z, intensity: the constant stride lets the loop vectorise
            bad = max(bad, _chunk_cells(flat[s * 4 :], 4, m, codes, cells, chunk_codes, zs))
        else:
            bad = max(bad, _chunk_cells(flat[s * ncol :], ncol, m, codes, cells, chunk_codes,
                                        zs))
        scatter_max(cells, chunk_codes, hmap, m)
    return bad


@kernel(inline=True)
def _prepare_row(h_row, out, n, r):
    """``out[r : r + n] = h_row[:n] - 1``, wrapping (empty ``INT16_MIN`` becomes ``INT16_MAX``),
    and ``r`` cells of ``INT16_MAX`` on each side; whether any cell of the row holds a point."""
    one = np.int16(1)
    seen = False
    mid = out[r:]
    for c in range(n):
        v = h_row[c]
        mid[c] = v - one
        seen |= v != _EMPTY_BIN
    for c in range(r):
        out[c] = _EMPTY
        out[r + n + c] = _EMPTY
    return seen


@kernel(inline=True)
def _decode_row(acc, own, q, offset, height_out, n):
    """One row of heights from the filtered codes; NaN where the cell's own entry is empty.

    Every cell is decoded and the NaN selected after: a select vectorises, a branch on the
    (scattered) empty cells would not.
    """
    nan = np.float32(np.nan)
    for j in range(n):
        h = np.float32(acc[j]) * q + offset
        height_out[j] = nan if own[j] == _EMPTY_BIN else h


@kernel
def _decode_row_lowered(acc, own, q, offset, height_out, n, lowering):
    """:func:`_decode_row`, then a cell above its block's limit takes its block's ground, and
    one above its block's cap the cap (NaN stays NaN)."""
    nan = np.float32(np.nan)
    ground_row, limit_row, cap_row = lowering.ground_row, lowering.limit_row, lowering.cap_row
    for j in range(n):
        h = np.float32(acc[j]) * q + offset
        h = nan if own[j] == _EMPTY_BIN else h
        h = ground_row[j] if h > limit_row[j] else h
        height_out[j] = cap_row[j] if h > cap_row[j] else h


@kernel(inline=True)
def _emit_row(acc, own, q, offset, height_out, n, lowering):
    if lowering.block > 0:
        _decode_row_lowered(acc, own, q, offset, height_out, n, lowering)
    else:
        _decode_row(acc, own, q, offset, height_out, n)


@kernel
def _spread_blocks(lowering, bi, n):
    """One output row's ground, limit and cap: block row ``bi``'s values over its cells."""
    block = lowering.block
    ground = lowering.ground[bi * lowering.b_y :]
    limit = lowering.limit[bi * lowering.b_y :]
    cap = lowering.cap[bi * lowering.b_y :]
    ground_row, limit_row, cap_row = lowering.ground_row, lowering.limit_row, lowering.cap_row
    for u in range(block):  # cell bj * block + u of each block bj: plain strided stores
        for bj in range((n - u + block - 1) // block):
            ground_row[bj * block + u] = ground[bj]
            limit_row[bj * block + u] = limit[bj]
            cap_row[bj * block + u] = cap[bj]


@kernel(inline=True)
def _fill_row(out, value, n):
    for j in range(n):
        out[j] = value


@kernel(inline=True)
def _copy_row(src, out, n):
    for j in range(n):
        out[j] = src[j]


@kernel
def filter_decode(hmap, n_x, n_y, r, q, offset, shifts, scratch, height_out, lowering):
    """Min filter (2r+1) x (2r+1) ignoring empty cells, then decode to heights, row by row.

    The padded rows stream through once. Each row's pass along y (doubling, in cache) goes into
    a ring of ``w = 2 r + 1`` rows; the pass along x is van Herk / Gil-Werman's: the rows fall
    into blocks of ``w``, and the window of output row ``i`` is the suffix of its block from
    ``i`` (the ring, turned into suffix minima in place once the block is complete) and the
    prefix of the next block up to ``i + 2 r`` (a running row), so three mins per cell for any
    window. Rows without a point are all ``INT16_MAX`` (the identity of min) after the pass along
    y, so a flag stands in for them and they are skipped; an output row whose own cells are all
    empty is all NaN. Both skips are exact, and most rows of a 360-degree sweep are sparse. The
    row helpers are inlined (a call per row and helper costs a sixth of the filter), but for
    the coarse ground's two, which LLVM vectorises only as functions of their own.

    Parameters
    ----------
    hmap : ndarray of shape (>= n_x * n_y,), int16
        The binned height map (:func:`bin_max`), ``INT16_MIN`` where empty. Read only: a code
        ``c`` is filtered as ``c - 1`` and empty as ``INT16_MAX`` (the identity of min), as in
        the numpy path, and the ``r`` cells past each edge as empty.
    q, offset : float32
        A filtered (shifted) code ``c`` decodes to ``c * q + offset``.
    shifts : ndarray of int64
        The doubling shifts of one axis (``ground._filter_shifts``).
    scratch : FilterScratch
        ``ring``: the passes along y of the current block's padded rows, then their suffix
        minima; ``ring_full``: which of its rows hold a point (the others stand for
        ``INT16_MAX``); ``row_a, row_b``: the pass along y of one row; ``acc, prefix``: one
        output row's filtered codes, and the running prefix minimum.
    height_out : ndarray of shape (n_x, n_y), float32
        Out: the heights; NaN where the cell itself is empty.
    lowering : Lowering
        The coarse ground the decoded heights are lowered onto (``block`` 0: none).
    """
    ring, ring_full, row_a, row_b, acc, prefix, seen = scratch
    y_p = n_y + 2 * r
    w = 2 * r + 1
    n_sh = len(shifts)
    nan = np.float32(np.nan)
    prefix_full = False
    for ii in range(n_x + 2 * r):
        # the pass along y of padded row ii, into ring slot t = ii % w
        t = ii % w
        dst0 = ring[t] if n_sh == 0 else row_a
        g = ii - r  # the grid row; the r rows past each edge are empty
        full = 0 <= g < n_x and _prepare_row(hmap[g * n_y :], dst0, n_y, r)
        ring_full[t] = full
        seen[t] = full  # whether grid row g holds a point, read when row g is output
        if full:
            src = row_a
            m = y_p
            for k in range(n_sh):
                sh = shifts[k]
                m -= sh
                dst = ring[t] if k == n_sh - 1 else (row_b if k % 2 == 0 else row_a)
                _min_into(src, src[sh:], dst, m)
                src = dst
        # the running prefix minimum of the block from its first row to ii
        if t == 0:
            prefix_full = False
        if full:
            if prefix_full:
                _min_in_place(prefix, ring[t], n_y)
            else:
                _copy_row(ring[t], prefix, n_y)
                prefix_full = True
        if t == w - 1:
            # the block is complete: suffix minima in place, ring[s] = min(ring[s:w])
            for s in range(w - 2, -1, -1):
                if ring_full[s + 1]:
                    if ring_full[s]:
                        _min_in_place(ring[s], ring[s + 1], n_y)
                    else:
                        _copy_row(ring[s + 1], ring[s], n_y)
                        ring_full[s] = True
            prefix_full = False  # the window of row ii - 2 r is this block, the suffix alone
        i = ii - 2 * r  # the output row whose window ends at padded row ii
        if i < 0:
            continue
        if lowering.block > 0 and i % lowering.block == 0:
            _spread_blocks(lowering, i // lowering.block, n_y)
        own = hmap[i * n_y :]
        if not seen[(i + r) % w]:  # grid row i, prepared r rows ago
            _fill_row(height_out[i], nan, n_y)
            continue
        s = i % w  # the window is suffix s of its block and the prefix of the next up to ii
        if ring_full[s] and prefix_full:
            _min_into(ring[s], prefix, acc, n_y)
            _emit_row(acc, own, q, offset, height_out[i], n_y, lowering)
        elif ring_full[s]:
            _emit_row(ring[s], own, q, offset, height_out[i], n_y, lowering)
        else:
            _emit_row(prefix, own, q, offset, height_out[i], n_y, lowering)
    return 0


@kernel
def label_points(z_of, cell_of, height, tolerance, labels):
    """``labels[k] = z_k <= height(cell_k) + tolerance`` (False outside), as the numpy path.

    A point's cell holds a point, so its height is the decoded code, the same float32 as the
    numpy path's ``surf * q + offset``; the spare cell's height is NaN, so a point outside is
    False without a branch.

    Parameters
    ----------
    z_of, cell_of : ndarray of shape (N,), float32 and int32
        From :func:`bin_max`.
    height : ndarray of shape (n_x * n_y + 1,), float32
        The surface (``height_out`` of :func:`filter_decode`, flattened) and a NaN.
    tolerance : float32
    labels : ndarray of shape (N,), bool
        Out.
    """
    for k in range(labels.shape[0]):
        labels[k] = z_of[k] <= height[np.uint64(cell_of[k])] + tolerance
    return 0


@kernel
def heights_at(xy, lookup, out):
    """``out[k]`` = the surface height of position k's cell, NaN outside the region: the numpy
    path's ``GroundSurface.height_at`` (``_cells`` and the gather) in one loop.

    The region test is the numpy path's own, ``bits(f) < bits(n)`` unsigned on the float32 bit
    patterns (``-0.0``, negatives and NaN outside), one compare per axis.

    Parameters
    ----------
    xy : ndarray of shape (N, >=2), float32 or float64
        Positions, metres; each coordinate is rounded to float32 first, as the numpy path does.
    lookup : Lookup
        The surface (NaN in invalid cells) and its grid.
    out : ndarray of shape (N,), float32
        Out.
    """
    x0, y0, inv_cell, n_x, n_y, height = lookup
    bx = _bits(np.float32(n_x))
    by = _bits(np.float32(n_y))
    for k in range(xy.shape[0]):
        out[k] = height_of(xy[k, 0], xy[k, 1], x0, y0, inv_cell, bx, by, height)
    return 0


@kernel(inline=True)
def height_of(x, y, x0, y0, inv_cell, bx, by, height):
    """:func:`heights_at` of one position (``bx, by``: the bits of ``float32(n_x), (n_y)``)."""
    fx = (np.float32(x) - x0) * inv_cell
    fy = (np.float32(y) - y0) * inv_cell
    if (_bits(fx) < bx) & (_bits(fy) < by):  # non-short-circuit: one branch
        return height[np.uint64(np.int32(fx)), np.uint64(np.int32(fy))]
    return np.float32(np.nan)


@kernel
def ground_labels(p, labeller, out):
    """``out[k] = z_k <= height(cell_k) + tolerance`` in float32, False outside the region or
    the z band: the numpy path's ``GroundSurface.is_ground`` in one loop (region test as in
    :func:`heights_at`).

    Parameters
    ----------
    p : ndarray of shape (N, >=3), float32 or float64
        Points, metres; each coordinate is rounded to float32 first, as the numpy path does.
    labeller : Labeller
        The surface (NaN in invalid cells: no point there is ground), its grid and tolerance.
    out : ndarray of shape (N,), bool
        Out.
    """
    for k in range(p.shape[0]):
        out[k] = point_is_ground(p[k, 0], p[k, 1], p[k, 2], labeller)
    return 0


@kernel(inline=True)
def point_is_ground(x, y, z, labeller):
    """:func:`ground_labels` of one point (coordinates rounded to float32 first); ``labeller``
    a :class:`Labeller` (or a tuple of its types)."""
    x0, y0, inv_cell, z0, inv_q, bx, by, bz, height, tolerance = labeller
    z = np.float32(z)
    fx = (np.float32(x) - x0) * inv_cell
    fy = (np.float32(y) - y0) * inv_cell
    fz = (z - z0) * inv_q
    if (_bits(fx) < bx) & (_bits(fy) < by) & (_bits(fz) < bz):
        return z <= height[np.uint64(np.int32(fx)), np.uint64(np.int32(fy))] + tolerance
    return False


def _float_bits(x) -> np.uint32:
    return np.array(x, dtype=np.float32).view(np.uint32)[()]


def lookup(surface) -> Lookup | None:
    """The :class:`Lookup` record of a ``GroundSurface`` (for :func:`heights_at` and GT
    sampling's footprint test), or None where the compiled look-up would not be exact.

    The kernel tests x and y only: it is exact when the band's middle, the z that the numpy
    code gives every position, passes the band test (any non-degenerate band), on a float32
    surface.
    """
    from gadet.geometry.ground import N_HEIGHT_CODES, height_codes_scale

    grid = surface.grid
    if surface.height.dtype != np.float32:
        return None
    z_mid = np.float32(0.5 * (grid.z_min_m + grid.z_max_m))
    z0, inv_q = height_codes_scale(grid)
    if not np.array((z_mid - z0) * inv_q).view(np.uint32) < _float_bits(N_HEIGHT_CODES):
        return None
    return Lookup(np.float32(grid.x_min_m), np.float32(grid.y_min_m),
                  np.float32(1.0 / grid.cell_size_m), *grid.shape, surface.height)


def labeller(surface, tolerance_m: float) -> Labeller | None:
    """The :class:`Labeller` of a ``GroundSurface`` (for :func:`point_is_ground`: its
    ``is_ground`` with the same float32 operations), or None on a surface that is not float32."""
    from gadet.geometry.ground import N_HEIGHT_CODES, height_codes_scale

    grid = surface.grid
    if surface.height.dtype != np.float32:
        return None
    z0, inv_q = height_codes_scale(grid)
    n_x, n_y = grid.shape
    return Labeller(np.float32(grid.x_min_m), np.float32(grid.y_min_m),
                    np.float32(1.0 / grid.cell_size_m), z0, inv_q, _float_bits(n_x),
                    _float_bits(n_y), _float_bits(N_HEIGHT_CODES), surface.height,
                    np.float32(tolerance_m))


def estimate(p, grid, r, shifts, tolerance_m, pits, coarse=None):
    """The surface of ``gadet.geometry.ground._estimate`` (and its labels), kernel by kernel.

    Parameters
    ----------
    p : ndarray of shape (N, >=3), float32
    grid : BevGrid
    r : int
        The filter's half-width.
    shifts : ndarray of int64
        The doubling shifts of one axis (``ground._filter_shifts``).
    tolerance_m : float or None
        Label the points too.
    pits : bool
        Fill the height map's pits first
        (:func:`gadet.geometry._kernels.coarse_ground.close_pits`).
    coarse : CoarseSetting, optional
        Lower the surface onto the coarse ground (and cap it) as it is decoded
        (:func:`gadet.geometry._kernels.coarse_ground.lowering_of`), before labelling.

    Returns
    -------
    (height, labels) or None
        ``height`` (n_x, n_y) float32, ``labels`` (N,) bool or None; None when a coordinate is
        not finite (the caller raises).
    """
    from gadet.geometry.ground import N_HEIGHT_CODES, height_codes_scale

    n_x, n_y = grid.shape
    z0, inv_q = height_codes_scale(grid)
    codes = CodeGrid(np.float32(grid.x_min_m), np.float32(grid.y_min_m),
                     np.float32(1.0 / grid.cell_size_m), z0, inv_q, n_x, n_y, N_HEIGHT_CODES)
    q = np.float32(1.0) / inv_q
    offset = z0 + np.float32(1.5) * q
    work = _scratch(n_x, n_y, r)
    work.hmap.fill(_EMPTY_BIN)
    flat = (p if p.flags.c_contiguous else np.ascontiguousarray(p)).reshape(-1)
    ncol = p.shape[1]
    cell_of, z_of = _point_buffers(len(p))
    if bin_max(flat, ncol, codes, work.hmap, cell_of, z_of, work.chunk_codes):
        return None
    lowering = _NO_LOWERING
    if pits or coarse is not None:
        from gadet.geometry._kernels import coarse_ground as kc

        block = 0 if coarse is None else coarse[0]
        b_x, b_y = (-(-n_x // block), -(-n_y // block)) if block else (0, 0)
        blocks = np.empty(b_x * b_y, dtype=np.int16)
        if pits:  # the blocks' lowest tops come with the closing
            kc.close_pits(work.hmap, n_x, n_y, 0, work.close_rows, block, blocks)
        elif block:
            kc.lowest_tops(work.hmap, n_x, n_y, 0, block, work.close_rows[0], blocks)
        if block:
            lowering = kc.lowering_of(blocks, b_x, b_y, n_y, coarse, z0, q, grid)
    cells = _surface_buffer(n_x * n_y + 1)
    cells[-1] = np.nan  # the spare cell: points outside are not ground
    height = cells[:-1].reshape(n_x, n_y)
    filter_decode(work.hmap, n_x, n_y, r, q, offset, shifts, work.rows, height, lowering)
    if tolerance_m is None:
        return height, None
    labels = np.empty(len(p), dtype=bool)
    label_points(z_of, cell_of, cells, np.float32(tolerance_m), labels)
    return height, labels


_NO_LOWERING = Lowering(0, 0, *(np.zeros(1, np.float32) for _ in range(6)))


class _Scratch(NamedTuple):
    hmap: np.ndarray  # (n_x * n_y + 1,) int16: the height map, a spare slot
    chunk_codes: np.ndarray  # (_CHUNK,) int16: bin_max's codes of one chunk
    close_rows: np.ndarray  # (8, n_y) int16: the pit closing's rows
    rows: FilterScratch


_SCRATCH = threading.local()


_SURFACES = 2  # heights buffers a thread keeps for reuse


def _surface_buffer(size: int) -> np.ndarray:
    """A (size,) float32 buffer for a new surface's heights: one of this thread's last
    ``_SURFACES`` that nothing references any more (CPython's reference count: no surface,
    view or copy-free export holds it), else a fresh one. Fresh multi-megabyte memory is
    page-faulted in as it is first written, which can cost more than the filter."""
    pool = getattr(_SCRATCH, "surfaces", None)
    if pool is None:
        _SCRATCH.surfaces = pool = []
    for k in range(len(pool)):
        if len(pool[k]) == size and sys.getrefcount(pool[k]) == 2:  # the pool, the argument
            return pool[k]
    buf = np.empty(size, np.float32)
    pool.insert(0, buf)
    del pool[_SURFACES:]
    return buf


def _point_buffers(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-thread (n,) int32 and float32 buffers for the points' cells and z, kept at the
    largest size asked for: fresh ones are page-faulted in on every call, a cost that grows
    with the points."""
    bufs = getattr(_SCRATCH, "points", None)
    if bufs is None or len(bufs[0]) < n:
        _SCRATCH.points = bufs = (np.empty(n, np.int32), np.empty(n, np.float32))
    return bufs[0][:n], bufs[1][:n]
_CHUNK = 2048  # points per chunk of bin_max: its cells, codes and z stay in L1


def _scratch(n_x: int, n_y: int, r: int) -> _Scratch:
    """Per-thread buffers, reused from call to call: fresh multi-megabyte arrays are
    page-faulted in on every call, which costs as much as the whole computation."""
    cached = getattr(_SCRATCH, "cache", None)
    if cached is None or cached[0] != (n_x, n_y, r):
        w = 2 * r + 1
        rows = FilterScratch(
            np.empty((w, n_y), np.int16), np.empty(w, bool), np.empty(n_y + 2 * r, np.int16),
            np.empty(n_y + 2 * r, np.int16), np.empty(n_y, np.int16), np.empty(n_y, np.int16),
            np.empty(w, bool))
        hmap = np.empty(n_x * n_y + 1, np.int16)
        close_rows = np.empty((8, n_y), np.int16)
        _SCRATCH.cache = cached = ((n_x, n_y, r), _Scratch(
            hmap, np.empty(_CHUNK, np.int16), close_rows, rows))
    return cached[1]
