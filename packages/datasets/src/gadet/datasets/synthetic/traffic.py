"""Crossing traffic: junctions where vehicles cross the road, for the ``kitti`` world style.

A junction is a station ``s_j`` along the road. Its side road is the terrain as it is (the
cross-section's curbs and verges), kept clear of parked cars and clutter within
``JUNCTION_CLEAR_M`` of ``s_j``. Vehicles cross it on two lanes, one per direction, at
``s_j -+ CROSS_LANE_OFFSET_M``, at a constant speed. A crossing vehicle is kept only if, at every
10 Hz frame of the drive, its footprint stays clear of every other actor's and of the ego car's
(their label boxes at least ``CLEARANCE_M`` apart), so labelled boxes stay pure.

Lengths in metres, times in seconds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from gadet.geometry.boxes import separation_bev

JUNCTION_CLEAR_M = 8.0
CROSS_LANE_OFFSET_M = 1.75
CLEARANCE_M = 0.5
EGO_LENGTH_M, EGO_WIDTH_M = 4.8, 2.0  # the ego car's footprint, kept clear like an actor's
FRAME_S = 0.1


def junction_stations(s_lo: float, s_hi: float, rng: np.random.Generator) -> np.ndarray:
    """Stations (S,) of the junctions between ``s_lo`` and ``s_hi``, 80 to 160 m apart."""
    out = []
    s = s_lo + float(rng.uniform(30.0, 90.0))
    while s < s_hi - 30.0:
        out.append(s)
        s += float(rng.uniform(80.0, 160.0))
    return np.asarray(out, np.float64)


def near_junction(s: float, junctions: np.ndarray, clear_m: float) -> bool:
    """``s`` lies within ``clear_m`` of a junction station."""
    return bool(len(junctions)) and bool(np.any(np.abs(np.asarray(junctions) - s) < clear_m))


def _boxes(world, time_s: float) -> np.ndarray:
    """Every actor's label box (A, 7) at ``time_s``, world frame."""
    from gadet.datasets.synthetic.scene import actor_poses

    return actor_poses(world, time_s)[0]


def add_crossing_traffic(
    world, junctions: np.ndarray, *, duration_s: float, rng: np.random.Generator,
    make_vehicle: Callable[[str], object], occupancy: float = 0.8, tries: int = 6,
):
    """``world`` with crossing vehicles added at ``junctions`` (see the module docstring).

    ``make_vehicle(name)`` returns the :class:`~gadet.datasets.synthetic.shape.Shape` of a
    ``Car``, ``Van`` or ``Truck``; each lane of each junction gets one vehicle with probability
    ``occupancy``, placed at up to ``tries`` random crossing times until one is clear.
    """
    from gadet.datasets.synthetic.scene import Actor

    times = np.arange(max(int(round(duration_s / FRAME_S)), 1)) * FRAME_S
    occupied = [_boxes(world, t) for t in times] if world.actors else [np.zeros((0, 7))] * len(
        times)
    s_ego = world.ego_speed_mps * times
    ex, ey = world.terrain.world_xy(s_ego, np.full(len(times), world.ego_d_m))
    ego = np.stack([ex, ey, np.zeros(len(times)), np.full(len(times), EGO_LENGTH_M),
                    np.full(len(times), EGO_WIDTH_M), np.zeros(len(times)),
                    world.terrain.heading_at(s_ego)], 1)
    occupied = [np.vstack([o, e[None]]) for o, e in zip(occupied, ego, strict=True)]
    actors = list(world.actors)
    for s_j in junctions:
        for direction in (1.0, -1.0):
            if rng.random() >= occupancy:
                continue
            name = str(rng.choice(["Car", "Car", "Car", "Car", "Car", "Van", "Van", "Truck"]))
            shape = make_vehicle(name)
            speed = float(rng.uniform(4.0, 9.0)) * direction
            for _ in range(tries):
                t_c = float(rng.uniform(-0.3 * duration_s, 1.3 * duration_s))  # at d = 0
                cand = Actor(len(actors) + 1, name, shape,
                             float(s_j - direction * CROSS_LANE_OFFSET_M), -speed * t_c, speed,
                             direction, crossing=True)
                mine = [_boxes(dataclasses.replace(world, actors=(cand,)), t)[0] for t in times]
                if all(separation_bev(m, o).min() >= CLEARANCE_M
                       for m, o in zip(mine, occupied, strict=True)):
                    actors.append(cand)
                    occupied = [np.vstack([o, m[None]]) for o, m in zip(occupied, mine,
                                                                         strict=True)]
                    break
    return dataclasses.replace(world, actors=tuple(actors))


__all__ = ["CLEARANCE_M", "CROSS_LANE_OFFSET_M", "JUNCTION_CLEAR_M", "add_crossing_traffic",
           "junction_stations", "near_junction"]
