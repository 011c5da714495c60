"""Ray x primitive geometry shared by both ray casters: entry and exit, normals, sectors.

Every primitive is intersected in its own unit frame (the world point minus its centre, turned
by its yaw, divided by its half extents), where it is a unit cube, cylinder, sphere or wedge:

- ``BOX``: the cube ``|x|, |y|, |z| <= 1``;
- ``CYLINDER_Z`` / ``CYLINDER_Y``: ``x^2 + y^2 <= 1`` (or ``x^2 + z^2``) between two slabs;
- ``ELLIPSOID``: the unit sphere;
- ``WEDGE_FRONT``: the cube cut by the plane ``x + z <= 0``, so its top slopes down towards
  ``+x`` (a windscreen or a bonnet that falls to the front); ``WEDGE_BACK``: cut by
  ``-x + z <= 0`` (a rear window or a boot that falls to the back). Half extents ``(a, b, c)``
  give a slope of ``c / a`` (rise over run) over the full length ``2 a``.

A sloped face costs one more slab per ray x wedge pair; the other kinds pay nothing for it.

Shapes: ``M`` ray x primitive pairs (or hits), ``K`` primitives.
"""

from __future__ import annotations

import numpy as np

BOX, CYLINDER_Z, CYLINDER_Y, ELLIPSOID, WEDGE_FRONT, WEDGE_BACK = 0, 1, 2, 3, 4, 5

# which unit-frame axes are bounded by slabs and which enter the quadratic, per primitive kind
_SLAB_AXES = np.array([[1, 1, 1], [0, 0, 1], [0, 1, 0], [0, 0, 0], [1, 1, 1], [1, 1, 1]],
                      np.float64)
_QUAD_AXES = np.array([[0, 0, 0], [1, 1, 0], [1, 0, 1], [1, 1, 1], [0, 0, 0], [0, 0, 0]],
                      np.float64)
# the x component of a wedge's cutting plane ``cut * x + z <= 0`` (0: no cut)
_CUT_X = np.array([0.0, 0.0, 0.0, 0.0, 1.0, -1.0])


def unit_intervals(o: np.ndarray, d: np.ndarray, kind: np.ndarray):
    """Entry and exit ``t`` of rays ``o + t d`` through unit cubes, cylinders, spheres, wedges.

    Parameters
    ----------
    o, d : ndarray of shape (M, 3)
        Ray origins and directions in each pair's unit frame.
    kind : ndarray of shape (M,), int
        The primitive kind of each pair.

    Returns
    -------
    t_in, t_out : ndarray of shape (M,)
        The ray is inside the primitive for ``t_in <= t <= t_out`` (none where ``t_in > t_out``).
    """
    slab = _SLAB_AXES[kind]
    quad = _QUAD_AXES[kind]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        d_safe = np.where(np.abs(d) < 1e-12, 1e-12, d)
        t1 = (-1.0 - o) / d_safe
        t2 = (1.0 - o) / d_safe
        lo = np.where(slab > 0, np.minimum(t1, t2), -np.inf).max(1)
        hi = np.where(slab > 0, np.maximum(t1, t2), np.inf).min(1)
        a = (quad * d * d).sum(1)
        b = 2.0 * (quad * o * d).sum(1)
        cc = (quad * o * o).sum(1) - 1.0
        has_quad = quad.any(1)
        disc = b * b - 4.0 * a * cc
        root = np.sqrt(np.maximum(disc, 0.0))
        a_safe = np.where(a > 1e-12, a, 1.0)
        q_lo = np.where(disc >= 0, (-b - root) / (2 * a_safe), np.inf)
        q_hi = np.where(disc >= 0, (-b + root) / (2 * a_safe), -np.inf)
        parallel = has_quad & (a <= 1e-12)
        q_lo = np.where(parallel, np.where(cc <= 0, -np.inf, np.inf), q_lo)
        q_hi = np.where(parallel, np.where(cc <= 0, np.inf, -np.inf), q_hi)
        lo = np.where(has_quad, np.maximum(lo, q_lo), lo)
        hi = np.where(has_quad, np.minimum(hi, q_hi), hi)
        cut = _CUT_X[kind]
        if cut.any():
            lo, hi = _cut_half_space(o, d, cut, lo, hi)
    return lo, hi


