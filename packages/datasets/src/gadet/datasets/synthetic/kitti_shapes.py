"""Vehicles shaped like vehicles, and sizes from KITTI's labels, for the ``kitti`` world style.

A car (side view, front to the right)::

              rear window   roof   windscreen
                 ______________________
                /  glass  |  | glass   \\__________  <- bonnet (a wedge falling forward)
     boot ____ /__________|__|__________\\        |
         |                                        |  <- lower body, mirrors at the A-pillar
         |____      ____________________      ____|
              (wheel)    between arches    (wheel)

Each shape is built from its label size ``(l, w, h)`` minus the scene's label margin, so that its
label box has the drawn size. Sloped faces (bonnet, windscreen, rear window, a hatchback's
tail) are wedges (:data:`~gadet.datasets.synthetic.intersect.WEDGE_FRONT` and ``WEDGE_BACK``);
the body is open above each wheel (the wheel arch), the wheels sit inside it, and two mirrors
stand out at the base of the windscreen. Glass (windscreen, side and rear windows) returns a
hit with a low probability (``GLASS_RETURN``) and reflects little; tyres are dark; paint is
drawn from a palette in which nearly half of the cars are dark (low intensity, more
dropout); number plates are retro-reflective.

The frame: x along the heading (front +x), y left, z up from the bottom; metres.
"""

from __future__ import annotations

import numpy as np

from gadet.datasets.synthetic.intersect import BOX, CYLINDER_Y, WEDGE_BACK, WEDGE_FRONT
from gadet.datasets.synthetic.kitti_sizes import SizeTable
from gadet.datasets.synthetic.shape import Shape, make_shape

GLASS_REFLECTIVITY = 0.05
GLASS_RETURN = 0.12
TYRE_REFLECTIVITY = 0.01
PLATE_REFLECTIVITY = 0.95
# (probability, reflectivity low, high): black / dark, mid colours, white and silver
PAINT_PALETTE = ((0.45, 0.0, 0.02), (0.3, 0.06, 0.3), (0.25, 0.3, 0.42))


def draw_paint(rng: np.random.Generator) -> float:
    """A paint reflectivity from :data:`PAINT_PALETTE`."""
    p = np.array([c[0] for c in PAINT_PALETTE])
    k = int(rng.choice(len(PAINT_PALETTE), p=p / p.sum()))
    return float(rng.uniform(PAINT_PALETTE[k][1], PAINT_PALETTE[k][2]))


class _Parts:
    """Collects ``(kind, centre, half, reflectivity, semantic)`` parts and return probabilities."""

    def __init__(self, semantic: int) -> None:
        self.semantic = semantic
        self.parts: list[tuple] = []
        self.ret: list[float] = []

    def span(self, kind: int, x: tuple[float, float], y: tuple[float, float],
             z: tuple[float, float], refl: float, ret: float = 1.0) -> None:
        """A primitive filling ``x[0]..x[1]`` x ``y[0]..y[1]`` x ``z[0]..z[1]``."""
        centre = ((x[0] + x[1]) / 2, (y[0] + y[1]) / 2, (z[0] + z[1]) / 2)
        half = (abs(x[1] - x[0]) / 2, abs(y[1] - y[0]) / 2, abs(z[1] - z[0]) / 2)
        self.parts.append((kind, centre, half, refl, self.semantic))
        self.ret.append(ret)

    def wheel(self, x: float, y: float, r: float, tyre: float) -> None:
        self.span(CYLINDER_Y, (x - r, x + r), (y - tyre, y + tyre), (0.0, 2 * r),
                  TYRE_REFLECTIVITY)

    def lower_body(self, *, axle: float, r: float, tyre: float, body_w: float, sill: float,
                   z_belt: float, ends: tuple[float, float], paint: float) -> None:
        """Four wheels at ``x = +-axle`` inside the body, and the body under the belt line:
        between the arches, over each wheel (arches ``r + 6 cm``), to the nose and to the tail
        (``ends = (nose, tail)``)."""
        arch = r + 0.06
        y_w = body_w - tyre - 0.02
        for x in (-axle, axle):
            for y in (-y_w, y_w):
                self.wheel(x, y, r, tyre)
        yb = (-body_w, body_w)
        self.span(BOX, (-axle + arch, axle - arch), yb, (sill, z_belt), paint)
        for x in (-axle, axle):
            self.span(BOX, (x - arch, x + arch), yb, (2 * r + 0.04, z_belt), paint)
        nose, tail = ends
        self.span(BOX, (axle + arch, nose), yb, (sill + 0.08, z_belt), paint)
        self.span(BOX, (tail, -axle - arch), yb, (sill + 0.08, z_belt), paint)

    def shape(self) -> Shape:
        return make_shape(self.parts, return_probability=self.ret)


