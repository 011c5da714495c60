"""Continuous terrain height fields for the synthetic lidar world.

The paper (section 3.1) argues that one ground plane per frame fails on real roads: grades change,
roads are crowned and banked, curbs step up to sidewalks. This module builds ground that has all of
that, as a height field ``z = height(x, y)`` in a world frame (x, y, z in metres, z up), so that the
ray caster in :mod:`gadet.datasets.synthetic.sensor` can march over it.

The world is laid out around one road. A point's road coordinates are ``s = x`` (along the road)
and ``d = y - c(s)`` (across it, positive to the left), where ``c(s)`` is a gentle centreline. The
cross-section, from the centreline outwards on each side::

    travel lane 3.5 m | bike lane 1.5 m | parking lane 2.5 m | curb | sidewalk | verge | far field

- longitudinal profile ``g(s)``: the grade (rise over run) is piecewise linear in ``s`` between
  nodes 35-50 m apart (``hilly``: up to +-10 %), so every crest and dip changes the grade within
  50 m (vertical curves);
- cross-slope: a 2 % crown on the road, plus banking ``beta(s) * d`` (``hilly``: up to +-4 %);
- curbs of 0.10-0.20 m (``flat``: none), with driveway ramps through them every 40-90 m;
- sidewalks rising 2 % away from the road, grass verges with small bumps;
- the far field: embankments (cut or fill slopes over 12 m) and hills, blended in away from the
  road.

``flat`` stays within about 1 cm of the plane ``z = 0``.

Semantic classes follow SemanticKITTI: road 40 (travel and bike lanes), parking 44, sidewalk 48,
other-ground 49 (the driveway ramps), terrain 72 (verges and the far field).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TERRAINS = ("flat", "hilly", "urban")

ROAD, PARKING, SIDEWALK, OTHER_GROUND, TERRAIN = 40, 44, 48, 49, 72
LANE_WIDTH_M = 3.5
BIKE_LANE_WIDTH_M = 1.5
PARKING_WIDTH_M = 2.5
ROAD_EDGE_M = LANE_WIDTH_M + BIKE_LANE_WIDTH_M + PARKING_WIDTH_M
RAMP_WIDTH_M = 1.0  # across the road: the ramp climbs the curb over this distance
_PROFILE_STEP_M = 0.5
_EMBANKMENT_RUN_M = 12.0  # cut and fill slopes end this far beyond the verge


@dataclass(frozen=True)
class Terrain:
    """A height field with per-point ground classes, in the world frame.

    Parameters
    ----------
    kind : str
        ``flat``, ``hilly`` or ``urban``.
    s_grid : ndarray of shape (S,)
        Stations along the road (m) at which the profiles below are sampled.
    elevation : ndarray of shape (S,)
        Road centreline height ``g(s)`` (m).
    centre : ndarray of shape (S,)
        Lateral offset of the centreline ``c(s)`` (m).
    heading : ndarray of shape (S,)
        Road direction ``atan(c'(s))`` (rad).
    banking : ndarray of shape (S,)
        Cross-slope ``beta(s)`` added as ``beta * d`` (rise over run).
    crown : float
        Road crown: the road falls ``crown * |d|`` towards the curbs.
    curb_height : ndarray of shape (2,)
        Curb heights (m), right side (d < 0) then left side.
    sidewalk_width : ndarray of shape (2,)
        Sidewalk widths (m), right then left.
    verge_width : ndarray of shape (2,)
        Grass verge widths (m) beyond the sidewalks.
    embankment : ndarray of shape (2,)
        Slope of the far field beyond the verge, right then left.
    ramps : ndarray of shape (R, 3)
        Driveway ramps ``[s_start, s_end, side]`` (side -1 right, +1 left).
    hills : ndarray of shape (H, 4)
        Far-field undulations ``[amplitude_m, kx, ky, phase]``.
    bump_amplitude_m : float
        Amplitude of the verge bumps.
    bump_phase : ndarray of shape (4,)
        Phases of the verge bumps.
    sidewalk_slope : float
        Cross-slope of the sidewalks, rising away from the road.
    """

    kind: str
    s_grid: np.ndarray
    elevation: np.ndarray
    centre: np.ndarray
    heading: np.ndarray
    banking: np.ndarray
    crown: float
    curb_height: np.ndarray
    sidewalk_width: np.ndarray
    verge_width: np.ndarray
    embankment: np.ndarray
    ramps: np.ndarray
    hills: np.ndarray
    bump_amplitude_m: float
    bump_phase: np.ndarray
    sidewalk_slope: float = 0.02

    # -- road coordinates --------------------------------------------------------------------
    def road_coordinates(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(s, d)`` of world points: station along the road and offset to its left (m)."""
        return x, y - np.interp(x, self.s_grid, self.centre)

    def world_xy(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World ``(x, y)`` of road coordinates ``(s, d)``."""
        s = np.asarray(s, np.float64)
        return s, np.interp(s, self.s_grid, self.centre) + d

    def heading_at(self, s: np.ndarray) -> np.ndarray:
        """Road direction at station ``s`` (rad, CCW from +x)."""
        return np.interp(s, self.s_grid, self.heading)

    def outer_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """``|d|`` where each side's sidewalk ends and where its verge ends, shape (2,) each."""
        sidewalk_end = ROAD_EDGE_M + self.sidewalk_width
        return sidewalk_end, sidewalk_end + self.verge_width

    def lowest_under(self, s: float, d: float, ds: float, dd: float) -> float:
        """The lowest ground height (m) under a ``2 ds x 2 dd`` footprint centred at road
        coordinates ``(s, d)``, sampled on a 5 x 5 lattice: where clutter stands so that it
        never floats."""
        ss, dd_ = np.meshgrid(s + np.linspace(-ds, ds, 5), d + np.linspace(-dd, dd, 5))
        x, y = self.world_xy(ss, dd_)
        return float(self.height(x, y).min())

    # -- the field ---------------------------------------------------------------------------
    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height (m) at world points.

        Parameters
        ----------
        x, y : ndarray of shape (...)
            World coordinates (m).

        Returns
        -------
        ndarray of shape (...), float64
        """
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        s, d = self.road_coordinates(x, y)
        ad = np.abs(d)
        left = d > 0
        curb = np.where(left, self.curb_height[1], self.curb_height[0])
        walk = np.where(left, self.sidewalk_width[1], self.sidewalk_width[0])
        verge = np.where(left, self.verge_width[1], self.verge_width[0])
        bank = np.interp(s, self.s_grid, self.banking)
        z = np.interp(s, self.s_grid, self.elevation) + bank * d
        z -= self.crown * np.minimum(ad, ROAD_EDGE_M)
        beyond = ad - ROAD_EDGE_M
        step = (beyond >= 0).astype(np.float64)
        if len(self.ramps):
            ramp = self._ramp_mask(s, d)
            step = np.where(ramp, np.clip(beyond / RAMP_WIDTH_M, 0.0, 1.0), step)
        z += curb * step
        z += self.sidewalk_slope * np.clip(beyond, 0.0, None) * (beyond < walk)
        z += self.sidewalk_slope * walk * (beyond >= walk)
        off_walk = np.clip(beyond - walk, 0.0, None)
        if self.bump_amplitude_m > 0:
            p = self.bump_phase
            bumps = np.sin(x * 4.1 + p[0]) * np.sin(y * 3.3 + p[1])
            bumps += 0.5 * np.sin(x * 1.7 + y * 1.1 + p[2]) * np.sin(x * 0.9 - y * 2.3 + p[3])
            z += self.bump_amplitude_m * bumps * np.clip(off_walk / 0.5, 0.0, 1.0)
        far = np.clip(off_walk - verge, 0.0, None)
        embank = np.where(left, self.embankment[1], self.embankment[0])
        z += embank * np.minimum(far, _EMBANKMENT_RUN_M)
        if len(self.hills):
            blend = _smoothstep(far / 15.0)
            wave = np.zeros_like(z)
            for amplitude, kx, ky, phase in self.hills:
                wave += amplitude * np.sin(kx * x + ky * y + phase)
            z += blend * wave
        return z

    def _ramp_mask(self, s: np.ndarray, d: np.ndarray) -> np.ndarray:
        mask = np.zeros(s.shape, bool)
        for side in (-1.0, 1.0):
            ramps = self.ramps[self.ramps[:, 2] == side]
            if len(ramps) == 0:
                continue
            ramps = ramps[np.argsort(ramps[:, 0])]
            k = np.searchsorted(ramps[:, 0], s, side="right") - 1
            inside = (k >= 0) & (s <= ramps[np.clip(k, 0, None), 1])
            mask |= inside & ((d > 0) == (side > 0))
        return mask

    def labels(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """SemanticKITTI ground class at world points, shape like ``x``, uint32."""
        s, d = self.road_coordinates(np.asarray(x, np.float64), np.asarray(y, np.float64))
        ad = np.abs(d)
        walk = np.where(d > 0, self.sidewalk_width[1], self.sidewalk_width[0])
        out = np.full(ad.shape, TERRAIN, np.uint32)
        out[ad < ROAD_EDGE_M + walk] = SIDEWALK
        if len(self.ramps):
            out[self._ramp_mask(s, d) & (ad >= ROAD_EDGE_M) & (ad < ROAD_EDGE_M + RAMP_WIDTH_M)] = (
                OTHER_GROUND
            )
        out[ad < ROAD_EDGE_M] = PARKING
        out[ad < LANE_WIDTH_M + BIKE_LANE_WIDTH_M] = ROAD
        return out

    def reflectivity(self, x: np.ndarray, y: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """Lidar reflectivity in [0, 1] of the ground: asphalt, paint, concrete, grass."""
        s, d = self.road_coordinates(np.asarray(x, np.float64), np.asarray(y, np.float64))
        refl = np.choose(
            np.searchsorted(np.array([ROAD, PARKING, SIDEWALK, OTHER_GROUND, TERRAIN]), labels),
            [0.45, 0.47, 0.55, 0.5, 0.5],
            mode="clip",
        )
        # dashed centre line and solid lane edges: retro-reflective paint
        paint = (np.abs(d) < 0.08) & (np.mod(s, 9.0) < 3.0)
        paint |= np.abs(np.abs(d) - LANE_WIDTH_M) < 0.08
        return np.where(paint, 0.95, refl)

    def max_height_under(self, footprint_xy: np.ndarray) -> np.ndarray:
        """Highest ground under each footprint, sampled on the given points.

        Parameters
        ----------
        footprint_xy : ndarray of shape (M, P, 2)
            ``P`` world sample points per footprint.

        Returns
        -------
        ndarray of shape (M,)
        """
        return self.height(footprint_xy[..., 0], footprint_xy[..., 1]).max(axis=-1)

    def min_height_under(self, footprint_xy: np.ndarray) -> np.ndarray:
        """Lowest ground under each footprint, shape (M,)."""
        return self.height(footprint_xy[..., 0], footprint_xy[..., 1]).min(axis=-1)


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def make_terrain(kind: str, *, s_min_m: float, s_max_m: float, rng: np.random.Generator) -> Terrain:
    """Draw a terrain of one kind along stations ``[s_min_m, s_max_m]``.

    Parameters
    ----------
    kind : {"flat", "hilly", "urban"}
    s_min_m, s_max_m : float
        The stretch of road the profiles cover (m); beyond it they stay constant.
    rng : numpy.random.Generator

    Returns
    -------
    Terrain
    """
    if kind not in TERRAINS:
        raise ValueError(f"terrain must be one of {TERRAINS}, got {kind!r}")
    s = np.arange(s_min_m, s_max_m + _PROFILE_STEP_M, _PROFILE_STEP_M)
    n = len(s)
    if kind == "flat":
        grade_nodes, grade_max, bank_max = (200.0, 200.0), 0.0, 0.0
        curve_amp, crown, curbs, bump = 0.0, 0.0, np.zeros(2), 0.006
        embank, hills = np.zeros(2), np.zeros((0, 4))
    elif kind == "urban":
        grade_nodes, grade_max, bank_max = (60.0, 100.0), 0.03, 0.0
        curve_amp, crown, curbs, bump = 2.0, 0.02, rng.uniform(0.10, 0.20, 2), 0.02
        embank = rng.uniform(-0.03, 0.03, 2)
        hills = _draw_hills(rng, 2, 0.1, 0.3)
    else:  # hilly
        grade_nodes, grade_max, bank_max = (35.0, 50.0), 0.10, 0.04
        curve_amp, crown, curbs, bump = 8.0, 0.02, rng.uniform(0.10, 0.20, 2), 0.05
        embank = rng.uniform(-0.15, 0.15, 2)
        hills = _draw_hills(rng, 3, 0.5, 1.5)
    grade = _piecewise_linear(s, grade_nodes, grade_max, rng, alternate=kind == "hilly")
    elevation = np.concatenate([[0.0], np.cumsum(0.5 * (grade[1:] + grade[:-1]) * np.diff(s))])
    elevation -= np.interp(0.0, s, elevation)  # the drive starts at height 0
    banking = _piecewise_linear(s, (40.0, 80.0), bank_max, rng, alternate=False)
    if curve_amp > 0:
        wavelength = rng.uniform(180.0, 320.0)
        phase = rng.uniform(0, 2 * np.pi)
        centre = curve_amp * (np.sin(2 * np.pi * s / wavelength + phase) - np.sin(phase))
    else:
        centre = np.zeros(n)
    heading = np.arctan(np.gradient(centre, s))
    walks = rng.uniform(2.2, 3.5, 2) if kind != "urban" else rng.uniform(3.0, 4.5, 2)
    verges = rng.uniform(1.5, 4.0, 2) if kind != "urban" else rng.uniform(0.5, 1.5, 2)
    ramps = _draw_ramps(s_min_m, s_max_m, rng) if kind != "flat" else np.zeros((0, 3))
    return Terrain(
        kind=kind, s_grid=s, elevation=elevation, centre=centre, heading=heading,
        banking=banking, crown=crown, curb_height=curbs, sidewalk_width=walks,
        verge_width=verges, embankment=embank, ramps=ramps, hills=hills,
        bump_amplitude_m=bump, bump_phase=rng.uniform(0, 2 * np.pi, 4),
        sidewalk_slope=0.0 if kind == "flat" else 0.02,
    )


def _piecewise_linear(
    s: np.ndarray, spacing: tuple[float, float], magnitude: float, rng: np.random.Generator,
    *, alternate: bool,
) -> np.ndarray:
    """A profile linear between random nodes; ``alternate`` flips the sign node to node."""
    if magnitude == 0:
        return np.zeros_like(s)
    nodes = [s[0] - spacing[1]]
    while nodes[-1] < s[-1] + spacing[1]:
        nodes.append(nodes[-1] + rng.uniform(*spacing))
    values = rng.uniform(0.4 * magnitude, magnitude, len(nodes))
    if alternate:  # crests and dips: the grade flips sign at most nodes
        values *= np.cumprod(np.where(rng.random(len(nodes)) < 0.65, -1.0, 1.0))
    else:
        values *= rng.choice([-1.0, 1.0], len(nodes))
    return np.interp(s, np.asarray(nodes), values)


def _draw_hills(rng: np.random.Generator, count: int, amp_lo: float, amp_hi: float) -> np.ndarray:
    wavelength = rng.uniform(40.0, 120.0, count)
    direction = rng.uniform(0, 2 * np.pi, count)
    k = 2 * np.pi / wavelength
    return np.stack(
        [rng.uniform(amp_lo, amp_hi, count), k * np.cos(direction), k * np.sin(direction),
         rng.uniform(0, 2 * np.pi, count)], axis=1,
    )


def _draw_ramps(s_min: float, s_max: float, rng: np.random.Generator) -> np.ndarray:
    ramps = []
    for side in (-1.0, 1.0):
        station = s_min + rng.uniform(0, 60)
        while station < s_max:
            ramps.append((station, station + rng.uniform(3.0, 5.0), side))
            station += rng.uniform(40.0, 90.0)
    return np.asarray(ramps, np.float64).reshape(-1, 3)
