"""First-hit ray casting for rays in any direction: tilted mounts and non-repetitive scanners.

:func:`gadet.datasets.synthetic.sensor.cast` shares one terrain profile per azimuth column and
enumerates ray x primitive pairs on the column x beam grid of a level spinning lidar. A sensor
mounted with roll or pitch, or one whose rays form no grid (a rosette), has neither, so here:

- Terrain: each ray gets its own profile along its horizontal direction, sampled at the same
  ranges; its first sample whose elevation angle reaches the ray's is found with a running
  maximum, then bisection on the exact height field refines the hit, as in ``cast``.
- Primitives: the rays are sorted by azimuth; each primitive takes the rays inside its
  azimuth sector (a ``searchsorted``) and keeps those inside its elevation band.

Shading, noise and dropout are ``cast``'s own (:func:`~gadet.datasets.synthetic.sensor.shade`,
:func:`~gadet.datasets.synthetic.sensor.noisy_returns`).

Shapes: ``R`` rays, ``J`` range samples, ``P`` primitives, ``N`` returned points. Angles in
radians, lengths in metres.
"""

from __future__ import annotations

import numpy as np

from gadet.datasets.synthetic.sensor import (
    INSTANCE_SHIFT,
    Primitives,
    Scan,
    footprint_azimuths,
    noisy_returns,
    range_samples,
    refine_terrain_hit,
    shade,
    unit_intervals,
    visible_rays,
)
from gadet.datasets.synthetic.terrain import Terrain

_CHUNK_RAYS = 8192
_CHUNK_PAIRS = 2_000_000


def cast_rays(
    sensor,
    dirs_sensor: np.ndarray,
    terrain: Terrain,
    primitives: Primitives,
    *,
    origin_world: np.ndarray,
    R_world_sensor: np.ndarray,
    rings: np.ndarray,
    times_s: np.ndarray,
    rng: np.random.Generator,
) -> Scan:
    """Simulate one sweep of arbitrary rays.

    Parameters
    ----------
    sensor : RotatingLidar or RosetteLidar
        Supplies ``max_range_m``, ``range_noise_m`` and ``dropout``.
    dirs_sensor : ndarray of shape (R, 3)
        Unit ray directions in the sensor frame.
    terrain, primitives
        The world (primitives in the world frame).
    origin_world : ndarray of shape (3,)
        Sensor position in the world frame.
    R_world_sensor : ndarray of shape (3, 3)
        Rotation from the sensor frame to the (level) world frame.
    rings : ndarray of shape (R,), uint16
    times_s : ndarray of shape (R,)
        Laser and firing time of each ray.
    rng : numpy.random.Generator

    Returns
    -------
    Scan
        Points in the sensor frame.
    """
    origin = np.asarray(origin_world, np.float64)
    dirs_world = np.asarray(dirs_sensor, np.float64) @ np.asarray(R_world_sensor, np.float64).T
    t_ground = _terrain_hits(dirs_world, terrain, origin, sensor.max_range_m)
    t_prim, p_prim, inst_ids, unoccluded = _primitive_hits(
        dirs_world, primitives, origin, sensor.max_range_m)
    use_prim = t_prim < t_ground
    t = np.where(use_prim, t_prim, t_ground)
    ray = np.flatnonzero(t <= sensor.max_range_m)
    t = t[ray]
    from_prim = use_prim[ray]
    p_world = origin + t[:, None] * dirs_world[ray]
    labels, refl, cos_inc = shade(terrain, primitives, origin, p_world, t, from_prim,
                                  p_prim[ray[from_prim]])
    rays_visible = visible_rays(labels, from_prim, inst_ids)
    points, keep = noisy_returns(sensor, dirs_sensor[ray], t, refl, cos_inc, rng,
                                 return_p=primitives.hit_return_probability(
                                     from_prim, p_prim[ray[from_prim]]))
    return Scan(
        points=points, labels=labels[keep], instance_ids=inst_ids, rays_unoccluded=unoccluded,
        rays_visible=rays_visible, ring=np.asarray(rings, np.uint16)[ray[keep]],
        time_s=np.asarray(times_s, np.float32)[ray[keep]],
    )


def _terrain_hits(d: np.ndarray, terrain: Terrain, o: np.ndarray, max_range_m: float):
    """Slant range of each ray's first ground hit, shape (R,), ``inf`` where none."""
    rho = range_samples(max_range_m)
    n_j = len(rho)
    out = np.full(len(d), np.inf)
    horiz = np.hypot(d[:, 0], d[:, 1])
    for lo_i in range(0, len(d), _CHUNK_RAYS):
        dd = d[lo_i : lo_i + _CHUNK_RAYS]
        h = np.maximum(horiz[lo_i : lo_i + _CHUNK_RAYS], 1e-9)
        cx, cy = dd[:, 0] / h, dd[:, 1] / h
        tan_e = dd[:, 2] / h
        el = np.arctan(tan_e)
        x = o[0] + cx[:, None] * rho[None, :]
        y = o[1] + cy[:, None] * rho[None, :]
        phi = np.arctan2(terrain.height(x, y) - o[2], rho[None, :])  # (C, J)
        running = np.maximum.accumulate(phi, axis=1)
        reach = running >= el[:, None]
        ok = reach[:, -1]
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            continue
        j = reach[idx].argmax(1)
        lo = np.where(j > 0, rho[np.maximum(j - 1, 0)], 0.3)
        hi = rho[j]
        cxi, cyi, te = cx[idx], cy[idx], tan_e[idx]

        def f(r, cxi=cxi, cyi=cyi, te=te):
            return o[2] + r * te - terrain.height(o[0] + r * cxi, o[1] + r * cyi)

        out[lo_i + idx] = refine_terrain_hit(f, lo, hi) / h[idx]
    del n_j
    return out