def kitti_car_shape(l: float, w: float, h: float, *, paint: float, semantic: int,
                    hatchback: bool = False) -> Shape:
    """A car spanning ``l x w x h`` (m): bonnet, windscreen, roof, rear window, boot (or a
    hatchback's tail), lower body with wheel arches, four wheels, mirrors and plates."""
    p = _Parts(semantic)
    half_w = w / 2
    body_w = half_w - 0.07  # the mirrors stand 7 cm out of the body
    z_belt = 0.56 * h
    z_deck = 0.64 * h
    r = float(min(np.clip(0.21 * h, 0.27, 0.34), (z_belt - 0.1) / 2))
    axle = 0.5 * l - max(0.7, 0.21 * l)
    sill = 0.22
    yb = (-body_w, body_w)
    nose, tail = l / 2 - 0.015, -l / 2 + 0.015  # the plates stand 1.5 cm out
    p.lower_body(axle=axle, r=r, tyre=0.1, body_w=body_w, sill=sill, z_belt=z_belt,
                 ends=(nose, tail), paint=paint)
    x_ws, x_roof_f, x_roof_b = 0.2 * l, 0.0, -0.2 * l
    x_rw = -0.44 * l if hatchback else -0.33 * l
    cab_w = (-0.86 * body_w, 0.86 * body_w)
    # bonnet: falls from the windscreen's base to the nose
    p.span(WEDGE_FRONT, (x_ws, nose), yb, (z_belt, z_deck), paint)
    # greenhouse: windscreen, side windows under the roof, B-pillar, rear window
    p.span(WEDGE_FRONT, (x_roof_f, x_ws), cab_w, (z_deck, h), GLASS_REFLECTIVITY, GLASS_RETURN)
    p.span(BOX, (x_roof_b, x_roof_f), cab_w, (h - 0.05, h), paint)
    p.span(BOX, (x_roof_b, x_roof_f), cab_w, (z_belt, h - 0.05), GLASS_REFLECTIVITY,
           GLASS_RETURN)
    p.span(BOX, (0.33 * x_roof_b - 0.04, 0.33 * x_roof_b + 0.04), (-body_w * 0.88,
           body_w * 0.88), (z_belt, h - 0.05), paint)
    p.span(WEDGE_BACK, (x_rw, x_roof_b), cab_w, (z_deck, h), GLASS_REFLECTIVITY, GLASS_RETURN)
    p.span(BOX, (x_rw, x_ws), yb, (z_belt, z_deck), paint)  # shoulder under the windows
    if not hatchback:
        p.span(BOX, (tail, x_rw), yb, (z_belt, z_deck - 0.03), paint)  # boot lid
    # mirrors at the windscreen's base, plates front and back
    for side in (-1.0, 1.0):
        y0, y1 = sorted((side * body_w, side * half_w))
        p.span(BOX, (x_ws - 0.12, x_ws), (y0, y1), (z_belt + 0.02, z_belt + 0.15), paint)
    for x0, x1 in ((nose - 0.015, l / 2), (-l / 2, tail + 0.015)):
        p.span(BOX, (x0, x1), (-0.26, 0.26), (sill + 0.15, sill + 0.26), PLATE_REFLECTIVITY)
    return _clipped(p.shape(), l)


def kitti_van_shape(l: float, w: float, h: float, *, paint: float, semantic: int,
                    windows: bool = True) -> Shape:
    """A van spanning ``l x w x h``: short bonnet, raked windscreen, one tall body to the back
    with side windows (a minibus) or without (a panel van), wheel arches and mirrors."""
    p = _Parts(semantic)
    half_w = w / 2
    body_w = half_w - 0.09
    z_belt = 0.45 * h
    r = float(min(np.clip(0.16 * h, 0.3, 0.38), (z_belt - 0.1) / 2))
    axle = 0.5 * l - max(0.75, 0.19 * l)
    yb = (-body_w, body_w)
    p.lower_body(axle=axle, r=r, tyre=0.11, body_w=body_w, sill=0.25, z_belt=z_belt,
                 ends=(l / 2, -l / 2), paint=paint)
    x_ws = 0.36 * l
    x_top = 0.2 * l
    p.span(WEDGE_FRONT, (x_ws, l / 2), yb, (z_belt, z_belt + 0.1 * h), paint)
    p.span(WEDGE_FRONT, (x_top, x_ws), yb, (z_belt + 0.1 * h, h), GLASS_REFLECTIVITY,
           GLASS_RETURN)
    p.span(BOX, (x_top, x_ws), yb, (z_belt, z_belt + 0.1 * h), paint)
    window_lo, window_hi = z_belt + 0.08 * h, 0.85 * h
    p.span(BOX, (-l / 2, x_top), yb, (z_belt, window_lo), paint)
    p.span(BOX, (-l / 2, x_top), yb, (window_hi, h), paint)
    if windows:
        p.span(BOX, (-l / 2 + 0.1, x_top), (-0.97 * body_w, 0.97 * body_w),
               (window_lo, window_hi), GLASS_REFLECTIVITY, GLASS_RETURN)
        p.span(BOX, (-l / 2, -l / 2 + 0.1), yb, (window_lo, window_hi), paint)
    else:
        p.span(BOX, (-l / 2, x_top), yb, (window_lo, window_hi), paint)
    for side in (-1.0, 1.0):
        y0, y1 = sorted((side * body_w, side * half_w))
        p.span(BOX, (x_ws - 0.14, x_ws), (y0, y1), (z_belt + 0.05, z_belt + 0.3), paint)
    return _clipped(p.shape(), l)