def _cut_half_space(o, d, cut, lo, hi):
    """Clip ``[lo, hi]`` to the half-space ``cut * x + z <= 0`` where ``cut != 0``."""
    n_d = cut * d[:, 0] + d[:, 2]
    n_o = cut * o[:, 0] + o[:, 2]
    wedge = cut != 0
    t_c = -n_o / np.where(np.abs(n_d) < 1e-12, 1e-12, n_d)
    lo = np.where(wedge & (n_d < -1e-12), np.maximum(lo, t_c), lo)
    hi = np.where(wedge & (n_d > 1e-12), np.minimum(hi, t_c), hi)
    hi = np.where(wedge & (np.abs(n_d) <= 1e-12) & (n_o > 0), -np.inf, hi)
    return lo, hi


def primitive_incidence(prims, pidx: np.ndarray, p_world: np.ndarray,
                        d_world: np.ndarray) -> np.ndarray:
    """|cos| of the angle between each ray and the surface normal at its hit, shape (M,).

    ``prims`` are :class:`~gadet.datasets.synthetic.sensor.Primitives`, ``pidx`` (M,) the
    primitive of each hit, ``p_world`` (M, 3) the hits and ``d_world`` (M, 3) the unit rays.
    """
    c, s = np.cos(prims.yaw[pidx]), np.sin(prims.yaw[pidx])
    rel = p_world - prims.center[pidx]
    q = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], 1)
    half = prims.half[pidx]
    q = q / half
    kind = prims.kind[pidx]
    slab = _SLAB_AXES[kind]
    quad = _QUAD_AXES[kind]
    # a slab face binds where its coordinate reaches +-1; otherwise the curved surface does
    on_face = slab * (np.abs(q) >= 1.0 - 1e-4)
    face_axis = np.argmax(np.where(slab > 0, np.abs(q), -1.0), axis=1)
    face_n = np.zeros_like(q)
    face_n[np.arange(len(q)), face_axis] = np.sign(q[np.arange(len(q)), face_axis])
    use_face = (kind == BOX) | on_face.any(1)
    n_unit = np.where(use_face[:, None], face_n, quad * q)
    cut = _CUT_X[kind]
    if cut.any():
        # a wedge's sloped face binds where the hit lies on its cutting plane
        on_cut = (cut != 0) & (np.abs(cut * q[:, 0] + q[:, 2]) < 1e-4)
        plane_n = np.stack([cut, np.zeros_like(cut), np.ones_like(cut)], 1)
        n_unit = np.where(on_cut[:, None], plane_n, n_unit)
    n_local = n_unit / half
    n_world = np.stack([c * n_local[:, 0] - s * n_local[:, 1],
                        s * n_local[:, 0] + c * n_local[:, 1], n_local[:, 2]], 1)
    norm = np.linalg.norm(n_world, axis=1)
    norm = np.where(norm > 0, norm, 1.0)
    return np.clip(np.abs(np.einsum("ij,ij->i", n_world, d_world)) / norm, 0.0, 1.0)


def footprint_azimuths(
    centre: np.ndarray, yaw: np.ndarray, half: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The azimuth of each footprint's centre and of its four corners relative to it.

    Parameters
    ----------
    centre : ndarray of shape (K, >=2)
        Footprint centres in the sensor's frame, metres.
    yaw : ndarray of shape (K,)
        Headings, radians.
    half : ndarray of shape (K, >=2)
        Half length and half width, metres.

    Returns
    -------
    az_c : ndarray of shape (K,)
        ``atan2(y, x)`` of each centre, radians.
    rel_az : ndarray of shape (K, 4)
        Each corner's azimuth minus ``az_c``, wrapped to [-pi, pi]: the sector the footprint
        spans is ``az_c + rel_az.min(1)`` to ``az_c + rel_az.max(1)``.
    """
    az_c = np.arctan2(centre[:, 1], centre[:, 0])
    cy_, sy_ = np.cos(yaw), np.sin(yaw)
    sx = np.array([1, 1, -1, -1])[None, :] * half[:, :1]
    sy = np.array([1, -1, 1, -1])[None, :] * half[:, 1:2]
    corner_x = centre[:, :1] + cy_[:, None] * sx - sy_[:, None] * sy
    corner_y = centre[:, 1:2] + sy_[:, None] * sx + cy_[:, None] * sy
    return az_c, np.angle(np.exp(1j * (np.arctan2(corner_y, corner_x) - az_c[:, None])))


__all__ = ["BOX", "CYLINDER_Y", "CYLINDER_Z", "ELLIPSOID", "WEDGE_BACK", "WEDGE_FRONT",
           "footprint_azimuths", "primitive_incidence", "unit_intervals"]
