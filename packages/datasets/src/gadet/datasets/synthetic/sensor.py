"""A Velodyne HDL-64E as KITTI mounts it, and a vectorised first-hit ray caster.

KITTI's lidar (Geiger et al., "Vision meets Robotics: The KITTI Dataset", IJRR 2013, section 2)
is an HDL-64E on the roof, 1.73 m above the road, turning at 10 Hz. Its 64 lasers span about
+2 deg to -24.8 deg of elevation in two blocks (upper: +2 to -8.33 deg in 1/3 deg steps; lower:
-8.83 to -24.8 deg in about 1/2 deg steps). One turn fires about 2,000 times per laser.

Ray casting has no per-ray Python loop:

- Terrain: every azimuth column shares one terrain profile. The profile is sampled at ~180
  horizontal ranges, turned into elevation angles ``phi_j = atan((h_j - z0) / rho_j)`` and
  accumulated with a running maximum; a beam of elevation ``e`` first meets the ground at the first
  sample where that maximum reaches ``e``, found for all beams of all columns with one
  ``searchsorted``. Bisection on the exact height field then refines the hit inside its bracket.
- Primitives (boxes, vertical and lateral cylinders, ellipsoids): each is transformed into its own
  unit frame, where the ray meets a unit cube, cylinder or sphere; intersections are computed for
  ray x primitive pairs only inside each primitive's azimuth sector and elevation band.

The nearest of the terrain and primitive hits is the return, so occlusion is real. Range noise,
dropout and an intensity from material reflectivity and incidence angle come last.

Shapes: ``B`` beams, ``K`` azimuth steps, ``R = B * K`` rays (ray ``c * B + b`` is column ``c``,
beam ``b``), ``P`` primitives, ``N`` returned points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gadet.datasets.synthetic.intersect import (
    BOX,
    CYLINDER_Y,
    CYLINDER_Z,
    ELLIPSOID,
    WEDGE_BACK,
    WEDGE_FRONT,
    footprint_azimuths,
    primitive_incidence,
    unit_intervals,
)
from gadet.datasets.synthetic.response import SensorResponse, respond
from gadet.datasets.synthetic.terrain import Terrain

INSTANCE_SHIFT = 16


def hdl64e_elevations_rad() -> np.ndarray:
    """The 64 beam elevations of an HDL-64E, ascending, shape (64,), radians."""
    upper = np.linspace(2.0, -8.33, 32)
    lower = np.linspace(-8.83, -24.8, 32)
    return np.sort(np.deg2rad(np.concatenate([upper, lower])))


def kitti_block_elevations_rad() -> np.ndarray:
    """The HDL-64E's two laser blocks at their nominal spacing, ascending, (64,), radians.

    Upper block +2 to -8.33 deg in 1/3 deg steps, lower block -8.83 to -24.33 deg in 1/2 deg
    steps: the per-laser median elevations of the real KITTI sweeps follow these steps, and
    their lowest laser lies near -24 deg, not at the -24.8 deg of :func:`hdl64e_elevations_rad`.
    """
    upper = 2.0 - np.arange(32) / 3.0
    lower = -8.83 - 0.5 * np.arange(32)
    return np.sort(np.deg2rad(np.concatenate([upper, lower])))


@dataclass(frozen=True)
class RotatingLidar:
    """A spinning multi-beam lidar: ``B`` lasers at fixed elevations, ``K`` firings per turn.

    Parameters
    ----------
    elevation_rad : ndarray of shape (B,)
        Beam elevations, ascending (rad).
    azimuth_steps : int
        Firings per laser per turn (K).
    height_m : float
        Sensor height above the road under it.
    max_range_m : float
        Longest slant range that returns.
    range_noise_m : float
        Standard deviation of the Gaussian range noise.
    dropout : float
        Base probability that a return is lost; it grows with range and on dark surfaces.
    rate_hz : float
        Turns per second.
    name : str
        The catalogue name (:mod:`gadet.datasets.synthetic.sensors`).
    response : SensorResponse, optional
        How intensity, dropout and noise follow from the hits
        (:mod:`gadet.datasets.synthetic.response`); ``None`` keeps the simulator's first model
        (see :func:`noisy_returns`).
    """

    elevation_rad: np.ndarray
    azimuth_steps: int = 2000
    height_m: float = 1.73
    max_range_m: float = 120.0
    range_noise_m: float = 0.02
    dropout: float = 0.015
    rate_hz: float = 10.0
    name: str = "hdl64e"
    response: SensorResponse | None = None

    @property
    def n_beams(self) -> int:
        return len(self.elevation_rad)

    def azimuths_rad(self) -> np.ndarray:
        """Column azimuths in the lidar frame, shape (K,), from -pi upwards."""
        k = self.azimuth_steps
        return -np.pi + 2.0 * np.pi * (np.arange(k) + 0.5) / k

    def directions(self) -> np.ndarray:
        """Unit ray directions in the lidar frame, shape (K * B, 3), ray ``c * B + b``."""
        az = self.azimuths_rad()[:, None]
        el = self.elevation_rad[None, :]
        d = np.stack(
            np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)),
            axis=-1,
        )
        return d.reshape(-1, 3)

    def ray_times_s(self) -> np.ndarray:
        """Firing time of each ray after the turn's start, shape (K * B,), seconds."""
        col = (np.arange(self.azimuth_steps) + 0.5) / (self.azimuth_steps * self.rate_hz)
        return np.repeat(col, self.n_beams)

    def ray_rings(self) -> np.ndarray:
        """Laser of each ray, 0 the lowest, shape (K * B,), uint16."""
        return np.tile(np.arange(self.n_beams, dtype=np.uint16), self.azimuth_steps)


