"""Compiled point queries of GT sampling (numba; see :mod:`gadet.geometry._jit`).

:func:`index_order` builds ``_PointIndex`` of :mod:`gadet.geometry.augment` by a counting sort
(one pass to count, one to place) instead of NumPy's float cell keys and stable argsort: the same
keys from the same float32 arithmetic, and a counting sort is stable, so the same ``order``.

:func:`box_points` is ``_Scene.near_xyz`` followed by ``points_in_boxes`` of
:mod:`gadet.geometry.augment` in one loop over the index cells a query reads: the same float32
square prefilter, the same float64 box test (``cos * dx + sin * dy`` with the caller's ``np.cos``
and ``np.sin``, no fused multiply-add), so the same points pass (tests/geometry/test_augment.py
compares the placements with and without numba). An occupancy query stops at the first point
inside, which is most of the saving: a rejected candidate usually holds hundreds.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from gadet.geometry._ground_kernels import _bits, height_of


@numba.njit(cache=True, nogil=True)
def box_points(order, starts, n_b, a0, a1, b0, b1, xyz, is_ground, want_ground, cx, cy, r,
               box, cos, sin, first_only, out_z):
    """Points of the scene inside ``box`` among the index cells ``[a0, a1] x [b0, b1]``.

    Parameters
    ----------
    order, starts, n_b :
        The ``_PointIndex`` arrays and its cells per row.
    xyz : ndarray of shape (N, 3), float32
    is_ground : ndarray of shape (N,), bool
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
    for a in range(a0, a1 + 1):
        for t in range(starts[a * n_b + b0], starts[a * n_b + b1 + 1]):
            k = order[t]
            if is_ground[k] != want_ground:
                continue
            if _inside(xyz, k, cx, cy, r, box, cos, sin):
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
def footprint_ground(cx, cy, cos, sin, u, v, starts, max_range_m, x0, y0, inv_cell, n_x, n_y,
                     height, out):
    """``_local_ground_many`` on a :class:`~gadet.geometry.ground.GroundSurface`, without the
    sample arrays: per candidate, its footprint samples' heights (the compiled ``height_at``),
    then ``centre if isfinite(centre) and max - min <= max_range_m else NaN``.

    Parameters
    ----------
    cx, cy, cos, sin : ndarray of shape (C, T), float64
        The candidates' centres and ``np.cos``, ``np.sin`` of their yaws.
    u, v : ndarray of shape (S_total,), float64
        The box-frame sample offsets of every object, one after another (``_footprint_grid``).
    starts : ndarray of shape (C + 1,), int64
        Object ``k``'s offsets are ``u[starts[k] : starts[k + 1]]``.
    max_range_m : float
    x0, y0, inv_cell, n_x, n_y, height :
        ``GroundSurface._compiled_lookup()``.
    out : ndarray of shape (C, T), float64
        Out.

    Notes
    -----
    A sample's position is ``(x + c u) - s v`` and ``(y + s u) + c v`` in float64, as NumPy
    evaluates ``x + c * u - s * v``; its height is float32, widened exactly, so max and min are
    NumPy's. A NaN sample makes NumPy's max - min NaN (not <= the range): here, not flat.
    """
    bx = _bits(np.float32(n_x))
    by = _bits(np.float32(n_y))
    n_obj, n_try = cx.shape
    for k in range(n_obj):
        for t in range(n_try):
            x = cx[k, t]
            y = cy[k, t]
            c = cos[k, t]
            s = sin[k, t]
            centre = np.float64(height_of(x, y, x0, y0, inv_cell, bx, by, height))
            lo = np.inf
            hi = -np.inf
            finite = True
            for q in range(starts[k], starts[k + 1]):
                h = np.float64(height_of(x + c * u[q] - s * v[q], y + s * u[q] + c * v[q],
                                         x0, y0, inv_cell, bx, by, height))
                finite &= math.isfinite(h)
                lo = min(lo, h)
                hi = max(hi, h)
            ok = finite and math.isfinite(centre) and hi - lo <= max_range_m
            out[k, t] = centre if ok else np.nan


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
