"""Compiled loops of GT sampling (numba; see :mod:`gadet.geometry._jit`).

:func:`index_order` builds ``_PointIndex`` of :mod:`gadet.geometry.augment` by a counting sort
(one pass to count, one to place) instead of NumPy's float cell keys and stable argsort: the same
keys from the same float32 arithmetic, and a counting sort is stable, so the same ``order``.

:func:`box_points` is ``_Scene.near_xyz`` followed by ``points_in_boxes`` of
:mod:`gadet.geometry.augment` in one loop over the index cells a query reads: the same float32
square prefilter, the same float64 box test (``cos * dx + sin * dy`` with the caller's ``np.cos``
and ``np.sin``, no fused multiply-add), so the same points pass (tests/geometry/test_augment.py
compares the placements with and without numba). An occupancy query stops at the first point
inside, which is most of the saving: a rejected candidate usually holds hundreds.

:func:`place_chunk` is ``sample_ground_truth``'s loop over a chunk of database objects and their
tries (the footprint test, :func:`footprint_height`; the overlap test up to the exact IoU; the
bottom height and the occupancy test, :func:`box_points`), in the order and the float64
operations of the Python loop it replaced. :func:`bridged_height` reads the surface grown into
its empty cells (``GroundSurface.fill``) at one cell. :func:`copy_unmarked` and
:func:`to_scene_rows` assemble the pasted frame.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from gadet.geometry._ground_kernels import _bits, point_is_ground
from gadet.geometry._jit import kernel_jit

# the bottom height's constants, compiled in as numba takes globals (augment imports this module
# only inside its functions, so it is whole by then)
from gadet.geometry.augment import FOOTPRINT_MARGIN_M, MAX_BOTTOM_SEARCH_M, MIN_GROUND_POINTS


@numba.njit(cache=True, nogil=True)
def box_points(order, starts, n_b, a0, a1, b0, b1, xyz, is_ground, labeller, want_ground, cx,
               cy, r, box, cos, sin, first_only, out_z):
    """Points of the scene inside ``box`` among the index cells ``[a0, a1] x [b0, b1]``.

    Parameters
    ----------
    order, starts, n_b :
        The ``_PointIndex`` arrays and its cells per row.
    xyz : ndarray of shape (N, 3), float32
    is_ground : ndarray of shape (N,) or (0,), bool
        The points' labels, or none: then each point inside is labelled here, by
        ``point_is_ground(..., labeller)`` (``GroundSurface.is_ground``'s test), which reads
        only the points a query takes instead of the whole frame.
    labeller : tuple
        :meth:`GroundSurface._compiled_labeller` (any tuple of its types when ``is_ground`` is
        given).
    want_ground : bool
        Count only the ground (True) or only the non-ground (False) points.
    cx, cy, r : float32
        The prefilter square ``|x - cx|, |y - cy| <= r`` (as ``_near_mask``).
    box : ndarray of shape (7,), float64
    cos, sin : float64
        ``np.cos(box[6])``, ``np.sin(box[6])``.
    first_only : bool
        Stop at the first point inside (an occupancy test).
    out_z : ndarray of shape (>= N,), float32
        Out: the z of the points inside, in scan order.

    Returns
    -------
    int
        How many points were written (at most 1 with ``first_only``).
    """
    n = 0
    known = is_ground.shape[0] > 0
    for a in range(a0, a1 + 1):
        for t in range(starts[a * n_b + b0], starts[a * n_b + b1 + 1]):
            k = order[t]
            if known and is_ground[k] != want_ground:
                continue
            if not _inside(xyz, k, cx, cy, r, box, cos, sin):
                continue
            if not known and point_is_ground(xyz[k, 0], xyz[k, 1], xyz[k, 2],
                                             labeller) != want_ground:
                continue
            out_z[n] = xyz[k, 2]
            n += 1
            if first_only:
                return n
    return n


@numba.njit(cache=True, nogil=True)
def mark_box_points(order, starts, n_b, a0, a1, b0, b1, xyz, cx, cy, r, box, cos, sin, mark):
    """``mark[k] = True`` for every scene point ``k`` inside ``box`` among the index cells
    ``[a0, a1] x [b0, b1]``, ground or not: ``_Scene.near_index`` followed by ``points_in_boxes``
    (the same tests as :func:`box_points`), for the points a pasted object replaces."""
    for a in range(a0, a1 + 1):
        for t in range(starts[a * n_b + b0], starts[a * n_b + b1 + 1]):
            k = order[t]
            if _inside(xyz, k, cx, cy, r, box, cos, sin):
                mark[k] = True


@numba.njit(cache=True, nogil=True, inline="always")
def _inside(xyz, k, cx, cy, r, box, cos, sin):
    """Point ``k`` passes the float32 square prefilter ``|x - cx|, |y - cy| <= r`` and lies in
    ``box`` by the float64 test of ``points_in_boxes`` (its half extents, ``|local| <= half``)."""
    x = xyz[k, 0]
    y = xyz[k, 1]
    if not (abs(x - cx) <= r and abs(y - cy) <= r):
        return False
    dx = np.float64(x) - box[0]
    dy = np.float64(y) - box[1]
    lx = cos * dx + sin * dy
    ly = -sin * dx + cos * dy
    dz = np.float64(xyz[k, 2]) - box[2]
    return abs(lx) <= 0.5 * box[3] and abs(ly) <= 0.5 * box[4] and abs(dz) <= 0.5 * box[5]


@numba.njit(cache=True, nogil=True)
def footprint_ground(cx, cy, cos, sin, u, v, starts, max_range_m, surface, out):
    """``_local_ground_many`` on a :class:`~gadet.geometry.ground.GroundSurface`, without the
    sample arrays: :func:`footprint_height` of every candidate.

    Parameters
    ----------
    cx, cy, cos, sin : ndarray of shape (C, T), float64
        The candidates' centres and ``np.cos``, ``np.sin`` of their yaws.
    u, v : ndarray of shape (S_total,), float64
        The box-frame sample offsets of every object, one after another (``_footprint_grid``).
    starts : ndarray of shape (C + 1,), int64
        Object ``k``'s offsets are ``u[starts[k] : starts[k + 1]]``.
    max_range_m : float
    surface : tuple
        ``_FootprintArgs.surface``.
    out : ndarray of shape (C, T), float64
        Out.
    """
    n_obj, n_try = cx.shape
    for k in range(n_obj):
        for t in range(n_try):
            out[k, t] = footprint_height(cx[k, t], cy[k, t], cos[k, t], sin[k, t], u, v,
                                         starts[k], starts[k + 1], max_range_m, surface)


@numba.njit(cache=True, nogil=True)
def footprint_height(x, y, c, s, u, v, q0, q1, max_range_m, surface):
    """One candidate's footprint test: the ground height at its centre ``(x, y)`` when every
    sample ``q0 <= q < q1`` of its footprint (yaw's cos and sin ``c``, ``s``) has a height and
    their spread is at most ``max_range_m``, else NaN.

    ``surface`` is ``(x0, y0, inv_cell, bits of float32(n_x), bits of float32(n_y), height,
    reach, k2, known, memo)``: the compiled ``height_at`` of the surface, grown ``sqrt(k2)``
    cells into its empty cells (:func:`bridged_height`) when ``reach >= 0``.

    Notes
    -----
    A sample's position is ``(x + c u) - s v`` and ``(y + s u) + c v`` in float64, as NumPy
    evaluates ``x + c * u - s * v``; its height is float32, widened exactly, so max and min are
    NumPy's. A NaN sample makes NumPy's max - min NaN (not <= the range): here, not flat. The
    scan stops at the first sample that decides the answer (a non-finite height, or a spread
    already above the range, which later samples can only widen), since most candidates fail.
    """
    x0, y0, inv_cell, bx, by, height, reach, k2, known, memo = surface
    centre = np.float64(_sample_height(x, y, x0, y0, inv_cell, bx, by, height, reach, k2,
                                       known, memo))
    if not math.isfinite(centre):
        return np.nan
    lo = np.inf
    hi = -np.inf
    for q in range(q0, q1):
        h = np.float64(_sample_height(x + c * u[q] - s * v[q], y + s * u[q] + c * v[q], x0, y0,
                                      inv_cell, bx, by, height, reach, k2, known, memo))
        lo = min(lo, h)
        hi = max(hi, h)
        if not (math.isfinite(h) and hi - lo <= max_range_m):
            return np.nan  # NaN, or already too uneven: the whole footprint fails too
    return centre


@numba.njit(cache=True, nogil=True, inline="always")
def _sample_height(x, y, x0, y0, inv_cell, bx, by, height, reach, k2, known, memo):
    """``height_of`` of one position, on the bridged surface where ``reach >= 0``."""
    fx = (np.float32(x) - x0) * inv_cell
    fy = (np.float32(y) - y0) * inv_cell
    if not ((_bits(fx) < bx) & (_bits(fy) < by)):
        return np.float32(np.nan)
    i = np.int64(np.int32(fx))
    j = np.int64(np.int32(fy))
    if reach < 0:
        return height[i, j]
    return bridged_height(i, j, height, reach, k2, known, memo)


@numba.njit(cache=True, nogil=True)
def finite_bounds(x, y):
    """``(any, x_min, y_min, x_max, y_max)`` over the rows where ``x`` and ``y`` are both finite
    (float32 min and max are exact, so NumPy's ``x[finite].min()`` and so on)."""
    found = False
    x_lo = x_hi = y_lo = y_hi = np.float32(0)
    for k in range(x.shape[0]):
        a = x[k]
        b = y[k]
        if not (math.isfinite(a) and math.isfinite(b)):
            continue
        if not found:
            x_lo = x_hi = a
            y_lo = y_hi = b
            found = True
            continue
        x_lo = min(x_lo, a)
        x_hi = max(x_hi, a)
        y_lo = min(y_lo, b)
        y_hi = max(y_hi, b)
    return found, x_lo, y_lo, x_hi, y_hi


@numba.njit(cache=True, nogil=True)
def _cell(v, n):
    """``clip(floor(v), 0, n - 1)`` of a float32 ``v`` that is not NaN, as an int: below 1 it
    is 0 (floor <= 0), from ``n`` on it is ``n - 1``, and in between truncation is the floor."""
    if v < 1:
        return 0
    if v >= n:
        return n - 1
    return np.int64(v)


@numba.njit(cache=True, nogil=True)
def index_order(x, y, x0, y0, cell_m, n_a, n_b, order, starts):
    """``_PointIndex.build``'s ``order`` and ``starts`` (N,) and (n_a * n_b + 1,), in place.

    The key of a point is ``clip(floor((x - x0) / cell_m), 0, n_a - 1) * n_b + (same along y)``
    with the quotient in float32, as NumPy evaluates it on float32 ``x`` with Python-float
    ``x0`` and ``cell_m``; a NaN coordinate gives key 0 and an infinite one the edge cell, as
    there (``np.nan_to_num`` of the key, ``np.clip`` of infinities).

    Parameters
    ----------
    x, y : ndarray of shape (N,), float32
    x0, y0, cell_m : float32
    n_a, n_b : int
    order : ndarray of shape (N,), int64
        Out: the point indices grouped by key, in index order within a key.
    starts : ndarray of shape (n_a * n_b + 1,), int64
        Out: ``order[starts[c] : starts[c + 1]]`` are the points of cell ``c``; zeroed here.
    """
    n = x.shape[0]
    keys = np.empty(n, np.int32)
    starts[:] = 0
    # cell_m is a power of two (_PointIndex.build doubles it from 1 m), so the quotient is the
    # product with its exact inverse: the same correctly rounded float32, without a division
    inv = np.float32(np.float32(1.0) / cell_m)
    # A sweep's successive points mostly share a cell (runs of about 7 in 1 m cells), so both
    # passes work a run at a time: a count or a fill pointer kept in a register instead of one
    # read-modify-write of memory per point (about 1.7 -> 1.3 ms per KITTI sweep).
    prev = -1
    run = 0
    for k in range(n):
        u = np.float32(np.float32(x[k] - x0) * inv)
        v = np.float32(np.float32(y[k] - y0) * inv)
        c = 0 if (u != u or v != v) else _cell(u, n_a) * n_b + _cell(v, n_b)
        keys[k] = c
        if c != prev:
            if prev >= 0:
                starts[prev + 1] += run
            prev = c
            run = 0
        run += 1
    if prev >= 0:
        starts[prev + 1] += run
    for c in range(1, starts.shape[0]):
        starts[c] += starts[c - 1]
    fill = starts[:-1].copy()
    k = 0
    while k < n:
        c = keys[k]
        at = fill[c]
        while k < n and keys[k] == c:
            order[at] = k
            at += 1
            k += 1
        fill[c] = at


# ---------------------------------------------------------------------------------------------
# The placement loop (sample_ground_truth's tries of a chunk of database objects)
# ---------------------------------------------------------------------------------------------

#: :func:`place_chunk` ran to the end of the chunk or filled the quota.
PLACE_DONE = 0
#: A try passed the overlap test and needs the scene's point tests, which are not built yet.
PLACE_NEED_SCENE = 1
#: A try's overlap test is within ``separation_margin_m`` of touching: the caller decides it
#: with the exact IoU.
PLACE_UNSURE = 2



@numba.njit(cache=True, nogil=True)
def _overlap_state(cand, c, s, taken, t_cos, t_sin, t_hx, t_hy, n_taken, margin):
    """``augment._overlaps`` up to its exact IoU: 0 when ``cand`` is clear of every taken box,
    1 when it surely overlaps one, 2 when some pair is within ``margin`` of touching and none
    surely overlaps (the caller then clips polygons). The same float64 operations as
    ``half_extents_bev`` and ``separation_bev``."""
    ac = abs(c)
    as_ = abs(s)
    chx = 0.5 * (cand[3] * ac + cand[4] * as_)
    chy = 0.5 * (cand[3] * as_ + cand[4] * ac)
    unsure = False
    for j in range(n_taken):
        if not (abs(cand[0] - taken[j, 0]) < chx + t_hx[j]
                and abs(cand[1] - taken[j, 1]) < chy + t_hy[j]):
            continue
        gap = _separation(cand, c, s, taken[j], t_cos[j], t_sin[j])
        if gap < -margin:
            return 1
        if gap <= margin:
            unsure = True
    return 2 if unsure else 0


@numba.njit(cache=True, nogil=True, inline="always")
def _axis_gap(a, ca, sa, b, cb, sb, dx, dy, ux, uy):
    half_a = 0.5 * (a[3] * abs(ca * ux + sa * uy) + a[4] * abs(-sa * ux + ca * uy))
    half_b = 0.5 * (b[3] * abs(cb * ux + sb * uy) + b[4] * abs(-sb * ux + cb * uy))
    return abs(dx * ux + dy * uy) - half_a - half_b


@numba.njit(cache=True, nogil=True)
def _separation(a, ca, sa, b, cb, sb):
    """``boxes.separation_bev(a, b[None])[0]`` with the yaws' ``np.cos`` and ``np.sin`` given."""
    dx = b[0] - a[0]
    dy = b[1] - a[1]
    gap = -np.inf
    gap = max(gap, _axis_gap(a, ca, sa, b, cb, sb, dx, dy, ca, sa))
    gap = max(gap, _axis_gap(a, ca, sa, b, cb, sb, dx, dy, -sa, ca))
    gap = max(gap, _axis_gap(a, ca, sa, b, cb, sb, dx, dy, cb, sb))
    gap = max(gap, _axis_gap(a, ca, sa, b, cb, sb, dx, dy, -sb, cb))
    return gap


@numba.njit(cache=True, nogil=True)
def _span(lo, hi, origin, cell_m, n, margin):
    """``_PointIndex._span``: the index cells (inclusive) that ``[lo, hi]`` reads."""
    a0 = min(max(math.floor((lo - margin - origin) / cell_m), 0), n - 1)
    a1 = min(max(math.floor((hi + margin - origin) / cell_m), 0), n - 1)
    return a0, a1


@numba.njit(cache=True, nogil=True)
def _query_cells(box, c, s, ix_x0, ix_y0, ix_cell, n_a, n_b, span_margin):
    """``_Scene._kernel_query`` of ``box``: the index cells ``(a0, a1, b0, b1)`` under its
    axis-aligned extent and its prefilter square's half edge ``r`` (the same float64
    arithmetic)."""
    r = 0.5 * math.hypot(box[3], box[4]) + 1e-3
    rx = 0.5 * (box[3] * abs(c) + box[4] * abs(s))
    ry = 0.5 * (box[3] * abs(s) + box[4] * abs(c))
    a0, a1 = _span(box[0] - rx, box[0] + rx, ix_x0, ix_cell, n_a, span_margin)
    b0, b1 = _span(box[1] - ry, box[1] + ry, ix_y0, ix_cell, n_b, span_margin)
    return a0, a1, b0, b1, r


@numba.njit(cache=True, nogil=True)
def _query(box, c, s, want_ground, first_only, order, starts, ix_x0, ix_y0, ix_cell, n_a, n_b,
           span_margin, xyz, is_ground, labeller, out_z):
    """``_Scene.z_inside(box, ground=want_ground, first_only=...)``: :func:`_query_cells`, then
    :func:`box_points`."""
    a0, a1, b0, b1, r = _query_cells(box, c, s, ix_x0, ix_y0, ix_cell, n_a, n_b, span_margin)
    return box_points(order, starts, n_b, a0, a1, b0, b1, xyz, is_ground, labeller, want_ground,
                      np.float32(box[0]), np.float32(box[1]), np.float32(r), box, c, s,
                      first_only, out_z)


@numba.njit(cache=True, nogil=True)
def _percentile(zs, n, q):
    """``augment._percentiles`` of the sorted ``zs[:n]`` at one ``q`` (NumPy's linear method)."""
    v = (n - 1) * (q / 100.0)
    if v >= n - 1:
        return np.float64(zs[n - 1])
    i = math.floor(v)
    g = v - i
    a = zs[i]
    b = zs[i + 1]
    d = np.float64(b - a)  # the float32 difference, as NumPy's lerp takes it
    if g >= 0.5:
        return np.float64(b) - d * (1 - g)
    return np.float64(a) + d * g


@numba.njit(cache=True, nogil=True)
def place_chunk(cands, z0, z0_known, foot_u, foot_v, foot_starts, surface, cos, sin, k0, t0,
                t0_clear, need, placed, taken, t_cos, t_sin,
                t_hx, t_hy, n_taken, scene_ready, order, starts, ix_x0, ix_y0, ix_cell, n_a,
                n_b, span_margin, xyz, is_ground, labeller, z_buf, max_range_m,
                separation_margin,
                column, box, fit_t, fit_bottom, counts, mark):
    """``sample_ground_truth``'s loop over one chunk of database objects, compiled.

    Object ``k`` of the chunk tries its candidates ``cands[k]`` in order and takes the first
    that fits (``augment._test_try``: footprint height ``z0`` finite, no overlap, a bottom
    height from the ground points, no non-ground point inside); a placed box joins ``taken``
    at once, so the next tries see it. The loop stops when ``placed`` reaches ``need``.

    Parameters
    ----------
    cands : ndarray of shape (C, T, 7), float64
        The chunk's candidate boxes (no z yet).
    z0 : ndarray of shape (C, T), float64
        Footprint heights (NaN: not all ground); when not ``z0_known``, written here as each try
        is reached (:func:`footprint_height` with ``foot_u``, ``foot_v``, ``foot_starts`` and
        ``surface``, as :func:`footprint_ground` would), so that the tries after a fit and the
        objects after the quota fills are never tested.
    z0_known : bool
    foot_u, foot_v, foot_starts, surface :
        ``_FootprintArgs`` of the chunk (any arrays and tuple of their types when ``z0_known``).
    cos, sin : ndarray of shape (C, T), float64
        ``np.cos``, ``np.sin`` of the yaws.
    k0, t0 : int
        Where to start (0, 0, or where an earlier call returned).
    t0_clear : bool
        The try ``(k0, t0)`` is known to be clear of every taken box (the caller decided it).
    need, placed : int
        The class's quota left at the chunk's start, and how many it placed so far.
    taken, t_cos, t_sin, t_hx, t_hy : ndarray of shape (>= n_taken + C, ...), float64
        The boxes nothing may overlap, their yaws' cos and sin and ``half_extents_bev``; a
        placed box is appended (row ``n_taken``).
    n_taken : int
    scene_ready : bool
        The scene's labels and index exist (else the call returns ``PLACE_NEED_SCENE`` before
        the first point test).
    order, starts, ix_x0, ix_y0, ix_cell, n_a, n_b, span_margin :
        The scene's ``_PointIndex`` and ``_SPAN_MARGIN_M``.
    xyz, is_ground, labeller :
        The points (N, >= 3) float32 and their labels or the labeller (:func:`box_points`).
    z_buf : ndarray of shape (>= N,), float32
        Scratch.
    max_range_m, separation_margin : float
    column, box : ndarray of shape (7,), float64
        Scratch.
    fit_t, fit_bottom : ndarray of shape (C,)
        Out: the try each object placed and its bottom height (the caller sets ``fit_t`` to -1,
        none, before the first call).
    counts : ndarray of shape (4,), int64
        In and out: the rejections ("ground", "overlap", "occupied") and the tries tested.
    mark : ndarray of shape (N,) or (0,), bool
        In and out: the scene points inside each placed box are marked (as
        ``_Scene.mark_inside``), unless it has no rows.

    Returns
    -------
    status, k, t, placed, n_taken : int
        ``PLACE_DONE`` (``k``: objects used), or where a ``PLACE_NEED_SCENE`` or ``PLACE_UNSURE``
        stopped (call again from ``(k, t)`` once the caller has acted).
    """
    n_obj, n_try = z0.shape
    for k in range(k0, n_obj):
        if placed >= need:
            return PLACE_DONE, k, 0, placed, n_taken
        for t in range(t0 if k == k0 else 0, n_try):
            resumed = t0_clear and k == k0 and t == t0  # past the footprint and overlap tests
            if not (z0_known or resumed):
                z0[k, t] = footprint_height(cands[k, t, 0], cands[k, t, 1], cos[k, t], sin[k, t],
                                            foot_u, foot_v, foot_starts[k], foot_starts[k + 1],
                                            max_range_m, surface)
            if not math.isfinite(z0[k, t]):
                counts[0] += 1
                counts[3] += 1
                continue
            cand = cands[k, t]
            c = cos[k, t]
            s = sin[k, t]
            if not resumed:
                state = _overlap_state(cand, c, s, taken, t_cos, t_sin, t_hx, t_hy, n_taken,
                                       separation_margin)
                if state == 1:
                    counts[1] += 1
                    counts[3] += 1
                    continue
                if state == 2:
                    return PLACE_UNSURE, k, t, placed, n_taken
            if not scene_ready:
                return PLACE_NEED_SCENE, k, t, placed, n_taken
            counts[3] += 1
            # the box bottom (augment._bottom_height)
            for q in range(7):
                column[q] = cand[q]
            column[3] += 2 * FOOTPRINT_MARGIN_M
            column[4] += 2 * FOOTPRINT_MARGIN_M
            column[2] = z0[k, t]
            column[5] = 2.0 * MAX_BOTTOM_SEARCH_M
            n = _query(column, c, s, True, False, order, starts, ix_x0, ix_y0, ix_cell, n_a,
                       n_b, span_margin, xyz, is_ground, labeller, z_buf)
            if n < MIN_GROUND_POINTS:
                counts[0] += 1
                continue
            zs = z_buf[:n]
            zs.sort()
            lo = _percentile(zs, n, 10.0)
            bottom = _percentile(zs, n, 50.0)
            hi = _percentile(zs, n, 90.0)
            if not hi - lo <= max_range_m:
                counts[0] += 1
                continue
            # free of non-ground points (augment._test_try's occupancy test)
            for q in range(7):
                box[q] = cand[q]
            box[2] = bottom + cand[5] / 2
            if _query(box, c, s, False, True, order, starts, ix_x0, ix_y0, ix_cell, n_a, n_b,
                      span_margin, xyz, is_ground, labeller, z_buf) > 0:
                counts[2] += 1
                continue
            fit_t[k] = t
            fit_bottom[k] = bottom
            for q in range(7):
                taken[n_taken, q] = box[q]
            t_cos[n_taken] = c
            t_sin[n_taken] = s
            t_hx[n_taken] = 0.5 * (box[3] * abs(c) + box[4] * abs(s))
            t_hy[n_taken] = 0.5 * (box[3] * abs(s) + box[4] * abs(c))
            n_taken += 1
            placed += 1
            if mark.shape[0] > 0:
                a0, a1, b0, b1, r = _query_cells(box, c, s, ix_x0, ix_y0, ix_cell, n_a, n_b,
                                                 span_margin)
                mark_box_points(order, starts, n_b, a0, a1, b0, b1, xyz, np.float32(box[0]),
                                np.float32(box[1]), np.float32(r), box, c, s, mark)
            break
    return PLACE_DONE, n_obj, 0, placed, n_taken


# ---------------------------------------------------------------------------------------------
# The assembled frame (sample_ground_truth's kept scene rows, then each pasted object)
# ---------------------------------------------------------------------------------------------


@kernel_jit()
def copy_unmarked(p, mark, out):
    """The rows of ``p`` (N, 4) float32 whose ``mark`` is False, in order, into ``out``; returns
    how many (``np.take(p, np.flatnonzero(~mark), axis=0)`` without the index array)."""
    n = 0
    for k in range(p.shape[0]):
        if mark[k]:
            continue
        out[n, 0] = p[k, 0]
        out[n, 1] = p[k, 1]
        out[n, 2] = p[k, 2]
        out[n, 3] = p[k, 3]
        n += 1
    return n


@kernel_jit()
def to_scene_rows(obj, bx, by, bz, c, s, out):
    """``augment._to_scene``: box-frame points ``obj`` (n, 4) float32 turned by the yaw (``c``,
    ``s``: NumPy's cos and sin) and moved to ``(bx, by, bz)``, into ``out`` (n, 4) float32; the
    same float64 operations in the same order, then rounded to float32."""
    for k in range(obj.shape[0]):
        x = np.float64(obj[k, 0])
        y = np.float64(obj[k, 1])
        out[k, 0] = np.float32(bx + c * x - s * y)
        out[k, 1] = np.float32(by + s * x + c * y)
        out[k, 2] = np.float32(bz + np.float64(obj[k, 2]))
        out[k, 3] = obj[k, 3]


# ---------------------------------------------------------------------------------------------
# The bridged surface, cell by cell (GT sampling's footprint test)
# ---------------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True, inline="always")
def bridged_height(i, j, height, reach, k2, known, memo):
    """The height of cell ``(i, j)`` of the surface grown ``sqrt(k2)`` cells into its empty
    cells: ``GroundSurface.fill(k)``'s (and ``fill_within``'s) value there, found by a search
    around the cell instead of a transform of the whole grid; NaN beyond the reach.

    The transform's winner is the least ``(d^2 + dj^2, column)`` over the columns ``dj`` away,
    ``d`` being the distance to the column's nearest valid row (the row before on a tie): SciPy's
    column pass keeps that row, and its row walk the leftmost of equally near sites. A column
    ``|dj|`` away can only win within ``d^2 <= k2 - dj^2``, so each column is searched outward
    from row ``i`` (the row before first) to that bound, and no farther column is read
    (``k2 < (reach + 1)^2``). The answer is kept in ``memo`` (``known`` marks it), since
    neighbouring footprints read the same cells.

    Parameters
    ----------
    i, j : int
        A cell of the grid.
    height : ndarray of shape (n0, n1), float32
        The surface, NaN where empty.
    reach : int
        ``floor(k)``.
    k2 : float
        ``k ** 2``.
    known, memo : ndarray of shape (n0, n1), bool and float32
        In and out: the cells answered so far and their answers.
    """
    h = height[i, j]
    if h == h:
        return h
    if not known[i, j]:  # the search, a call of its own: the look-ups above are most calls
        memo[i, j] = _bridge_search(i, j, height, reach, k2)
        known[i, j] = True
    return memo[i, j]


@numba.njit(cache=True, nogil=True)
def _bridge_search(i, j, height, reach, k2):
    """:func:`bridged_height` of an empty cell, searched: the columns nearest first (``j``,
    then ``j - 1``, ``j + 1``, ``j - 2``, ...), each outward from row ``i`` to its nearest valid
    row, keeping the least ``(d^2, column)``. A column ``|dj|`` away holds nothing nearer than
    ``dj^2``, so the search stops at the first column farther than the best so far; the key
    keeps the leftmost of equally near columns whatever the order they are read in."""
    n0, n1 = height.shape
    best_d2 = np.int64(-1)
    best_row = 0
    best_col = 0
    for step in range(0, 2 * reach + 1):
        dj = np.int64((step + 1) // 2)
        c = j - dj if step % 2 == 1 else j + dj
        dj2 = dj * dj
        if np.float64(dj2) > k2 or (best_d2 >= 0 and dj2 > best_d2):
            break
        if c < 0 or c >= n1:
            continue
        left = k2 - np.float64(dj2)
        for d in range(0, reach + 1):
            d2 = np.int64(d * d) + dj2
            if np.float64(d * d) > left or (best_d2 >= 0 and d2 > best_d2):
                break
            row = -1
            if i - d >= 0 and height[i - d, c] == height[i - d, c]:
                row = i - d  # the row before wins a tie within the column
            elif i + d < n0 and height[i + d, c] == height[i + d, c]:
                row = i + d
            if row >= 0:
                if best_d2 < 0 or d2 < best_d2 or (d2 == best_d2 and c < best_col):
                    best_d2 = d2
                    best_row = row
                    best_col = c
                break
    return height[best_row, best_col] if best_d2 >= 0 else np.float32(np.nan)
