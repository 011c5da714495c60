"""Roadside clutter that a car detector mistakes for cars: the ``kitti`` style's hard negatives.

Real streets hold many things of a car's size that are not cars. On real KITTI frames a detector
trained on the plain synthetic world fires on them: hedges and shrubs beside the road, the
scattered returns of undergrowth, and kerb-side objects (bins, cabinets, planters, low walls).
The first world has only solid bushes of at most 2.2 m and long thin walls, so nothing taught the
model that a car-sized blob of points can be something else. :func:`roadside_clutter` adds:

- **hedges** along the verge (2 to 14 m long, 0.5 to 1.5 m deep, 0.7 to 2.3 m high) and **shrub
  clusters** on the verge and beyond it (1 to 4 shrubs, 1 to 3.2 m across, up to 2.5 m high).
  Foliage is porous: each is filled with small leaf clumps (ellipsoids 0.2 to 0.6 m across) at a
  random fill fraction, so rays pass between clumps and return from inside the shrub, and each
  clump returns only with its own probability (leaves give weak, partial returns);
- **undergrowth**: patches of tall grass and low scrub (tiny clumps up to 0.3 to 0.8 m high
  scattered over 3 to 15 m x 2 to 6 m), the scattered low points of a rural verge;
- **kerb-side objects** just beyond the sidewalk's outer edge: wheelie bins, utility cabinets,
  planters, bollards and low garden walls (SemanticKITTI other-object 99; walls building 50).

Everything stays beyond the sidewalk's outer edge, off the road and the walking strips (so the
label boxes stay pure, as :mod:`gadet.datasets.synthetic.scene` promises) and clear of
junctions, and stands on the lowest ground under its footprint, sunk a little so that nothing
floats. Lengths in metres.

**Kerb walls** (:func:`narrow_kerb_sidewalks`, :func:`kerb_walls`; the style's ``kerb_walls``).
The world's sidewalks are 2.2 to 4.5 m wide with a verge behind, so a parked car never stands
within 2 m of a wall. Old-town streets are narrower: a facade, a garden wall, a fence or a
hedge stands at the back of a sidewalk about a metre wide, and a parked car's side is half a
metre to a metre and a half from it. On the real frames one such Car, 0.5 m from a wall, got no
box from the weights trained without these walls, and a box scoring 0.98 once the wall's points
beside it were removed (``BENCHMARKS.md``; a diagnosis of a test frame, after which this part of
the world was designed).
A kerb-wall side has a sidewalk of :data:`KERB_SIDEWALK_M`, no verge, and along its outer edge a
row of facades, walls, fences and hedges with gaps for driveways.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from gadet.datasets.synthetic.sensor import BOX, CYLINDER_Z, ELLIPSOID, Primitives
from gadet.datasets.synthetic.terrain import Terrain
from gadet.datasets.synthetic.traffic import JUNCTION_CLEAR_M, near_junction

VEGETATION, BUILDING, FENCE, OTHER_OBJECT = 70, 50, 51, 99
CLUMP_RADIUS_M = (0.1, 0.3)
LEAF_RETURN = (0.45, 0.9)
LEAF_REFLECTIVITY = (0.15, 0.5)
KERB_SIDEWALK_M = (0.3, 1.2)
KERB_STREAM = 0x6B57  # a drive's kerb-wall sides come from their own stream of its seed
KERB_PIECES = ("facade", "wall", "fence", "hedge")
KERB_PIECE_P = (0.5, 0.2, 0.15, 0.15)


@dataclass
class _Collector:
    """Primitives in the world frame, placed by road coordinates ``(s, d)``."""

    terrain: Terrain
    keep_clear: np.ndarray
    rows: list[tuple] = field(default_factory=list)

    def clear_of_junctions(self, s: float, reach_m: float) -> bool:
        return not (len(self.keep_clear)
                    and near_junction(s, self.keep_clear, JUNCTION_CLEAR_M + reach_m))

    def ground_min(self, s: float, d: float, ds: float, dd: float) -> float:
        """:meth:`Terrain.lowest_under`."""
        return self.terrain.lowest_under(s, d, ds, dd)

    def put(self, kind: int, s: float, d: float, z: float, half: tuple, refl: float,
            label: int, *, ret: float = 1.0) -> None:
        """One primitive level with the road, its centre at ``(s, d)`` and height ``z``."""
        self.put_many(kind, np.array([s]), np.array([d]), np.array([z]), np.array([half]),
                      np.array([refl]), label, ret=np.array([ret]))

    def put_many(self, kind: int, s: np.ndarray, d: np.ndarray, z: np.ndarray,
                 half: np.ndarray, refl: np.ndarray, label: int, *, ret: np.ndarray) -> None:
        """``len(s)`` primitives of one kind and label, each level with the road."""
        x, y = self.terrain.world_xy(s, d)
        yaw = self.terrain.heading_at(s)
        for row in zip(x, y, z, half, yaw, refl, ret, strict=True):
            self.rows.append((kind, tuple(map(float, row[:3])), tuple(map(float, row[3])),
                              float(row[4]), float(row[5]), int(label), float(row[6])))

    def primitives(self) -> Primitives:
        if not self.rows:
            return Primitives.empty()
        kind, centre, half, yaw, refl, label, ret = zip(*self.rows, strict=True)
        return Primitives(
            kind=np.asarray(kind, np.int8), center=np.asarray(centre, np.float64),
            half=np.asarray(half, np.float64), yaw=np.asarray(yaw, np.float64),
            reflectivity=np.asarray(refl, np.float64), label=np.asarray(label, np.uint32),
            return_probability=np.asarray(ret, np.float64),
        )


def foliage(out: _Collector, rng: np.random.Generator, s: float, d: float, half: tuple,
            *, fill: float, ellipsoid: bool, radius_m: tuple = CLUMP_RADIUS_M) -> None:
    """Fill a box (or the ellipsoid inscribed in it) of half extents ``half`` (along the road,
    across it, up), standing on the ground at ``(s, d)``, with leaf clumps.

    ``fill`` is the share of the volume the clumps take (overlaps counted twice); the clumps'
    radii are uniform in ``radius_m``.
    """
    hs, hd, hz = half
    base = out.ground_min(s, d, hs, hd) - 0.05
    volume = 8 * hs * hd * hz * (np.pi / 6 if ellipsoid else 1.0)
    r_mean = float(np.mean(radius_m))
    n = max(1, int(round(fill * volume / (4 / 3 * np.pi * r_mean**3))))
    u = rng.uniform(-1.0, 1.0, (3 * n, 3))
    if ellipsoid:
        u = u[(u**2).sum(1) <= 1.0]
    u = u[:n]
    refl = float(rng.uniform(*LEAF_REFLECTIVITY))
    out.put_many(ELLIPSOID, s + u[:, 0] * hs, d + u[:, 1] * hd, base + hz + u[:, 2] * hz,
                 rng.uniform(*radius_m, (len(u), 3)), refl * rng.uniform(0.7, 1.3, len(u)),
                 VEGETATION, ret=rng.uniform(*LEAF_RETURN, len(u)))


def _hedges_and_shrubs(out: _Collector, rng, s_lo, s_hi, side, edge, verge_end, urban):
    """Hedges along the verge, shrub clusters on it and beyond; nothing nearer than ``edge``."""
    s = s_lo + rng.uniform(0, 20)
    while s < s_hi:
        length = float(rng.uniform(2.0, 14.0))
        if out.clear_of_junctions(s + length / 2, length / 2):
            depth = float(rng.uniform(0.5, 1.5))
            height = float(rng.uniform(0.7, 2.3))
            d = side * (edge + depth / 2 + rng.uniform(0.0, max(0.1, verge_end - edge)))
            foliage(out, rng, s + length / 2, d, (length / 2, depth / 2, height / 2),
                    fill=float(rng.uniform(0.25, 0.45)), ellipsoid=False)
        s += length + rng.uniform(4.0, 30.0 if urban else 15.0)
    s = s_lo + rng.uniform(0, 10)
    while s < s_hi:
        d0 = edge + rng.uniform(0.6, 2.0 + (4.0 if urban else 18.0))
        for _ in range(int(rng.integers(1, 5))):
            half = (float(rng.uniform(0.5, 1.6)), float(rng.uniform(0.5, 1.6)),
                    float(rng.uniform(0.4, 1.25)))
            ss, dd = s + rng.uniform(-1.5, 1.5), d0 + rng.uniform(-0.8, 0.8)
            if out.clear_of_junctions(ss, half[0]) and dd - half[1] >= edge:
                foliage(out, rng, ss, side * dd, half, fill=float(rng.uniform(0.2, 0.45)),
                        ellipsoid=True)
        s += rng.uniform(8.0, 30.0) if urban else rng.uniform(3.0, 15.0)


def _undergrowth(out: _Collector, rng, s_lo, s_hi, side, edge, urban):
    """Patches of tall grass and low scrub beyond ``edge``."""
    s = s_lo + rng.uniform(0, 15)
    while s < s_hi:
        length, width = float(rng.uniform(3.0, 15.0)), float(rng.uniform(2.0, 6.0))
        if out.clear_of_junctions(s + length / 2, length / 2):
            d = side * (edge + width / 2 + rng.uniform(0.0, 6.0))
            foliage(out, rng, s + length / 2, d,
                    (length / 2, width / 2, float(rng.uniform(0.15, 0.4))),
                    fill=float(rng.uniform(0.05, 0.15)), ellipsoid=False,
                    radius_m=(0.06, 0.15))
        s += length + (rng.uniform(10.0, 40.0) if urban else rng.uniform(2.0, 15.0))


def _kerbside(out: _Collector, rng, s_lo, s_hi, side, walk_end):
    """Bins, cabinets, planters, bollards and low walls just beyond the sidewalk's outer edge."""
    s = s_lo + rng.uniform(0, 10)
    while s < s_hi:
        kind = rng.choice(["bin", "cabinet", "planter", "bollards", "wall"],
                          p=[0.3, 0.2, 0.15, 0.15, 0.2])
        reach = 3.0 if kind in ("wall", "bollards") else 1.0
        if out.clear_of_junctions(s, reach):
            refl = float(rng.uniform(0.05, 0.6))
            if kind == "bin":
                half = (float(rng.uniform(0.28, 0.4)), float(rng.uniform(0.28, 0.4)),
                        float(rng.uniform(0.45, 0.65)))
                d = side * (walk_end + half[1] + 0.05)
                for k in range(int(rng.integers(1, 4))):
                    ss = s + k * (2 * half[0] + 0.1)
                    g = out.ground_min(ss, d, half[0], half[1]) - 0.02
                    out.put(BOX, ss, d, g + half[2], half, refl, OTHER_OBJECT)
            elif kind in ("cabinet", "planter"):
                half = ((float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.2, 0.35)),
                         float(rng.uniform(0.5, 0.8))) if kind == "cabinet" else
                        (float(rng.uniform(0.5, 1.5)), float(rng.uniform(0.35, 0.5)),
                         float(rng.uniform(0.2, 0.4))))
                d = side * (walk_end + half[1] + 0.05)
                g = out.ground_min(s, d, half[0], half[1]) - 0.05
                out.put(BOX, s, d, g + half[2], half, refl, OTHER_OBJECT)
                if kind == "planter":  # shrubs in it, kept within its rim
                    foliage(out, rng, s, d, (half[0], half[1] - 0.3, 0.45), fill=0.3,
                            ellipsoid=True, radius_m=(0.1, 0.3))
            elif kind == "bollards":
                d = side * (walk_end + 0.15)
                for k in range(int(rng.integers(3, 8))):
                    ss = s + k * 1.4
                    g = out.ground_min(ss, d, 0.1, 0.1) - 0.05
                    out.put(CYLINDER_Z, ss, d, g + 0.5, (0.1, 0.1, 0.5), refl, OTHER_OBJECT)
            else:
                length, height = float(rng.uniform(2.0, 6.0)), float(rng.uniform(0.4, 1.0))
                d = side * (walk_end + 0.15)
                g = out.ground_min(s + length / 2, d, length / 2, 0.15) - 0.1
                out.put(BOX, s + length / 2, d, g + (height + 0.1) / 2,
                        (length / 2, 0.15, (height + 0.1) / 2), refl, BUILDING)
        s += rng.uniform(5.0, 25.0)


