"""Compiled point queries of GT sampling (numba; see :mod:`gadet.geometry._jit`).

:func:`box_points` is ``_Scene.near_xyz`` followed by ``points_in_boxes`` of
:mod:`gadet.geometry.augment` in one loop over the index cells a query reads: the same float32
square prefilter, the same float64 box test (``cos * dx + sin * dy`` with the caller's ``np.cos``
and ``np.sin``, no fused multiply-add), so the same points pass (tests/geometry/test_augment.py
compares the placements with and without numba). An occupancy query stops at the first point
inside, which is most of the saving: a rejected candidate usually holds hundreds.
"""

from __future__ import annotations

import numba
import numpy as np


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
    hl = 0.5 * box[3]
    hw = 0.5 * box[4]
    hh = 0.5 * box[5]
    n = 0
    for a in range(a0, a1 + 1):
        for t in range(starts[a * n_b + b0], starts[a * n_b + b1 + 1]):
            k = order[t]
            if is_ground[k] != want_ground:
                continue
            x = xyz[k, 0]
            y = xyz[k, 1]
            if not (abs(x - cx) <= r and abs(y - cy) <= r):
                continue
            dx = np.float64(x) - box[0]
            dy = np.float64(y) - box[1]
            lx = cos * dx + sin * dy
            ly = -sin * dx + cos * dy
            dz = np.float64(xyz[k, 2]) - box[2]
            if abs(lx) <= hl and abs(ly) <= hw and abs(dz) <= hh:
                out_z[n] = xyz[k, 2]
                n += 1
                if first_only:
                    return n
    return n