#: The first sensor model, kept under its old name.
Hdl64e = RotatingLidar


def hdl64e(*, azimuth_steps: int = 2000) -> Hdl64e:
    """The KITTI HDL-64E with ``azimuth_steps`` firings per turn."""
    if azimuth_steps < 8:
        raise ValueError(f"azimuth_steps must be >= 8, got {azimuth_steps}")
    return Hdl64e(elevation_rad=hdl64e_elevations_rad(), azimuth_steps=int(azimuth_steps))


@dataclass(frozen=True)
class Primitives:
    """Solid primitives in the world frame, each with a material and a label.

    Parameters
    ----------
    kind : ndarray of shape (P,), int8
        ``BOX``, ``CYLINDER_Z`` (axis up), ``CYLINDER_Y`` (axis across, a wheel) or ``ELLIPSOID``.
    center : ndarray of shape (P, 3)
        World centre (m).
    half : ndarray of shape (P, 3)
        Half extents of the primitive's own bounding box along its axes (m): a cylinder's radius
        sits on its two round axes.
    yaw : ndarray of shape (P,)
        Rotation about +z (rad).
    reflectivity : ndarray of shape (P,)
        Lidar reflectivity in [0, 1].
    label : ndarray of shape (P,), uint32
        SemanticKITTI label: class in the lower 16 bits, instance in the upper 16 bits.
    return_probability : ndarray of shape (P,), optional
        Probability in [0, 1] that a hit on the primitive returns at all (glass: little);
        ``None`` is 1 everywhere.
    """

    kind: np.ndarray
    center: np.ndarray
    half: np.ndarray
    yaw: np.ndarray
    reflectivity: np.ndarray
    label: np.ndarray
    return_probability: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.kind)

    @staticmethod
    def empty() -> Primitives:
        return Primitives(
            kind=np.zeros(0, np.int8), center=np.zeros((0, 3)), half=np.zeros((0, 3)),
            yaw=np.zeros(0), reflectivity=np.zeros(0), label=np.zeros(0, np.uint32),
        )

    @staticmethod
    def concatenate(parts: list[Primitives]) -> Primitives:
        parts = [p for p in parts if len(p)]
        if not parts:
            return Primitives.empty()
        ret = None
        if any(p.return_probability is not None for p in parts):
            ret = np.concatenate([np.ones(len(p)) if p.return_probability is None
                                  else p.return_probability for p in parts])
        return Primitives(
            **{
                f: np.concatenate([getattr(p, f) for p in parts])
                for f in ("kind", "center", "half", "yaw", "reflectivity", "label")
            },
            return_probability=ret,
        )

    def hit_return_probability(self, from_prim: np.ndarray, pidx: np.ndarray):
        """Return probability of each hit (H,) (ground: 1), or ``None`` where all are 1.

        ``from_prim`` (H,) marks the primitive hits, ``pidx`` the primitive of each of those.
        """
        if self.return_probability is None:
            return None
        out = np.ones(len(from_prim))
        out[from_prim] = self.return_probability[pidx]
        return out