def kitti_truck_shape(l: float, w: float, h: float, *, paint: float, semantic: int) -> Shape:
    """A truck spanning ``l x w x h``: a cab with a glass windscreen, a cargo box, a chassis,
    six wheels under arches in the cab and the box."""
    p = _Parts(semantic)
    body_w = w / 2
    r = 0.5
    tyre = 0.15
    y_w = body_w - tyre - 0.04
    cab_len = float(np.clip(0.2 * l, 1.8, 2.4))
    x_cab = l / 2 - cab_len
    for x in (l / 2 - 0.6 * cab_len, -0.18 * l, -0.34 * l):
        for y in (-y_w, y_w):
            p.wheel(x, y, r, tyre)
    yb = (-0.96 * body_w, 0.96 * body_w)
    cab_top = float(min(0.85 * h, 3.1))
    p.span(BOX, (x_cab, l / 2), yb, (2 * r + 0.05, 0.55 * cab_top), paint)
    p.span(BOX, (l / 2 - 0.3, l / 2), yb, (0.4, 2 * r + 0.05), paint)  # bumper
    p.span(BOX, (l / 2 - 0.08, l / 2), yb, (0.55 * cab_top, 0.9 * cab_top),
           GLASS_REFLECTIVITY, GLASS_RETURN)
    p.span(BOX, (x_cab, l / 2 - 0.08), yb, (0.55 * cab_top, cab_top), paint)
    p.span(BOX, (-l / 2, x_cab - 0.2), (-body_w, body_w), (1.1, h), min(0.8, paint + 0.15))
    p.span(BOX, (-l / 2 + 0.3, x_cab), (-0.35 * w, 0.35 * w), (0.6, 1.05), 0.15)
    return _clipped(p.shape(), l)


def _clipped(shape: Shape, l: float) -> Shape:
    """Check that the union spans ``l`` along x (the parts were laid out to)."""
    lo, hi = shape.bounds()
    if abs((hi[0] - lo[0]) - l) > 1e-6:
        raise AssertionError(f"shape spans {hi[0] - lo[0]:.3f} m, expected {l:.3f} m")
    return shape


def kitti_vehicle(name: str, table: SizeTable, rng: np.random.Generator, *, semantic: int,
                  margin_m: float, max_length_m: float = np.inf) -> Shape:
    """A ``Car``, ``Van`` or ``Truck`` of a size drawn from ``table``.

    ``margin_m`` is the label box's margin (sides and top): the shape is that much smaller, so
    that its label box has the drawn size. Lengths beyond ``max_length_m`` (the slot the
    vehicle must fit) are cut to it.
    """
    l, w, h = table.draw(name, rng)
    l = min(l, max_length_m)
    l, w, h = max(l - 2 * margin_m, 1.5), max(w - 2 * margin_m, 1.0), max(h - margin_m, 1.0)
    paint = draw_paint(rng)
    if name == "Car":
        return kitti_car_shape(l, w, h, paint=paint, semantic=semantic,
                               hatchback=bool(rng.random() < 0.4))
    if name == "Van":
        return kitti_van_shape(l, w, h, paint=paint, semantic=semantic,
                               windows=bool(rng.random() < 0.5))
    if name == "Truck":
        return kitti_truck_shape(max(l, 5.0), max(w, 2.0), max(h, 2.4), paint=paint,
                                 semantic=semantic)
    raise ValueError(f"kitti_vehicle draws Car, Van or Truck, got {name!r}")


__all__ = ["GLASS_RETURN", "PAINT_PALETTE", "draw_paint", "kitti_car_shape", "kitti_truck_shape",
           "kitti_van_shape", "kitti_vehicle"]
