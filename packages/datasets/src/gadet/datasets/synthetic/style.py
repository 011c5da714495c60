"""World styles: opt-in settings that make the synthetic world look like KITTI to a detector.

The default world (no style) is the simulator's first one, bit for bit. The ``kitti`` style
(:func:`kitti_style`) changes:

- objects: cars, vans and trucks shaped like them (:mod:`gadet.datasets.synthetic.kitti_shapes`),
  sizes drawn from KITTI's own labels (:mod:`gadet.datasets.synthetic.kitti_sizes`), glass that
  returns little, dark paint;
- the sensor: the HDL-64E's two laser blocks at their nominal spacing
  (:func:`~gadet.datasets.synthetic.sensor.kitti_block_elevations_rad`), the KITTI-like response
  of :mod:`gadet.datasets.synthetic.response` (intensity falling with range and incidence,
  long-range, grazing and dark-surface dropout, range noise);
- the ego car pitches and rolls a little as it drives: a slow sway per drive, sampled per frame.
  The scan is cast level and its points and boxes are then expressed in the swayed lidar frame
  (the beam pattern itself stays level: at a fraction of a degree the difference is below the
  range noise within 50 m, and the level grid caster is many times faster than per-ray casting);
- crossing traffic: vehicles that cross the road at junctions, on a lane of their own;
- with ``roadside_clutter``, the hard negatives of :mod:`gadet.datasets.synthetic.roadside`:
  porous hedges and shrubs, undergrowth and kerb-side objects;
- with ``kitti_parking``, parked cars bumper to bumper with the gaps between neighbours in
  KITTI's labels (:mod:`gadet.datasets.synthetic.kitti_gaps`) instead of fixed 5.9 m slots;
- with ``kerb_walls`` > 0, each side of a drive's road is, with that probability, an old-town
  kerb: a sidewalk 0.3 to 1.2 m wide with facades, walls, fences and hedges at its back
  (:func:`~gadet.datasets.synthetic.roadside.kerb_walls`), drawn from the drive's seed alone.

A :class:`Randomisation` adds domain randomisation over what differs between rigs and days:
each drive draws its mount height and tilt, its beam layout (lasers dropped, spacing scaled,
per-laser jitter), intensity scale, range noise and object density, uniformly within the ranges
given, from a generator seeded by the drive's seed alone (:func:`draw_drive_style`).

Angles in radians unless the name says ``_deg``; lengths in metres.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

import numpy as np

from gadet.datasets.synthetic.response import SensorResponse
from gadet.datasets.synthetic.sensor import RotatingLidar, kitti_block_elevations_rad

STYLES = ("default", "kitti")
_STYLE_STREAM = 0x5717  # the drive's style draws come from their own stream of its seed


@dataclass(frozen=True)
class Randomisation:
    """Per-drive ranges (uniform) of the domain randomisation.

    Parameters
    ----------
    mount_height_m : (float, float)
        Lidar height above the road.
    mount_tilt_deg : float
        Static mount pitch and roll, each in ``[-mount_tilt_deg, +mount_tilt_deg]``.
    beams_dropped : (float, float)
        Fraction of the lasers that are dead for the whole drive.
    elevation_scale : (float, float)
        Scales every elevation about the horizon (the blocks' spacing).
    elevation_jitter_deg : float
        Per-laser elevation offset, in ``[-jitter, +jitter]``.
    intensity_scale : (float, float)
    range_noise_m : (float, float)
    density : (float, float)
        Multiplies the object density.
    """

    mount_height_m: tuple[float, float] = (1.6, 1.9)
    mount_tilt_deg: float = 0.5
    beams_dropped: tuple[float, float] = (0.0, 0.15)
    elevation_scale: tuple[float, float] = (0.97, 1.03)
    elevation_jitter_deg: float = 0.05
    intensity_scale: tuple[float, float] = (0.75, 1.3)
    range_noise_m: tuple[float, float] = (0.01, 0.035)
    density: tuple[float, float] = (0.6, 1.5)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            pair = v if isinstance(v, tuple) else (0.0, v)
            if len(pair) != 2 or not 0 <= pair[0] <= pair[1]:
                raise ValueError(f"Randomisation.{f.name} must be a range 0 <= lo <= hi, got {v}")
        if self.beams_dropped[1] >= 1.0:
            raise ValueError(f"Randomisation.beams_dropped must stay below 1, got "
                             f"{self.beams_dropped}")


@dataclass(frozen=True)
class WorldStyle:
    """An opt-in world style (see the module docstring).

    Parameters
    ----------
    name : str
        One of :data:`STYLES` but ``default`` (which is no style at all).
    response : SensorResponse
        The sensor's response.
    mount_height_m : float
        Lidar height above the road (KITTI's 1.73 m).
    ego_sway_deg : float
        Largest amplitude of the ego car's pitch and roll sway.
    crossing : bool
        Place junctions with crossing traffic.
    roadside_clutter : bool
        Add hedges, porous shrubs, undergrowth and kerb-side objects
        (:mod:`gadet.datasets.synthetic.roadside`): the things of a car's size that are not cars.
    kitti_parking : bool
        Park the cars of each row with KITTI's gaps between neighbours
        (:mod:`gadet.datasets.synthetic.kitti_gaps`; a quarter under 1.6 m) instead of one car
        per 5.9 m slot (2 to 7 m apart).
    kerb_walls : float
        The probability, per side of each drive's road, of a narrow sidewalk with facades,
        walls, fences and hedges at its back (:mod:`gadet.datasets.synthetic.roadside`); 0
        (default) leaves the world as it was, draw for draw.
    randomisation : Randomisation, optional
        ``None``: every drive has the nominal rig.
    """

    name: str = "kitti"
    response: SensorResponse = field(default_factory=SensorResponse)
    mount_height_m: float = 1.73
    ego_sway_deg: float = 0.4
    crossing: bool = True
    roadside_clutter: bool = False
    kitti_parking: bool = False
    kerb_walls: float = 0.0
    randomisation: Randomisation | None = None

    def __post_init__(self) -> None:
        if self.name not in STYLES[1:]:
            raise ValueError(f"style name must be one of {STYLES[1:]}, got {self.name!r}")
        if self.ego_sway_deg < 0 or self.mount_height_m <= 0:
            raise ValueError(f"ego_sway_deg must be >= 0 and mount_height_m > 0, got "
                             f"{self.ego_sway_deg}, {self.mount_height_m}")
        if not 0.0 <= self.kerb_walls <= 1.0:
            raise ValueError(f"kerb_walls is a probability per side, in [0, 1]; got "
                             f"{self.kerb_walls}")

    def to_dict(self) -> dict:
        """A JSON-ready record (lists, not tuples), for manifests."""
        return json.loads(json.dumps(dataclasses.asdict(self)))


def kitti_style(*, randomise: bool = False, roadside_clutter: bool = False,
                kitti_parking: bool = False, kerb_walls: float = 0.0) -> WorldStyle:
    """The ``kitti`` style, with the default :class:`Randomisation` when ``randomise``."""
    return WorldStyle(randomisation=Randomisation() if randomise else None,
                      roadside_clutter=roadside_clutter, kitti_parking=kitti_parking,
                      kerb_walls=kerb_walls)


def make_style(name: str, *, randomise: bool = False, roadside_clutter: bool = False,
               kitti_parking: bool = False, kerb_walls: float = 0.0) -> WorldStyle | None:
    """The style called ``name`` (``default``: ``None``, the first world)."""
    if name not in STYLES:
        raise ValueError(f"unknown world style {name!r}; expected one of {STYLES}")
    if name == "default":
        if randomise:
            raise ValueError("domain randomisation needs a world style (kitti), not default")
        if roadside_clutter:
            raise ValueError("roadside clutter needs a world style (kitti), not default")
        if kitti_parking:
            raise ValueError("KITTI's parking gaps need a world style (kitti), not default")
        if kerb_walls:
            raise ValueError("kerb walls need a world style (kitti), not default")
        return None
    return kitti_style(randomise=randomise, roadside_clutter=roadside_clutter,
                       kitti_parking=kitti_parking, kerb_walls=kerb_walls)


@dataclass(frozen=True)
class DriveStyle:
    """What one drive drew from its style.

    Parameters
    ----------
    sensor : RotatingLidar
        The drive's lidar (elevations, height, response).
    mount_pitch_rad, mount_roll_rad : float
        Static mount tilt.
    sway_amplitude_rad : (float, float)
        Pitch and roll sway amplitudes.
    sway_hz : (float, float)
    sway_phase_rad : (float, float)
    density : float
        Multiplies the object density.
    beams_kept : int
    """

    sensor: RotatingLidar
    mount_pitch_rad: float
    mount_roll_rad: float
    sway_amplitude_rad: tuple[float, float]
    sway_hz: tuple[float, float]
    sway_phase_rad: tuple[float, float]
    density: float
    beams_kept: int

    def pitch_roll_rad(self, time_s: float) -> tuple[float, float]:
        """The lidar's pitch and roll relative to the road at ``time_s``."""
        a, f, ph = self.sway_amplitude_rad, self.sway_hz, self.sway_phase_rad
        pitch = self.mount_pitch_rad + a[0] * np.sin(2 * np.pi * f[0] * time_s + ph[0])
        roll = self.mount_roll_rad + a[1] * np.sin(2 * np.pi * f[1] * time_s + ph[1])
        return float(pitch), float(roll)

    def summary(self) -> dict:
        """The drawn values, JSON-ready."""
        return {"height_m": self.sensor.height_m, "beams_kept": self.beams_kept,
                "mount_pitch_deg": float(np.rad2deg(self.mount_pitch_rad)),
                "mount_roll_deg": float(np.rad2deg(self.mount_roll_rad)),
                "intensity_scale": self.sensor.response.intensity_scale,
                "range_noise_m": self.sensor.response.range_noise_m, "density": self.density}


def draw_drive_style(style: WorldStyle, *, seed: int, azimuth_steps: int) -> DriveStyle:
    """The sensor and sway of one drive of ``style``, drawn from ``seed`` alone."""
    rng = np.random.default_rng([int(seed) % 2**63, _STYLE_STREAM])
    elevation = kitti_block_elevations_rad()
    response = style.response
    height, pitch, roll, density = style.mount_height_m, 0.0, 0.0, 1.0
    r = style.randomisation
    if r is not None:
        height = float(rng.uniform(*r.mount_height_m))
        pitch, roll = np.deg2rad(rng.uniform(-r.mount_tilt_deg, r.mount_tilt_deg, 2))
        n_drop = int(round(rng.uniform(*r.beams_dropped) * len(elevation)))
        scale = float(rng.uniform(*r.elevation_scale))
        jitter = np.deg2rad(rng.uniform(-r.elevation_jitter_deg, r.elevation_jitter_deg,
                                        len(elevation)))
        elevation = np.sort(elevation * scale + jitter)
        if n_drop:
            elevation = np.delete(elevation, rng.choice(len(elevation), n_drop, replace=False))
        response = dataclasses.replace(
            response, intensity_scale=float(rng.uniform(*r.intensity_scale)),
            range_noise_m=float(rng.uniform(*r.range_noise_m)))
        density = float(rng.uniform(*r.density))
    amp = np.deg2rad(rng.uniform(0.0, style.ego_sway_deg, 2))
    sensor = RotatingLidar(elevation_rad=elevation, azimuth_steps=int(azimuth_steps),
                           height_m=height, range_noise_m=response.range_noise_m,
                           dropout=response.dropout, response=response, name="hdl64e")
    return DriveStyle(
        sensor=sensor, mount_pitch_rad=float(pitch), mount_roll_rad=float(roll),
        sway_amplitude_rad=(float(amp[0]), float(amp[1])),
        sway_hz=tuple(float(v) for v in rng.uniform(0.3, 1.2, 2)),
        sway_phase_rad=tuple(float(v) for v in rng.uniform(0, 2 * np.pi, 2)),
        density=density, beams_kept=len(elevation),
    )


def tilt_matrix(pitch_rad: float, roll_rad: float) -> np.ndarray:
    """``R_level_lidar`` (3, 3) of a lidar pitched (about y) and rolled (about x):
    ``R = Ry(pitch) Rx(roll)``."""
    cp, sp, cr, sr = np.cos(pitch_rad), np.sin(pitch_rad), np.cos(roll_rad), np.sin(roll_rad)
    return np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])


__all__ = ["STYLES", "DriveStyle", "Randomisation", "WorldStyle", "draw_drive_style",
           "kitti_style", "make_style", "tilt_matrix"]