@dataclass(frozen=True)
class Scan:
    """One simulated turn.

    Parameters
    ----------
    points : ndarray of shape (N, 4), float32
        ``[x, y, z, intensity]`` in the lidar frame (level, x along the ego heading).
    labels : ndarray of shape (N,), uint32
        SemanticKITTI labels of the points.
    instance_ids : ndarray of shape (I,), int64
        Instances that at least one ray meets.
    rays_unoccluded : ndarray of shape (I,), int64
        Rays that would meet each instance if nothing stood in front of it.
    rays_visible : ndarray of shape (I,), int64
        Rays whose first hit is the instance (before dropout).
    ring : ndarray of shape (N,), uint16
        The laser that fired each point (0 for a single-laser scanner).
    time_s : ndarray of shape (N,), float32
        When each point was fired, seconds after the sweep's start.
    """

    points: np.ndarray
    labels: np.ndarray
    instance_ids: np.ndarray
    rays_unoccluded: np.ndarray
    rays_visible: np.ndarray
    ring: np.ndarray | None = None
    time_s: np.ndarray | None = None


def range_samples(max_range_m: float) -> np.ndarray:
    # 0.2 m steps near the sensor, then 1.8 % of the range (1.8 m at 100 m); bisection refines
    near = np.arange(1.0, 11.2, 0.2)
    ratio = 0.018
    far = near[-1] * np.exp(np.arange(1, int(np.log(max_range_m / near[-1]) / ratio) + 2) * ratio)
    return np.concatenate([near, far])


def cast(
    sensor: RotatingLidar,
    terrain: Terrain,
    primitives: Primitives,
    *,
    origin_world: np.ndarray,
    yaw_rad: float,
    rng: np.random.Generator,
) -> Scan:
    """Simulate one turn of the sensor.

    Parameters
    ----------
    sensor : RotatingLidar
    terrain : Terrain
    primitives : Primitives
        Everything above the ground, in the world frame.
    origin_world : ndarray of shape (3,)
        Sensor position in the world frame (m).
    yaw_rad : float
        Heading of the lidar's +x axis in the world frame; the lidar frame is kept level.
    rng : numpy.random.Generator
        Draws the range noise and the dropout.

    Returns
    -------
    Scan
    """
    origin_world = np.asarray(origin_world, np.float64)
    dirs = sensor.directions()
    n_beams, n_cols = sensor.n_beams, sensor.azimuth_steps
    n_rays = len(dirs)
    t_ground = _cast_terrain(sensor, terrain, origin_world, yaw_rad)
    t_prim, p_prim, inst_ids, unoccluded, hit_pairs_inst = _cast_primitives(
        sensor, dirs, primitives, origin_world, yaw_rad
    )
    use_prim = t_prim < t_ground
    t = np.where(use_prim, t_prim, t_ground)
    hit = t <= sensor.max_range_m
    ray = np.flatnonzero(hit)
    t = t[ray]
    from_prim = use_prim[ray]
    d_lidar = dirs[ray]

    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    p_world = origin_world + (
        t[:, None] * np.stack([c * d_lidar[:, 0] - s * d_lidar[:, 1],
                               s * d_lidar[:, 0] + c * d_lidar[:, 1], d_lidar[:, 2]], axis=1)
    )
    labels, refl, cos_inc = shade(terrain, primitives, origin_world, p_world, t, from_prim,
                                  p_prim[ray[from_prim]])
    rays_visible = visible_rays(labels, from_prim, inst_ids)
    del hit_pairs_inst, n_beams, n_cols, n_rays
    points, keep = noisy_returns(sensor, d_lidar, t, refl, cos_inc, rng,
                                 return_p=primitives.hit_return_probability(
                                     from_prim, p_prim[ray[from_prim]]))
    return Scan(
        points=points, labels=labels[keep], instance_ids=inst_ids,
        rays_unoccluded=unoccluded, rays_visible=rays_visible,
        ring=sensor.ray_rings()[ray[keep]],
        time_s=sensor.ray_times_s()[ray[keep]].astype(np.float32),
    )


