"""Objects and clutter of the synthetic world, as unions of labelled primitives.

Objects (KITTI classes Car, Van, Truck, Pedestrian, Cyclist) are composite shapes, never one box:
a car is a body on four wheels set into it plus a narrower cabin; a truck a cab, a cargo box, a
chassis and six wheels; a pedestrian legs, torso, arms and a head; a cyclist a rider on a bike.
Their sizes follow KITTI's label statistics (Car about 3.9 x 1.6 x 1.53 m). Each shape is built
in its own frame (x along the heading, z up from the bottom) and its label box is the tight box
around the union of its primitives, grown by 5 cm on the sides and the top for the range noise.

Placement keeps the boxes pure (of the points inside a labelled box, those of other things stay
out): objects never overlap each other or the clutter, because each moves in its own strip of the
cross-section at one speed per strip (travel lanes, bike lanes, sidewalk strips), and parked cars
fill the parking lanes. An object's shape is kept level and stands on the highest ground under its
footprint (plus 3 cm), so on a grade or a banked road the ground never rises into its box; on the
steepest grades the downhill wheels float a little above the road (``max_height_under``).

Clutter: buildings and walls (SemanticKITTI building 50), fences (51), poles (80) with traffic
signs (81), trees (trunk 71 and crown 70) and bushes (70). Clutter is sunk into the ground so that
it never floats.

A world style (:mod:`gadet.datasets.synthetic.style`) swaps the vehicles for the detailed ones of
:mod:`gadet.datasets.synthetic.kitti_shapes`, draws every size from KITTI's labels, and adds
junctions with crossing traffic (:mod:`gadet.datasets.synthetic.traffic`); with
``roadside_clutter`` also the hard negatives of :mod:`gadet.datasets.synthetic.roadside`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from gadet.datasets.synthetic.kitti_gaps import kitti_gap_table
from gadet.datasets.synthetic.kitti_shapes import kitti_vehicle
from gadet.datasets.synthetic.kitti_sizes import kitti_size_table
from gadet.datasets.synthetic.roadside import kerb_walls, roadside_clutter
from gadet.datasets.synthetic.sensor import (
    BOX,
    CYLINDER_Y,
    CYLINDER_Z,
    ELLIPSOID,
    INSTANCE_SHIFT,
    Primitives,
)
from gadet.datasets.synthetic.shape import Shape, make_shape
from gadet.datasets.synthetic.style import WorldStyle
from gadet.datasets.synthetic.terrain import (
    BIKE_LANE_WIDTH_M,
    LANE_WIDTH_M,
    ROAD_EDGE_M,
    Terrain,
)
from gadet.datasets.synthetic.traffic import (
    JUNCTION_CLEAR_M,
    add_crossing_traffic,
    junction_stations,
    near_junction,
)

CLASSES = ("Car", "Van", "Truck", "Pedestrian", "Cyclist")
SEMANTIC = {"Car": 10, "Van": 20, "Truck": 18, "Pedestrian": 30, "Cyclist": 31}
BICYCLE = 11
BUILDING, FENCE, POLE, SIGN, TRUNK, VEGETATION = 50, 51, 80, 81, 71, 70
GROUND_CLEARANCE_M = 0.03
# label boxes reach this far beyond the shape on the sides and the top, so that the points of
# its faces, scattered by 2 cm of range noise, stay inside (KITTI's annotated boxes are loose too)
BOX_MARGIN_M = 0.05
EGO_LANE_D_M = -LANE_WIDTH_M / 2
# the narrowest sidewalks with a walking strip (0.6 m from the kerb: a pedestrian's box fits),
# and with poles and tree pits on a furniture line 0.35 m from their back (a crown fits above)
MIN_WALKING_STRIP_M = 1.0
MIN_FURNITURE_WALK_M = 1.5


def _shape(parts: list[tuple[int, tuple, tuple, float, int]]) -> Shape:
    return make_shape(parts)


def car_shape(l: float, w: float, h: float, *, paint: float, van: bool = False) -> Shape:
    """Body, cabin and four wheels set into the body; the union spans ``l x w x h``."""
    sem = SEMANTIC["Van" if van else "Car"]
    r = float(np.clip(0.2 * h, 0.29, 0.38))
    tyre = 0.11
    axle = 0.31 * l
    y_w = w / 2 - tyre - 0.02
    z0, z1 = (0.16 * h, 0.55 * h) if van else (0.18 * h, 0.6 * h)
    cab_x0, cab_x1 = (-0.5 * l, 0.3 * l) if van else (-0.33 * l, 0.17 * l)
    cab_w = 0.47 * w if van else 0.44 * w
    parts = [
        (BOX, (0, 0, (z0 + z1) / 2), (l / 2, w / 2, (z1 - z0) / 2), paint, sem),
        (BOX, ((cab_x0 + cab_x1) / 2, 0, (z1 + h) / 2),
         ((cab_x1 - cab_x0) / 2, cab_w, (h - z1) / 2), 0.12, sem),
    ]
    for x in (-axle, axle):
        for y in (-y_w, y_w):
            parts.append((CYLINDER_Y, (x, y, r), (r, tyre, r), 0.05, sem))
    return _shape(parts)


def truck_shape(l: float, w: float, h: float, *, paint: float) -> Shape:
    """Cab, cargo box, chassis and six wheels."""
    sem = SEMANTIC["Truck"]
    r = 0.5
    tyre = 0.15
    y_w = w / 2 - tyre - 0.02
    parts = [
        (BOX, (0.41 * l, 0, 0.5 * h * (0.15 + 0.8)), (0.09 * l, 0.48 * w, 0.5 * h * (0.8 - 0.15)),
         paint, sem),
        (BOX, (-0.1 * l, 0, 0.5 * h * (0.3 + 1.0)), (0.4 * l, w / 2, 0.5 * h * 0.7), 0.4, sem),
        (BOX, (0, 0, 0.5 * h * (0.14 + 0.3)), (0.5 * l, 0.35 * w, 0.5 * h * 0.16), 0.2, sem),
    ]
    for x in (0.38 * l, -0.15 * l, -0.34 * l):
        for y in (-y_w, y_w):
            parts.append((CYLINDER_Y, (x, y, r), (r, tyre, r), 0.05, sem))
    return _shape(parts)


def pedestrian_shape(h: float, *, stride: float, cloth: float) -> Shape:
    """Two legs, torso, two arms and a head, walking with feet ``stride`` apart (m)."""
    sem = SEMANTIC["Pedestrian"]
    leg_h = 0.48 * h
    torso_h = 0.34 * h
    head = 0.115
    parts = [
        (CYLINDER_Z, (stride / 2, 0.1, leg_h / 2), (0.075, 0.075, leg_h / 2), cloth, sem),
        (CYLINDER_Z, (-stride / 2, -0.1, leg_h / 2), (0.075, 0.075, leg_h / 2), cloth, sem),
        (BOX, (0, 0, leg_h + torso_h / 2), (0.12, 0.19, torso_h / 2), cloth * 0.8, sem),
        (CYLINDER_Z, (-stride / 3, 0.24, leg_h + 0.45 * torso_h), (0.045, 0.045, 0.42 * torso_h),
         cloth, sem),
        (CYLINDER_Z, (stride / 3, -0.24, leg_h + 0.45 * torso_h), (0.045, 0.045, 0.42 * torso_h),
         cloth, sem),
        (ELLIPSOID, (0.02, 0, h - head), (0.1, 0.09, head), 0.35, sem),
    ]
    return _shape(parts)


def cyclist_shape(h: float, *, cloth: float) -> Shape:
    """A rider (bicyclist 31) on a bike (bicycle 11): two wheels, frame, handlebar."""
    rider = SEMANTIC["Cyclist"]
    r = 0.34
    head = 0.11
    parts = [
        (CYLINDER_Y, (0.53, 0, r), (r, 0.025, r), 0.3, BICYCLE),
        (CYLINDER_Y, (-0.53, 0, r), (r, 0.025, r), 0.3, BICYCLE),
        (BOX, (0.0, 0, 0.58), (0.45, 0.03, 0.2), 0.5, BICYCLE),
        (BOX, (0.42, 0, 0.98), (0.04, 0.3, 0.03), 0.5, BICYCLE),
        (BOX, (0.02, 0.12, 0.62), (0.08, 0.06, 0.3), cloth, rider),
        (BOX, (0.02, -0.12, 0.62), (0.08, 0.06, 0.3), cloth, rider),
        (ELLIPSOID, (0.0, 0, 0.5 * (0.92 + h - 2 * head)), (0.2, 0.18, 0.5 * (h - 2 * head - 0.92)),
         cloth, rider),
        (BOX, (0.27, 0.2, 1.1), (0.16, 0.04, 0.04), cloth, rider),
        (BOX, (0.27, -0.2, 1.1), (0.16, 0.04, 0.04), cloth, rider),
        (ELLIPSOID, (0.12, 0, h - head), (0.1, 0.09, head), 0.35, rider),
    ]
    return _shape(parts)


@dataclass(frozen=True)
class Actor:
    """One labelled object and its motion along the road.

    Parameters
    ----------
    track_id : int
        Instance id, ``1..65535``.
    name : str
        KITTI class.
    shape : Shape
    s0_m, d_m : float
        Road coordinates at time 0 (m).
    speed_mps : float
        Signed speed along ``+s``.
    facing : float
        ``+1`` heading along ``+s``, ``-1`` against it.
    crossing : bool
        The actor crosses the road instead: it moves along ``+d`` at ``speed_mps`` (signed),
        heading to the left of the road (``facing`` ``+1``) or to its right (``-1``).
    """

    track_id: int
    name: str
    shape: Shape
    s0_m: float
    d_m: float
    speed_mps: float
    facing: float
    crossing: bool = False


@dataclass(frozen=True)
class World:
    """Everything of one drive: terrain, static clutter, actors and the ego's motion."""

    terrain: Terrain
    static: Primitives
    actors: tuple[Actor, ...]
    ego_speed_mps: float
    ego_d_m: float = EGO_LANE_D_M