def roadside_clutter(terrain: Terrain, s_lo: float, s_hi: float, rng: np.random.Generator, *,
                     keep_clear: np.ndarray | tuple = ()) -> Primitives:
    """Hedges, shrubs, undergrowth and kerb-side objects on both sides of the road.

    Parameters
    ----------
    terrain : Terrain
    s_lo, s_hi : float
        The stations (m along the road) to fill.
    rng : numpy.random.Generator
    keep_clear : array of float
        Junction stations to keep clear (:data:`~gadet.datasets.synthetic.traffic.JUNCTION_CLEAR_M`
        plus the object's reach).

    Returns
    -------
    Primitives
        In the world frame, with per-primitive return probabilities (leaves return partly).
    """
    walk_ends, verge_ends = terrain.outer_edges()
    out = _Collector(terrain, np.asarray(keep_clear, np.float64))
    urban = terrain.kind == "urban"
    for k, side in enumerate((-1.0, 1.0)):
        walk_end, verge_end = float(walk_ends[k]), float(verge_ends[k])
        edge = walk_end + CLUMP_RADIUS_M[1]  # no leaf clump reaches onto the sidewalk
        _hedges_and_shrubs(out, rng, s_lo, s_hi, side, edge, verge_end, urban)
        _undergrowth(out, rng, s_lo, s_hi, side, edge, urban)
        _kerbside(out, rng, s_lo, s_hi, side, walk_end)
    return out.primitives()