def _primitive_hits(d: np.ndarray, prims: Primitives, o: np.ndarray, max_range_m: float):
    """Nearest primitive hit per ray: range (R,), primitive (R,), instances met and their rays."""
    n_rays = len(d)
    t_best = np.full(n_rays, np.inf)
    winner = np.full(n_rays, -1, np.int64)
    empty = np.zeros(0, np.int64)
    if len(prims) == 0 or n_rays == 0:
        return t_best, winner, empty, empty
    centre = prims.center - o
    half = prims.half
    r_xy = np.hypot(half[:, 0], half[:, 1])
    rho_c = np.hypot(centre[:, 0], centre[:, 1])
    idx = np.flatnonzero(rho_c - r_xy < max_range_m)
    if len(idx) == 0:
        return t_best, winner, empty, empty
    centre, yaw, half = centre[idx], prims.yaw[idx], half[idx]
    r_xy, rho_c = r_xy[idx], rho_c[idx]

    # azimuth sector from the footprint's corners, elevation band over its ranges
    az_c, rel_az = footprint_azimuths(centre, yaw, half)
    cy_, sy_ = np.cos(yaw), np.sin(yaw)  # into each primitive's frame, below
    inside = rho_c <= r_xy
    a_lo = az_c + rel_az.min(1)
    a_hi = az_c + rel_az.max(1)
    rho_min = np.maximum(rho_c - r_xy, 0.05)
    rho_max = rho_c + r_xy
    z_top = centre[:, 2] + half[:, 2]
    z_bot = centre[:, 2] - half[:, 2]
    e_hi = np.arctan2(z_top, np.where(z_top > 0, rho_min, rho_max))
    e_lo = np.arctan2(z_bot, np.where(z_bot < 0, rho_min, rho_max))

    az_r = np.arctan2(d[:, 1], d[:, 0])
    el_r = np.arcsin(np.clip(d[:, 2], -1.0, 1.0))
    order = np.argsort(az_r, kind="stable")
    az_sorted = np.concatenate([az_r[order], az_r[order] + 2 * np.pi])  # wraps past +pi
    # sector as an index range into the doubled sorted list
    a_lo = np.where(a_lo < -np.pi, a_lo + 2 * np.pi, a_lo)
    a_hi = np.where(a_hi < a_lo, a_hi + 2 * np.pi, a_hi)
    i_lo = np.searchsorted(az_sorted, a_lo, side="left")
    i_hi = np.searchsorted(az_sorted, a_hi, side="right")
    i_lo = np.where(inside, 0, i_lo)
    i_hi = np.where(inside, n_rays, np.minimum(i_hi, i_lo + n_rays))
    n_pairs = np.maximum(i_hi - i_lo, 0)

    kind = prims.kind[idx]
    inv_half = 1.0 / half
    oc = -centre
    ol_all = np.stack([cy_ * oc[:, 0] + sy_ * oc[:, 1], -sy_ * oc[:, 0] + cy_ * oc[:, 1],
                       oc[:, 2]], 1) * inv_half
    rays_all, t_all, pp_all = [], [], []
    bounds = np.concatenate([[0], np.cumsum(n_pairs)])
    start = 0
    while start < len(idx):
        stop = int(np.searchsorted(bounds, bounds[start] + _CHUNK_PAIRS, side="right")) - 1
        stop = max(stop, start + 1)
        sel = np.arange(start, min(stop, len(idx)))
        start = sel[-1] + 1
        counts = n_pairs[sel]
        total = int(counts.sum())
        if total == 0:
            continue
        pp = np.repeat(sel, counts)
        local = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        ray = order[(i_lo[pp] + local) % n_rays]
        band = (el_r[ray] >= e_lo[pp]) & (el_r[ray] <= e_hi[pp])
        ray, pp = ray[band], pp[band]
        dr = d[ray]
        cp, sp = cy_[pp], sy_[pp]
        dl = np.stack([cp * dr[:, 0] + sp * dr[:, 1], -sp * dr[:, 0] + cp * dr[:, 1],
                       dr[:, 2]], 1) * inv_half[pp]
        t_in, t_out = unit_intervals(ol_all[pp], dl, kind[pp])
        hit = (t_in <= t_out) & (t_in > 1e-3)
        rays_all.append(ray[hit])
        t_all.append(t_in[hit])
        pp_all.append(pp[hit])
    if not rays_all:
        return t_best, winner, empty, empty
    ray, t_in, pp = np.concatenate(rays_all), np.concatenate(t_all), np.concatenate(pp_all)
    np.minimum.at(t_best, ray, t_in)
    win = t_in == t_best[ray]
    winner[ray[win]] = idx[pp[win]]
    inst = (prims.label[idx][pp] >> INSTANCE_SHIFT).astype(np.int64)
    actor = inst > 0
    keys = np.unique(ray[actor] * 65536 + inst[actor])
    instance_ids, unoccluded = np.unique(keys % 65536, return_counts=True)
    return t_best, winner, instance_ids, unoccluded.astype(np.int64)


__all__ = ["cast_rays"]
