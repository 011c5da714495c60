#!/usr/bin/env python
"""Ground leak on long trucks: synthetic frames of the kitti world style with trucks of KITTI's
Truck lengths (8 to 17 m) parked beside the road and standing in the lanes, 10 to 40 m away.

``kitti_object`` holds one small truck, so a rule for the surface under long trucks cannot be
chosen there; these frames have point-wise labels and boxes, so the leak (the points more than
0.3 m above a box's bottom called ground, ``gadet.datasets.evaluation.ground``, as in
``bench/bench_ground.py``) and the F1 are exact. Each world is drawn by
``gadet.datasets.synthetic`` (its terrain, traffic and clutter, the kitti style's shapes and
sensor); the bench then clears the vehicles from the stretch 15 m behind to 45 m ahead of the
ego and puts its own trucks there, and renders one level frame at t = 0 with the style's sensor.
The hilly worlds are scored in the z band from -6 to 3 m (:func:`frame_grid`), as
``bench_ground.py`` and ``ground_rigs.py`` score the hilly world.

Scored: the paper's surface, the segmentation setting (``bench_ground.SEGMENTATION``) with each
coarse slope of :data:`SLOPES` (None: the coarse ground without the slope limit), and any
``--variant``; then the coarse ground's far window at each range and width of bench_ground.py's
far sweep. The slope, and then the far window, are chosen on these frames and on
``kitti_object`` (bench_ground.py's coarse and far sweeps): the least Truck leak here whose flat
recall there stays >= 99 %.

Usage: ``python bench/ground_trucks.py [--worlds 24] [--out bench/results/ground_trucks.json]``
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
from _machine import record_head, write_record  # noqa: I001 (bench/ is the script's folder)
from bench_ground import FAR_RANGES_M, FAR_WINDOWS_M, SEGMENTATION, TALL_Z_BAND_M

REPO = Path(__file__).resolve().parents[1]
TERRAIN_CYCLE = ("flat", "urban", "hilly")
#: Quantiles of KITTI's Truck lengths of at least 8 m that the trucks take, cycled per world.
LENGTH_QUANTILES = (0.05, 0.3, 0.5, 0.7, 0.9, 0.99)
#: The coarse slopes scored in the segmentation setting (None: no slope limit).
SLOPES = (None, 0.1, 0.15, 0.2, 0.3)


def truck_lengths() -> np.ndarray:
    """The label lengths (m) of KITTI's Truck rows at :data:`LENGTH_QUANTILES`, among those of
    at least 8 m."""
    from gadet.datasets.synthetic.kitti_sizes import kitti_size_table

    rows = kitti_size_table().rows_m("Truck")
    long = rows[rows[:, 0] >= 8.0]
    return np.quantile(long[:, 0], LENGTH_QUANTILES)


def _truck(length_m: float, rng: np.random.Generator):
    """A kitti-style truck shape whose label box is ``length_m`` long (width and height drawn
    from KITTI's long trucks)."""
    from gadet.datasets.synthetic.kitti_shapes import draw_paint, kitti_truck_shape
    from gadet.datasets.synthetic.kitti_sizes import kitti_size_table
    from gadet.datasets.synthetic.scene import BOX_MARGIN_M, SEMANTIC

    rows = kitti_size_table().rows_m("Truck")
    w, h = rows[rows[:, 0] >= 8.0][int(rng.integers((rows[:, 0] >= 8.0).sum())), 1:]
    return kitti_truck_shape(length_m - 2 * BOX_MARGIN_M, max(w - 2 * BOX_MARGIN_M, 2.0),
                             max(h - BOX_MARGIN_M, 2.5), paint=draw_paint(rng),
                             semantic=SEMANTIC["Truck"])


def _placements(rng: np.random.Generator, lengths: list[float]) -> list[tuple]:
    """``(s_centre, d, facing, length)`` of the trucks of one world: parked on each side (one
    beside the ego, one ahead) and one in the oncoming lane ahead, 10 to 40 m away."""
    from gadet.datasets.synthetic.scene import EGO_LANE_D_M
    from gadet.datasets.synthetic.terrain import ROAD_EDGE_M

    park = ROAD_EDGE_M - 0.25 - 1.3
    spots = [(float(rng.uniform(-4, 6)), -park, 1.0),       # beside the ego, right
             (float(rng.uniform(18, 30)), park, -1.0),      # ahead, left
             (float(rng.uniform(22, 36)), -EGO_LANE_D_M, -1.0)]  # oncoming lane
    return [(s, d, f, lengths[k % len(lengths)]) for k, (s, d, f) in enumerate(spots)]


def make_frame(seed: int, lengths: list[float]):
    """One frame of a truck-rich world (see the module docstring); a ``Frame`` with labels."""
    from gadet.datasets.frame import Frame, ObjectMeta
    from gadet.datasets.synthetic.drive import ego_pose
    from gadet.datasets.synthetic.scene import (
        Actor,
        World,
        actor_poses,
        actor_primitives,
        make_world,
    )
    from gadet.datasets.synthetic.sensor import Primitives, cast
    from gadet.datasets.synthetic.style import draw_drive_style, kitti_style
    from gadet.datasets.synthetic.terrain import make_terrain

    rng = np.random.default_rng(seed)
    style = kitti_style()
    sensor = draw_drive_style(style, seed=seed, azimuth_steps=2000).sensor
    kind = TERRAIN_CYCLE[seed % len(TERRAIN_CYCLE)]
    terrain = make_terrain(kind, s_min_m=-450.0, s_max_m=450.0, rng=rng)
    world = make_world(terrain, duration_s=0.1, rng=rng, style=style)
    keep = [a for a in world.actors
            if a.name in ("Pedestrian", "Cyclist") or not (-15.0 < a.s0_m < 45.0)]
    trucks = []
    for s, d, facing, length in _placements(rng, lengths):
        shape = _truck(length, rng)
        lo, hi = shape.bounds()
        s_fix = -(lo[0] + hi[0]) / 2 * facing
        trucks.append(Actor(0, "Truck", shape, s + s_fix, d, 0.0, facing))
    actors = tuple(dataclasses.replace(a, track_id=i + 1) for i, a in enumerate(keep + trucks))
    world = World(terrain=terrain, static=world.static, actors=actors,
                  ego_speed_mps=world.ego_speed_mps)
    T = ego_pose(world, 0.0, sensor)
    yaw = float(np.arctan2(T[1, 0], T[0, 0]))
    boxes_world, poses = actor_poses(world, 0.0)
    prims = Primitives.concatenate([world.static, actor_primitives(world, poses)])
    scan = cast(sensor, terrain, prims, origin_world=T[:3, 3], yaw_rad=yaw,
                rng=np.random.default_rng([seed, 0]))
    counts = np.bincount((scan.labels >> 16).astype(np.int64), minlength=len(actors) + 1)[1:]
    seen = np.flatnonzero(counts > 0)
    rel = boxes_world[seen, :3] - T[:3, 3]
    c, sn = np.cos(yaw), np.sin(yaw)
    boxes = boxes_world[seen].copy()
    boxes[:, 0] = c * rel[:, 0] + sn * rel[:, 1]
    boxes[:, 1] = -sn * rel[:, 0] + c * rel[:, 1]
    boxes[:, 2] = rel[:, 2]
    boxes[:, 6] = np.arctan2(np.sin(boxes[:, 6] - yaw), np.cos(boxes[:, 6] - yaw))
    m = len(seen)
    meta = ObjectMeta(truncation=np.zeros(m), occlusion=np.zeros(m, np.int64),
                      alpha_rad=np.zeros(m), bbox_2d=np.zeros((m, 4)), score=np.ones(m),
                      track_id=seen + 1)
    return Frame(points=scan.points, boxes=boxes.astype(np.float32),
                 names=tuple(actors[k].name for k in seen), meta=meta, source="synthetic",
                 drive=f"trucks_{seed}", frame_id=f"{seed:06d}", fov="360",
                 point_labels=scan.labels, extras={"terrain": kind})


def frame_grid(frame):
    """The grid a frame is scored in: the default one, with ``bench_ground.TALL_Z_BAND_M`` as
    its z band in the hilly world, whose road drops below the default band's -3 m within 50 m
    (scored in the default band, nearly all of the segmentation setting's synthetic Truck leaks
    were trucks on that road, the ground around them below the band: BENCHMARKS.md, ground)."""
    from gadet.geometry.grid import BevGrid

    if frame.extras.get("terrain") != "hilly":
        return None
    return BevGrid(z_min_m=TALL_Z_BAND_M[0], z_max_m=TALL_Z_BAND_M[1])


def score_settings(frames, settings: dict[str, dict]) -> dict:
    """Per setting: the pooled :class:`~gadet.datasets.evaluation.ground.GroundScores` of
    ``segment_ground(points, grid, **setting)`` over ``frames`` (each in :func:`frame_grid`) as a
    dict, with ``leak_by_class_and_distance``: ``{class: {distance bin: {rate, called,
    points}}}``."""
    from gadet.datasets.evaluation.ground import GroundScores, frame_truth, score
    from gadet.geometry.ground import segment_ground

    grids = [frame_grid(f) for f in frames]
    truths = [frame_truth(f, g) for f, g in zip(frames, grids, strict=True)]
    out = {}
    for name, kw in settings.items():
        total, joint = GroundScores(), {}
        for f, grid, truth in zip(frames, grids, truths, strict=True):
            labels = segment_ground(f.points, grid, **kw)[1]
            total = total + score(truth, labels)
            for b, (cls, dist) in enumerate(zip(truth.box_names, truth.box_bins, strict=True)):
                high = truth.leak_box == b
                cell = joint.setdefault(cls, {}).setdefault(dist, [0, 0])
                cell[0] += int(np.count_nonzero(high & labels))
                cell[1] += int(np.count_nonzero(high))
        out[name] = total.to_dict()
        out[name]["leak_by_class_and_distance"] = {
            cls: {d: {"rate": c / n if n else None, "called": c, "points": n}
                  for d, (c, n) in sorted(bins.items())} for cls, bins in sorted(joint.items())}
    return out


def _parse_variant(text: str) -> tuple[str, dict]:
    kw = dict(SEGMENTATION)
    for item in text.split(","):
        k, v = item.split("=")
        kw[k] = None if v == "None" else (v == "True" if v in ("True", "False") else float(v))
    return text, kw


def default_settings() -> dict[str, dict]:
    """The paper's surface; the segmentation setting with each slope of :data:`SLOPES` and one
    coarse window everywhere (as the slope was chosen); and the segmentation setting with each
    far window of ``bench_ground.FAR_RANGES_M`` x ``FAR_WINDOWS_M``."""
    out = {"paper": {}}
    for g in SLOPES:
        out[f"segmentation, coarse_slope={g}, one window"] = {
            **SEGMENTATION, "coarse_slope": g, "coarse_far_window_m": None}
    for r in FAR_RANGES_M:
        for w in FAR_WINDOWS_M:
            out[f"segmentation, far window {w} m beyond {r} m"] = {
                **SEGMENTATION, "coarse_far_window_m": w, "coarse_far_range_m": r}
    return out


def _pct(s: dict | None) -> str:
    return "-" if s is None or not s["points"] else f"{100 * s['rate']:.2f} % ({s['called']})"


def _row(name: str, m: dict) -> str:
    cls = m["leak_by_class"]
    truck = m["leak_by_class_and_distance"].get("Truck", {})
    return (f"| {name} | {100 * m['f1']:.2f} | {100 * m['precision']:.2f} | "
            f"{100 * m['recall']:.2f} | {100 * m['leak']:.2f} % | {_pct(cls.get('Truck'))} | "
            f"{_pct(truck.get('20-40 m'))} | {_pct(cls.get('Car'))} | {_pct(cls.get('Van'))} |")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", type=int, default=24, help="frames, one world each")
    parser.add_argument("--seed", type=int, default=100, help="the first world's seed")
    parser.add_argument("--variant", action="append", default=[],
                        help="a segmentation variant, e.g. coarse_slope=0.1")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" /
                        "ground_trucks.json")
    args = parser.parse_args(argv)
    lengths = [float(x) for x in truck_lengths()]
    frames = [make_frame(args.seed + k, [lengths[(3 * k + j) % len(lengths)] for j in range(3)])
              for k in range(args.worlds)]
    settings = default_settings()
    settings.update(_parse_variant(v) for v in args.variant)
    scores = score_settings(frames, settings)
    trucks = sum(n == "Truck" for f in frames for n in f.names)
    report = {
        **record_head("ground_trucks", argv),
        "worlds": args.worlds, "first_seed": args.seed, "truck_lengths_m": lengths,
        "trucks_seen": trucks, "settings": settings, "scores": scores,
    }
    lines = [f"{args.worlds} worlds, {trucks} trucks seen, lengths "
             + ", ".join(f"{x:.2f}" for x in lengths) + " m", "",
             "| setting | F1 | precision | recall | leak | Truck | Truck 20-40 m | Car | Van |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    lines += [_row(k, v) for k, v in scores.items()]
    report["markdown"] = "\n".join(lines)
    write_record(args.out, report)
    return report


if __name__ == "__main__":
    main()