def narrow_kerb_sidewalks(terrain: Terrain, probability: float,
                          rng: np.random.Generator) -> tuple[Terrain, np.ndarray]:
    """Make each side of the road a kerb-wall side with ``probability``.

    Parameters
    ----------
    terrain : Terrain
    probability : float
        In [0, 1], per side.
    rng : numpy.random.Generator
        Two uniforms and two widths are drawn from it, whatever the outcome.

    Returns
    -------
    terrain : Terrain
        ``terrain`` with each kerb-wall side's sidewalk :data:`KERB_SIDEWALK_M` wide and no
        verge; the other side as it was.
    sides : ndarray of shape (2,), bool
        Which sides (right, then left: :meth:`Terrain.outer_edges`) are kerb-wall sides.
    """
    if not 0.0 <= probability <= 1.0:
        raise ValueError(f"kerb-wall probability must be in [0, 1], got {probability}")
    sides = rng.random(2) < probability
    widths = rng.uniform(*KERB_SIDEWALK_M, 2)
    narrowed = dataclasses.replace(
        terrain, sidewalk_width=np.where(sides, widths, terrain.sidewalk_width),
        verge_width=np.where(sides, 0.0, terrain.verge_width))
    return narrowed, sides


def _kerb_piece(out: _Collector, rng, kind: str, s: float, length: float, side: float,
                walk_end: float) -> None:
    """One facade, wall, fence or hedge from station ``s``, its face at the sidewalk's end."""
    mid = s + length / 2
    if kind == "facade":
        depth, height = float(rng.uniform(6.0, 12.0)), float(rng.uniform(4.0, 16.0))
        g = out.ground_min(mid, side * (walk_end + depth / 2), length / 2, depth / 2) - 0.3
        out.put(BOX, mid, side * (walk_end + depth / 2), g + height / 2,
                (length / 2, depth / 2, height / 2), float(rng.uniform(0.25, 0.6)), BUILDING)
    elif kind == "wall":
        height = float(rng.uniform(0.9, 2.2))
        g = out.ground_min(mid, side * (walk_end + 0.125), length / 2, 0.125) - 0.2
        out.put(BOX, mid, side * (walk_end + 0.125), g + (height + 0.2) / 2,
                (length / 2, 0.125, (height + 0.2) / 2), float(rng.uniform(0.3, 0.5)), BUILDING)
    elif kind == "fence":
        panel, height = float(rng.uniform(2.0, 3.0)), float(rng.uniform(1.0, 1.8))
        for p in np.arange(s, s + length - panel, panel + 0.15):
            pm = float(p + panel / 2)
            g = out.ground_min(pm, side * (walk_end + 0.03), panel / 2, 0.03) - 0.1
            out.put(BOX, pm, side * (walk_end + 0.03), g + (height + 0.1) / 2,
                    (panel / 2, 0.03, (height + 0.1) / 2), 0.35, FENCE)
    else:  # a hedge; its leaf clumps stay beyond the sidewalk
        depth, height = float(rng.uniform(0.6, 1.5)), float(rng.uniform(1.0, 2.3))
        foliage(out, rng, mid, side * (walk_end + CLUMP_RADIUS_M[1] + depth / 2),
                (length / 2, depth / 2, height / 2), fill=float(rng.uniform(0.25, 0.45)),
                ellipsoid=False)