def shade(
    terrain: Terrain, primitives: Primitives, origin_world: np.ndarray, p_world: np.ndarray,
    t: np.ndarray, from_prim: np.ndarray, pidx: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Label, reflectivity and |cos incidence| of each hit, each of shape (H,).

    ``p_world`` (H, 3) are the hits at slant ranges ``t`` (H,) from ``origin_world``;
    ``from_prim`` (H,) marks primitive hits and ``pidx`` the primitive of each of those.
    """
    labels = np.zeros(len(t), np.uint32)
    refl = np.zeros(len(t))
    cos_inc = np.ones(len(t))
    g = ~from_prim
    if g.any():
        gx, gy = p_world[g, 0], p_world[g, 1]
        labels[g] = terrain.labels(gx, gy)
        refl[g] = terrain.reflectivity(gx, gy, labels[g])
        delta = 0.1
        h0 = terrain.height(gx, gy)
        dzdx = (terrain.height(gx + delta, gy) - h0) / delta
        dzdy = (terrain.height(gx, gy + delta) - h0) / delta
        d_world = (p_world[g] - origin_world) / t[g, None]
        normal = np.stack([-dzdx, -dzdy, np.ones_like(dzdx)], axis=1)
        cos_inc[g] = np.abs(np.einsum("ij,ij->i", normal, d_world)) / np.linalg.norm(normal, axis=1)
    if from_prim.any():
        labels[from_prim] = primitives.label[pidx]
        refl[from_prim] = primitives.reflectivity[pidx]
        cos_inc[from_prim] = primitive_incidence(
            primitives, pidx, p_world[from_prim], (p_world[from_prim] - origin_world)
            / t[from_prim, None],
        )
    return labels, refl, cos_inc


def visible_rays(labels: np.ndarray, from_prim: np.ndarray, inst_ids: np.ndarray) -> np.ndarray:
    """Rays whose first hit is each instance of ``inst_ids`` (before dropout), (I,) int64."""
    vis_inst = (labels[from_prim] >> INSTANCE_SHIFT).astype(np.int64)
    visible = np.bincount(vis_inst, minlength=int(inst_ids.max(initial=0)) + 1)
    rays_visible = visible[inst_ids] if len(inst_ids) else np.zeros(0, np.int64)
    return rays_visible.astype(np.int64)


def noisy_returns(
    sensor, d_sensor: np.ndarray, t: np.ndarray, refl: np.ndarray, cos_inc: np.ndarray,
    rng: np.random.Generator, *, return_p: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Range noise, dropout and intensity of the hits.

    ``sensor`` needs ``max_range_m``, ``dropout`` and ``range_noise_m``; ``d_sensor`` (H, 3)
    are the hit rays' unit directions in the sensor frame. Returns the kept points (N, 4)
    float32 ``[x, y, z, intensity]`` in the sensor frame and the keep mask (H,). A sensor
    with a ``response`` (:class:`~gadet.datasets.synthetic.response.SensorResponse`) uses it
    (:func:`~gadet.datasets.synthetic.response.respond`), with ``return_p`` (H,) the hits'
    return probabilities; otherwise the first model below holds, times ``return_p``.
    """
    response = getattr(sensor, "response", None)
    if response is not None:
        return respond(response, sensor, d_sensor, t, refl, cos_inc, rng, return_p=return_p)
    r_frac = t / sensor.max_range_m
    keep_p = 1.0 - (sensor.dropout + 0.08 * r_frac**2 + 0.25 * (refl < 0.08))
    if return_p is not None:
        keep_p = keep_p * return_p
    keep = rng.random(len(t)) < keep_p
    t_noisy = t + rng.normal(0.0, sensor.range_noise_m, len(t))
    intensity = refl * (0.45 + 0.55 * cos_inc) * (1.0 - 0.25 * r_frac)
    intensity = np.clip(intensity + rng.normal(0.0, 0.01, len(t)), 0.0, 0.99)
    xyz = d_sensor * t_noisy[:, None]
    points = np.concatenate([xyz, intensity[:, None]], axis=1)[keep].astype(np.float32)
    return points, keep


def _cast_terrain(
    sensor: RotatingLidar, terrain: Terrain, origin: np.ndarray, yaw_rad: float
) -> np.ndarray:
    """Slant range of each ray's first ground hit, shape (R,), ``inf`` where none."""
    rho = range_samples(sensor.max_range_m)
    n_j = len(rho)
    az = sensor.azimuths_rad() + yaw_rad
    ca, sa = np.cos(az), np.sin(az)
    x = origin[0] + ca[:, None] * rho[None, :]
    y = origin[1] + sa[:, None] * rho[None, :]
    phi = np.arctan2(terrain.height(x, y) - origin[2], rho[None, :])  # (K, J)
    running = np.maximum.accumulate(phi, axis=1)
    n_cols = len(az)
    offset = 4.0 * np.arange(n_cols)  # rows stay apart: |phi| < pi / 2
    flat = (running + offset[:, None]).ravel()
    el = sensor.elevation_rad
    queries = (el[None, :] + offset[:, None]).ravel()  # (K * B,), ray c * B + b
    j = np.searchsorted(flat, queries, side="left") - np.repeat(np.arange(n_cols) * n_j, len(el))
    t = np.full(len(queries), np.inf)
    ok = j < n_j
    ray = np.flatnonzero(ok)
    j = j[ok]
    col = ray // len(el)
    tan_e = np.tan(el[ray % len(el)])
    lo = np.where(j > 0, rho[np.maximum(j - 1, 0)], 0.3)
    hi = rho[j]
    cx, cy = ca[col], sa[col]

    def f(r):
        return origin[2] + r * tan_e - terrain.height(origin[0] + r * cx, origin[1] + r * cy)

    t[ray] = refine_terrain_hit(f, lo, hi) / np.cos(el[ray % len(el)])
    return t


def refine_terrain_hit(f, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Where each ray meets the terrain within its bracket: five bisections, then the secant.

    Parameters
    ----------
    f : callable
        The ray's height above the terrain at horizontal ranges ``r`` (array -> array): positive
        at ``lo``, at most zero at ``hi``.
    lo, hi : ndarray of shape (K,)
        Horizontal ranges, metres, that bracket each ray's first crossing.

    Returns
    -------
    ndarray of shape (K,)
        The horizontal range of each crossing, metres.
    """
    f_lo, f_hi = f(lo), f(hi)
    for _ in range(5):
        mid = 0.5 * (lo + hi)
        f_mid = f(mid)
        above = f_mid > 0
        lo = np.where(above, mid, lo)
        f_lo = np.where(above, f_mid, f_lo)
        hi = np.where(above, hi, mid)
        f_hi = np.where(above, f_hi, f_mid)
    denom = f_lo - f_hi
    frac = np.where(denom > 1e-9, f_lo / np.where(denom > 1e-9, denom, 1.0), 1.0)
    return lo + np.clip(frac, 0.0, 1.0) * (hi - lo)


def _cast_primitives(
    sensor: RotatingLidar, dirs: np.ndarray, prims: Primitives, origin: np.ndarray,
    yaw_rad: float,
):
    """Nearest primitive hit per ray.

    Returns
    -------
    t : ndarray of shape (R,)
        Slant range to the nearest primitive (``inf`` where none).
    winner : ndarray of shape (R,), int64
        Index of that primitive (-1 where none).
    instance_ids, unoccluded : ndarray of shape (I,)
        Instances met by any ray, and how many rays meet each.
    pair_instance : ndarray
        Instance of every hit pair (for callers that want more statistics).
    """
    n_rays = len(dirs)
    t_best = np.full(n_rays, np.inf)
    winner = np.full(n_rays, -1, np.int64)
    empty = np.zeros(0, np.int64)
    if len(prims) == 0:
        return t_best, winner, empty, empty, empty
    n_beams, n_cols = sensor.n_beams, sensor.azimuth_steps
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rel = prims.center - origin
    centre = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], 1)
    yaw = prims.yaw - yaw_rad
    half = prims.half
    r_xy = np.hypot(half[:, 0], half[:, 1])
    rho_c = np.hypot(centre[:, 0], centre[:, 1])
    near = rho_c - r_xy < sensor.max_range_m
    idx = np.flatnonzero(near)
    if len(idx) == 0:
        return t_best, winner, empty, empty, empty
    centre, yaw, half, r_xy, rho_c = centre[idx], yaw[idx], half[idx], r_xy[idx], rho_c[idx]

    # azimuth sector from the footprint's corners (exact for a convex footprint)
    az_c, rel_az = footprint_azimuths(centre, yaw, half)
    cy_, sy_ = np.cos(yaw), np.sin(yaw)  # into each primitive's frame, below
    inside = rho_c <= r_xy
    step = 2 * np.pi / n_cols
    u_lo = np.ceil((az_c + rel_az.min(1) + np.pi) / step - 0.5).astype(np.int64)
    u_hi = np.floor((az_c + rel_az.max(1) + np.pi) / step - 0.5).astype(np.int64)
    u_lo = np.where(inside, 0, u_lo)
    u_hi = np.where(inside, n_cols - 1, u_hi)
    n_c = np.clip(u_hi - u_lo + 1, 0, n_cols)

    # elevation band, conservative over the footprint's ranges
    rho_min = np.maximum(rho_c - r_xy, 0.05)
    rho_max = rho_c + r_xy
    z_top = centre[:, 2] + half[:, 2]
    z_bot = centre[:, 2] - half[:, 2]
    e_hi = np.arctan2(z_top, np.where(z_top > 0, rho_min, rho_max))
    e_lo = np.arctan2(z_bot, np.where(z_bot < 0, rho_min, rho_max))
    b_lo = np.searchsorted(sensor.elevation_rad, e_lo, side="left")
    b_hi = np.searchsorted(sensor.elevation_rad, e_hi, side="right")
    n_b = np.maximum(b_hi - b_lo, 0)

    # ray x primitive pairs
    n_pairs = n_c * n_b
    total = int(n_pairs.sum())
    if total == 0:
        return t_best, winner, empty, empty, empty
    pp = np.repeat(np.arange(len(idx)), n_pairs)
    local = np.arange(total) - np.repeat(np.cumsum(n_pairs) - n_pairs, n_pairs)
    nb_p = n_b[pp]
    col = (u_lo[pp] + local // nb_p) % n_cols
    beam = b_lo[pp] + local % nb_p
    ray = col * n_beams + beam
    d = dirs[ray]
    cp, sp = cy_[pp], sy_[pp]
    # into the primitive's frame, then scaled to the unit shape
    dl = np.stack([cp * d[:, 0] + sp * d[:, 1], -sp * d[:, 0] + cp * d[:, 1], d[:, 2]], 1)
    oc = -centre
    ol = np.stack([cy_ * oc[:, 0] + sy_ * oc[:, 1], -sy_ * oc[:, 0] + cy_ * oc[:, 1], oc[:, 2]], 1)
    inv_half = 1.0 / half
    ol = (ol * inv_half)[pp]
    dl = dl * inv_half[pp]
    kind = prims.kind[idx][pp]
    t_in, t_out = unit_intervals(ol, dl, kind)
    hit = (t_in <= t_out) & (t_in > 1e-3)
    ray, t_in, pp = ray[hit], t_in[hit], pp[hit]
    np.minimum.at(t_best, ray, t_in)
    win = t_in == t_best[ray]
    winner[ray[win]] = idx[pp[win]]
    inst = (prims.label[idx][pp] >> INSTANCE_SHIFT).astype(np.int64)
    actor = inst > 0
    keys = np.unique(ray[actor] * 65536 + inst[actor])
    pair_inst = keys % 65536
    instance_ids, unoccluded = np.unique(pair_inst, return_counts=True)
    return t_best, winner, instance_ids, unoccluded.astype(np.int64), pair_inst


__all__ = [
    "BOX", "CYLINDER_Y", "CYLINDER_Z", "ELLIPSOID", "INSTANCE_SHIFT", "WEDGE_BACK", "WEDGE_FRONT",
    "Hdl64e", "Primitives", "RotatingLidar", "Scan", "SensorResponse", "cast",
    "footprint_azimuths", "hdl64e", "hdl64e_elevations_rad", "kitti_block_elevations_rad",
    "noisy_returns", "primitive_incidence", "range_samples", "refine_terrain_hit", "shade",
    "unit_intervals", "visible_rays",
]