def actor_poses(world: World, time_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Label boxes and poses of every actor at ``time_s``.

    Returns
    -------
    boxes_world : ndarray of shape (A, 7)
        ``[x, y, z, l, w, h, yaw]`` label boxes in the world frame: the shape's tight box grown
        by ``BOX_MARGIN_M`` on the sides and the top, its bottom on the shape's bottom.
    frames : ndarray of shape (A, 4)
        Object frames ``[x, y, z_bottom, yaw]`` (the shape's origin and heading).
    """
    terrain = world.terrain
    n = len(world.actors)
    if n == 0:
        return np.zeros((0, 7)), np.zeros((0, 4))
    s = np.array([a.s0_m if a.crossing else a.s0_m + a.speed_mps * time_s
                  for a in world.actors])
    d = np.array([a.d_m + a.speed_mps * time_s if a.crossing else a.d_m for a in world.actors])
    facing = np.array([a.facing for a in world.actors])
    crossing = np.array([a.crossing for a in world.actors])
    x, y = terrain.world_xy(s, d)
    yaw = terrain.heading_at(s) + np.where(
        crossing, facing * np.pi / 2, np.where(facing > 0, 0.0, np.pi))
    lo = np.stack([a.shape.bounds()[0] for a in world.actors])
    hi = np.stack([a.shape.bounds()[1] for a in world.actors])
    # ground under the footprint, sampled densely enough that curbs and ramps are caught
    u = np.linspace(0.0, 1.0, 9)
    v = np.linspace(0.0, 1.0, 5)
    pad = 2 * BOX_MARGIN_M
    gx = lo[:, 0, None] - pad + (hi[:, 0] - lo[:, 0] + 2 * pad)[:, None] * u[None, :]
    gy = lo[:, 1, None] - pad + (hi[:, 1] - lo[:, 1] + 2 * pad)[:, None] * v[None, :]
    fx = np.repeat(gx, len(v), axis=1)
    fy = np.tile(gy, (1, len(u)))
    c, sn = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    wx = x[:, None] + c * fx - sn * fy
    wy = y[:, None] + sn * fx + c * fy
    z_bottom = terrain.max_height_under(np.stack([wx, wy], -1)) + GROUND_CLEARANCE_M
    centre_local = 0.5 * (lo + hi)
    cx = x + np.cos(yaw) * centre_local[:, 0] - np.sin(yaw) * centre_local[:, 1]
    cy = y + np.sin(yaw) * centre_local[:, 0] + np.cos(yaw) * centre_local[:, 1]
    dims = hi - lo + BOX_MARGIN_M * np.array([2.0, 2.0, 1.0])  # the bottom stays put
    boxes = np.stack(
        [cx, cy, z_bottom + lo[:, 2] + dims[:, 2] / 2, dims[:, 0], dims[:, 1], dims[:, 2], yaw],
        axis=1,
    )
    return boxes, np.stack([x, y, z_bottom, yaw], axis=1)


def actor_primitives(world: World, frames: np.ndarray) -> Primitives:
    """The actors' primitives in the world frame, given their frames from :func:`actor_poses`."""
    parts = []
    for actor, (x, y, z, yaw) in zip(world.actors, frames, strict=True):
        sh = actor.shape
        c, s = np.cos(yaw), np.sin(yaw)
        centre = np.stack(
            [x + c * sh.center[:, 0] - s * sh.center[:, 1],
             y + s * sh.center[:, 0] + c * sh.center[:, 1], z + sh.center[:, 2]], axis=1,
        )
        parts.append(
            Primitives(
                kind=sh.kind, center=centre, half=sh.half, yaw=np.full(len(sh.kind), yaw),
                reflectivity=sh.reflectivity,
                label=sh.semantic | np.uint32(actor.track_id << INSTANCE_SHIFT),
                return_probability=sh.return_probability,
            )
        )
    return Primitives.concatenate(parts)


# ------------------------------------------------------------------------------------ sizes

def _draw_size(name: str, rng: np.random.Generator) -> tuple[float, float, float]:
    if name == "Car":
        return (float(np.clip(rng.normal(3.9, 0.3), 3.3, 4.8)),
                float(np.clip(rng.normal(1.62, 0.08), 1.45, 1.85)),
                float(np.clip(rng.normal(1.53, 0.1), 1.35, 1.8)))
    if name == "Van":
        return (float(np.clip(rng.normal(5.0, 0.35), 4.3, 5.9)),
                float(np.clip(rng.normal(1.9, 0.08), 1.75, 2.05)),
                float(np.clip(rng.normal(2.2, 0.15), 1.9, 2.6)))
    return (float(np.clip(rng.normal(9.0, 1.5), 6.5, 13.0)),
            float(np.clip(rng.normal(2.5, 0.08), 2.3, 2.6)),
            float(np.clip(rng.normal(3.2, 0.25), 2.7, 3.7)))


def _vehicle(name: str, rng: np.random.Generator, style=None, *,
             max_length_m: float = np.inf) -> Shape:
    if style is not None:
        return kitti_vehicle(name, kitti_size_table(), rng, semantic=SEMANTIC[name],
                             margin_m=BOX_MARGIN_M, max_length_m=max_length_m)
    l, w, h = _draw_size(name, rng)
    paint = float(rng.uniform(0.25, 0.75))
    if name == "Truck":
        return truck_shape(l, w, h, paint=paint)
    return car_shape(l, w, h, paint=paint, van=name == "Van")


def _fill_strip(
    s_lo: float, s_hi: float, rng: np.random.Generator, *, gap: tuple[float, float],
    occupancy: float, length: float, keep_clear: tuple[float, float] | None = None,
) -> list[float]:
    """Centres along a strip, each slot ``length`` long, with random gaps between them."""
    centres = []
    s = s_lo + rng.uniform(0, gap[1])
    while s + length < s_hi:
        c = s + length / 2
        clear = keep_clear is None or not (
            keep_clear[0] - length / 2 < c < keep_clear[1] + length / 2
        )
        if rng.random() < occupancy and clear:
            centres.append(c)
        s += length + rng.uniform(*gap)
    return centres


PARKING_SLOT_M = 5.9


def _parked(rng: np.random.Generator, style: WorldStyle | None) -> tuple[str, Shape]:
    name = "Van" if rng.random() < 0.15 else "Car"
    return name, _vehicle(name, rng, style, max_length_m=6.4)


def _slot_row(s_lo, s_hi, rng, style, *, occupancy: float) -> Iterator[tuple[str, Shape, float]]:
    """A parking row of 5.9 m slots 0.6 to 5 m apart: ``(class, shape, centre station)``.

    A generator: each vehicle is drawn when the caller asks for it, after the caller's draws
    for the one before (the first world's draw order)."""
    for c in _fill_strip(s_lo, s_hi, rng, gap=(0.6, 5.0), occupancy=occupancy,
                         length=PARKING_SLOT_M):
        yield (*_parked(rng, style), c)


def _kitti_row(s_lo, s_hi, rng, style, *, occupancy: float) -> Iterator[tuple[str, Shape, float]]:
    """A parking row bumper to bumper, KITTI's gaps between neighbours
    (:func:`~gadet.datasets.synthetic.kitti_gaps.kitti_gap_table`); a place is taken with
    probability ``occupancy``, an empty one is a slot of :data:`PARKING_SLOT_M`."""
    gaps = kitti_gap_table()
    s = s_lo + rng.uniform(0.0, PARKING_SLOT_M)
    while s < s_hi:
        if rng.random() >= occupancy:
            s += PARKING_SLOT_M
            continue
        name, shape = _parked(rng, style)
        lo, hi = shape.bounds()
        length = float(hi[0] - lo[0])
        if s + length > s_hi:
            return
        yield name, shape, s + length / 2
        s += length + gaps.draw(rng)


# ------------------------------------------------------------------------------------ world

def make_world(
    terrain: Terrain, *, duration_s: float, rng: np.random.Generator, density: float = 1.0,
    style: WorldStyle | None = None, kerb_sides: np.ndarray | None = None,
) -> World:
    """Populate a terrain with actors and clutter for a drive of ``duration_s`` seconds.

    Parameters
    ----------
    terrain : Terrain
    duration_s : float
        How long the drive lasts; actors are placed so that the sensor sees the road around it
        for the whole drive.
    rng : numpy.random.Generator
    density : float
        Scales how many actors are placed.
    style : WorldStyle, optional
        ``None``: the first world. A style (:mod:`gadet.datasets.synthetic.style`) shapes and
        sizes the objects after KITTI and, with ``style.crossing``, adds junctions where
        vehicles cross the road (parked cars and clutter keep the junctions clear).
    kerb_sides : ndarray of shape (2,), bool, optional
        The kerb-wall sides (right, left) of a terrain narrowed by
        :func:`~gadet.datasets.synthetic.roadside.narrow_kerb_sidewalks`. Their facades, walls,
        fences and hedges are drawn last, so the world without them is the same draw for draw.

    A sidewalk narrower than :data:`MIN_WALKING_STRIP_M` has no walking strip, and one narrower
    than :data:`MIN_FURNITURE_WALK_M` no pole or tree pit (their draws are made all the same).
    The terrains of :func:`~gadet.datasets.synthetic.terrain.make_terrain` have none so narrow
    (2.2 m or more).

    Returns
    -------
    World
    """
    ego_speed = float(rng.uniform(6.0, 12.0))
    travel = ego_speed * duration_s
    s_lo, s_hi = -135.0, travel + 135.0
    actors: list[Actor] = []
    junctions = (junction_stations(s_lo, s_hi, rng) if style is not None and style.crossing
                 else np.zeros(0))

    def add(name: str, shape: Shape, s0: float, d: float, speed: float, facing: float) -> None:
        lo, hi = shape.bounds()
        # centre the footprint on the slot: the shape origin sits at the footprint centre
        s_fix = -(lo[0] + hi[0]) / 2 * facing
        actors.append(Actor(len(actors) + 1, name, shape, s0 + s_fix, d, speed, facing))

    # travel lanes: one speed per lane, so the vehicles in it never meet
    oncoming = float(rng.uniform(7.0, 14.0))
    lanes = (
        (EGO_LANE_D_M, ego_speed, 1.0, (-8.0, 8.0), 0.0),
        (-EGO_LANE_D_M, -oncoming, -1.0, None, oncoming * duration_s),
    )
    for d, speed, facing, clear, extra in lanes:
        slot = 13.5
        for c in _fill_strip(s_lo, s_hi + extra, rng, gap=(4.0, 25.0), occupancy=0.5 * density,
                             length=slot, keep_clear=clear):
            name = rng.choice(["Car", "Car", "Car", "Car", "Car", "Car", "Van", "Van", "Truck"])
            add(str(name), _vehicle(str(name), rng, style, max_length_m=slot - 0.5), c, d,
                speed, facing)
    # parking lanes
    for side in (-1.0, 1.0):
        row = (_kitti_row(s_lo, s_hi, rng, style, occupancy=0.55 * density)
               if style is not None and style.kitti_parking
               else _slot_row(s_lo, s_hi, rng, style, occupancy=0.55 * density))
        for name, shape, c in row:
            if near_junction(c, junctions, JUNCTION_CLEAR_M):
                continue
            w = shape.bounds()[1][1] - shape.bounds()[0][1]
            d = side * (ROAD_EDGE_M - 0.25 - w / 2)
            add(name, shape, c, d, 0.0, -side if rng.random() < 0.85 else side)
    # bike lanes: cyclists with the traffic on their side
    for side in (-1.0, 1.0):
        speed = float(rng.uniform(3.5, 6.5))
        extra = speed * duration_s
        for c in _fill_strip(s_lo - extra, s_hi + extra, rng, gap=(4.0, 60.0),
                             occupancy=0.25 * density, length=2.0):
            h = (float(rng.normal(1.72, 0.06)) if style is None
                 else kitti_size_table().draw("Cyclist", rng)[2] - BOX_MARGIN_M)
            add("Cyclist", cyclist_shape(h, cloth=float(rng.uniform(0.2, 0.6))),
                c, side * (LANE_WIDTH_M + BIKE_LANE_WIDTH_M / 2), -side * speed, -side)
    # sidewalk strips: pedestrians, one walking speed and direction per strip
    walk_end, _ = terrain.outer_edges()
    for k, side in enumerate((-1.0, 1.0)):
        width = walk_end[k] - ROAD_EDGE_M
        strips = [ROAD_EDGE_M + 0.6]
        if width >= 2.8:
            strips.append(walk_end[k] - 1.0)
        walkable = width >= MIN_WALKING_STRIP_M
        for ad in strips:
            speed = float(rng.choice([0.0, rng.uniform(1.0, 1.6)])) * rng.choice([-1.0, 1.0])
            extra = abs(speed) * duration_s
            for c in _fill_strip(s_lo - extra, s_hi + extra, rng, gap=(1.0, 30.0),
                                 occupancy=0.3 * density, length=1.0):
                facing = float(np.sign(speed)) if speed != 0 else float(rng.choice([-1.0, 1.0]))
                h = (float(np.clip(rng.normal(1.74, 0.09), 1.5, 1.95)) if style is None
                     else float(np.clip(kitti_size_table().draw("Pedestrian", rng)[2]
                                        - BOX_MARGIN_M, 1.0, 2.1)))
                shape = pedestrian_shape(h,
                                         stride=float(rng.uniform(0.05, 0.55) if speed else 0.15),
                                         cloth=float(rng.uniform(0.2, 0.6)))
                if walkable:
                    add("Pedestrian", shape, c, side * ad, speed, facing)
    world = World(terrain=terrain, static=Primitives.empty(), actors=tuple(actors),
                  ego_speed_mps=ego_speed)
    if len(junctions):
        world = add_crossing_traffic(world, junctions, duration_s=duration_s, rng=rng,
                                     make_vehicle=lambda name: _vehicle(name, rng, style,
                                                                        max_length_m=7.0))
    if len(world.actors) >= 65536:
        raise ValueError(f"too many actors for 16-bit instance ids: {len(world.actors)}")
    static = _clutter(terrain, s_lo - 30, s_hi + 30, rng, keep_clear=junctions)
    if style is not None and style.roadside_clutter:
        # drawn last, so that the world without it is the same draw for draw
        static = Primitives.concatenate([static, roadside_clutter(
            terrain, s_lo - 30, s_hi + 30, rng, keep_clear=junctions)])
    if kerb_sides is not None and np.any(kerb_sides):
        static = Primitives.concatenate([static, kerb_walls(
            terrain, np.asarray(kerb_sides, bool), s_lo - 30, s_hi + 30, rng,
            keep_clear=junctions)])
    return World(terrain=terrain, static=static, actors=world.actors, ego_speed_mps=ego_speed)


def _clutter(terrain: Terrain, s_lo: float, s_hi: float, rng: np.random.Generator, *,
             keep_clear: np.ndarray | tuple = ()) -> Primitives:
    """Poles, trees, bushes, fences, walls and buildings beside the road, none within
    ``JUNCTION_CLEAR_M`` of a station in ``keep_clear``; no pole or tree pit on a sidewalk
    narrower than :data:`MIN_FURNITURE_WALK_M` (their draws are made all the same)."""
    walk_end, verge_end = terrain.outer_edges()
    kind, centre, half, yaw, refl, label = [], [], [], [], [], []

    def put(k, s, d, z, h3, r, lab, yaw_off=0.0):
        if len(keep_clear) and near_junction(s, keep_clear, JUNCTION_CLEAR_M + max(h3[:2])):
            return
        x, y = terrain.world_xy(np.array(s), np.array(d))
        kind.append(k)
        centre.append((float(x), float(y), z))
        half.append(h3)
        yaw.append(float(terrain.heading_at(np.array(s))) + yaw_off)
        refl.append(r)
        label.append(lab)

    def ground(s, d):
        x, y = terrain.world_xy(np.array(s), np.array(d))
        return float(terrain.height(x, y))

    ground_min = terrain.lowest_under

    urban = terrain.kind == "urban"
    for k, side in enumerate((-1.0, 1.0)):
        furniture = walk_end[k] - 0.35
        bare = walk_end[k] - ROAD_EDGE_M < MIN_FURNITURE_WALK_M
        # poles, some with a traffic sign
        s = s_lo + rng.uniform(0, 30)
        while s < s_hi:
            r, height = float(rng.uniform(0.07, 0.12)), float(rng.uniform(4.5, 8.0))
            g = ground(s, side * furniture) - 0.2
            if not bare:
                put(CYLINDER_Z, s, side * furniture, g + (height + 0.2) / 2,
                    (r, r, (height + 0.2) / 2), 0.5, POLE)
            if rng.random() < 0.4 and not bare:
                put(BOX, s, side * furniture, g + height - 0.6, (0.03, 0.35, 0.35), 0.9, SIGN)
            s += rng.uniform(20.0, 45.0)
        # trees: in pits on the furniture line (urban) or on the verge
        s = s_lo + rng.uniform(0, 15)
        while s < s_hi:
            ad = furniture if urban else walk_end[k] + rng.uniform(0.6, max(0.7, verge_end[k] + 3.0
                                                                               - walk_end[k]))
            trunk_r = float(rng.uniform(0.12, 0.25))
            trunk_h = float(rng.uniform(2.9, 4.2))
            crown_r = float(min(rng.uniform(1.2, 2.8), ad - ROAD_EDGE_M - 0.5))
            crown_z = float(rng.uniform(1.0, 2.3))
            g = ground(s, side * ad) - 0.2
            if not (bare and urban):  # beyond the sidewalk (not urban) a tree still fits
                put(CYLINDER_Z, s, side * ad, g + (trunk_h + 0.2) / 2,
                    (trunk_r, trunk_r, (trunk_h + 0.2) / 2), 0.25, TRUNK)
                put(ELLIPSOID, s, side * ad, g + 0.2 + trunk_h + 0.8 * crown_z,
                    (crown_r, crown_r, crown_z), 0.45, VEGETATION)
            s += rng.uniform(8.0, 30.0) if not urban else rng.uniform(10.0, 20.0)
        # bushes on the verge and beyond
        s = s_lo + rng.uniform(0, 10)
        while s < s_hi:
            rx, rz = float(rng.uniform(0.4, 1.1)), float(rng.uniform(0.35, 0.8))
            ad = walk_end[k] + rx + 0.1 + rng.uniform(0.0, 4.0)
            g = ground_min(s, side * ad, rx, rx)
            put(ELLIPSOID, s, side * ad, g + 0.5 * rz, (rx, float(rng.uniform(0.4, 1.1)), rz),
                0.4, VEGETATION)
            s += rng.uniform(5.0, 25.0)
        # behind the verge: buildings (urban: a row with gaps; else scattered), walls or fences
        s = s_lo + rng.uniform(0, 10)
        while s < s_hi:
            length = float(rng.uniform(8.0, 25.0))
            if urban or rng.random() < 0.25:
                depth = float(rng.uniform(7.0, 14.0))
                height = float(rng.uniform(4.0, 16.0))
                ad0 = verge_end[k] + (rng.uniform(0.2, 2.5) if urban else rng.uniform(6.0, 20.0))
                mid_s, mid_d = s + length / 2, side * (ad0 + depth / 2)
                g = ground_min(mid_s, mid_d, length / 2, depth / 2) - 0.3
                put(BOX, mid_s, mid_d, g + height / 2, (length / 2, depth / 2, height / 2),
                    float(rng.uniform(0.25, 0.6)), BUILDING)
            elif rng.random() < 0.5:
                # a fence of panels along the verge's outer edge
                panel = float(rng.uniform(2.0, 3.0))
                height = float(rng.uniform(1.0, 1.5))
                for p in np.arange(s, s + length - panel, panel + 0.15):
                    mid_s = float(p + panel / 2)
                    g = ground_min(mid_s, side * verge_end[k], panel / 2, 0.05) - 0.1
                    put(BOX, mid_s, side * verge_end[k], g + (height + 0.1) / 2,
                        (panel / 2, 0.03, (height + 0.1) / 2), 0.35, FENCE)
            else:
                height = float(rng.uniform(1.0, 2.5))
                mid_s = s + length / 2
                g = ground_min(mid_s, side * (verge_end[k] + 0.2), length / 2, 0.15) - 0.2
                put(BOX, mid_s, side * (verge_end[k] + 0.2), g + (height + 0.2) / 2,
                    (length / 2, 0.15, (height + 0.2) / 2), 0.4, BUILDING)
            s += length + rng.uniform(2.0, 15.0)
    if not kind:
        return Primitives.empty()
    return Primitives(
        kind=np.asarray(kind, np.int8), center=np.asarray(centre, np.float64),
        half=np.asarray(half, np.float64), yaw=np.asarray(yaw, np.float64),
        reflectivity=np.asarray(refl, np.float64), label=np.asarray(label, np.uint32),
    )


__all__ = [
    "CLASSES", "SEMANTIC", "Actor", "Shape", "World", "actor_poses", "actor_primitives",
    "car_shape", "cyclist_shape", "make_world", "pedestrian_shape", "truck_shape",
]