def kerb_walls(terrain: Terrain, sides: np.ndarray, s_lo: float, s_hi: float,
               rng: np.random.Generator, *, keep_clear: np.ndarray | tuple = ()) -> Primitives:
    """Facades, garden walls, fences and hedges along the sidewalk's outer edge of each
    kerb-wall side (:func:`narrow_kerb_sidewalks`).

    Pieces follow one another (:data:`KERB_PIECES` with probabilities :data:`KERB_PIECE_P`;
    facades 8 to 30 m long, 6 to 12 m deep and 4 to 16 m high; walls 0.9 to 2.2 m high; fences
    1 to 1.8 m; hedges 1 to 2.3 m) with 0.3 to 5 m between them, none within
    :data:`~gadet.datasets.synthetic.traffic.JUNCTION_CLEAR_M` of a junction.

    Returns
    -------
    Primitives
        In the world frame; nothing nearer the road than the sidewalk's outer edge.
    """
    walk_ends, _ = terrain.outer_edges()
    out = _Collector(terrain, np.asarray(keep_clear, np.float64))
    for k, side in enumerate((-1.0, 1.0)):
        if not sides[k]:
            continue
        s = s_lo + rng.uniform(0.0, 5.0)
        while s < s_hi:
            kind = str(rng.choice(KERB_PIECES, p=KERB_PIECE_P))
            length = float(rng.uniform(8.0, 30.0) if kind == "facade" else rng.uniform(3.0, 15.0))
            if out.clear_of_junctions(s + length / 2, length / 2):
                _kerb_piece(out, rng, kind, s, length, side, float(walk_ends[k]))
            s += length + rng.uniform(0.3, 5.0)
    return out.primitives()


__all__ = ["foliage", "kerb_walls", "narrow_kerb_sidewalks", "roadside_clutter"]
