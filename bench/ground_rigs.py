#!/usr/bin/env python
"""Ground quality on every simulated sensor and rig, and what no height tolerance can resolve.

The worlds and rigs of ``bench/bench_ground_scaling.py`` (hilly seed 0, urban seed 1; each
catalogue sensor alone and the rigs of ``configs/rigs/``), one frame each. The region of interest
is the default grid's, except its z band in the hilly world: there the road drops below the
default band's -3 m within 50 m of the sensor, and a point outside the band cannot be called
ground, so the band is ``bench_ground.TALL_Z_BAND_M`` (-6 to 3 m), as ``bench_ground.py``'s
sweep of that world has it. A sparse lidar loses more of its ground that way (the far rings are
a larger share of its ground points): with the default band the hilly VLP-16's F1 is 3.1 points
below the HDL-64E's, with the tall one 1.9 (the record of 2026-12-22). Per rig:

- precision, recall and F1 of the ground class (the grid's x/y region) and the leak, for the
  paper's surface, the segmentation setting without the coarse ground's slope limit and far
  window (``coarse_slope=None``, ``coarse_far_window_m=None``), with the slope but one window
  (the setting before), and the segmentation setting (``bench_ground.SEGMENTATION``);
- the **true-ground bound**: the same scores for the labels ``z <= true ground + 0.25 m``, the
  true ground being the simulator's terrain under each point. No method that calls ground what
  lies within the 0.25 m tolerance of its surface does better, however exact its surface: what
  is left is labelled objects within 0.25 m of the ground (the foot of walls, kerb-high
  vegetation, tyres);
- the segmentation setting's false positives by their height above the true ground (within
  the tolerance, or above it: a surface that rides on the object) and by class;
- for each spinning sensor but the HDL-64E, the segmentation setting with its far window begun
  at the sensor's own ring spacing (:func:`ring_spacing_far_range_m`; tried, not the default):
  the setting begins it at 32 m, where the HDL-64E's rings lie about 3.3 m apart on flat ground.

The terrain is drawn again from the drive's seed, as ``simulate_drive`` draws it first; the
labelled ground points must lie on it (median distance <= 2 cm), or the script stops.

Usage: ``python bench/ground_rigs.py [--out bench/results/ground_rigs.json]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _machine import record_head, write_record  # noqa: I001 (bench/ is the script's folder)
from bench_ground import SEGMENTATION, TALL_Z_BAND_M

REPO = Path(__file__).resolve().parents[1]
RIGS = REPO / "configs" / "rigs"
#: (terrain, seed, z band of the region of interest in metres; None: the default grid's)
WORLDS = (("hilly", 0, TALL_Z_BAND_M), ("urban", 1, None))
SENSORS = ("hdl64e", "vlp16", "vlp32c", "os1_128", "livox_mid40")
RIG_FILES = ("two_vlp32c_roof", "hdl64_plus_4_vlp16", "three_livox_front")
TOLERANCE_M = 0.25
#: Heights above the true ground (m) of the false positives' bins.
FP_HEIGHT_BINS_M = (0.25, 0.5)
#: SemanticKITTI classes grouped for the false positives.
CLASS_GROUPS = {"building": (50,), "vegetation": (70, 71), "vehicle": (10, 11, 13, 15, 16, 18, 20),
                "person": (30, 31, 32), "other": ()}
SETTINGS = {"paper": {}, "segmentation, no slope": {**SEGMENTATION, "coarse_slope": None,
                                                     "coarse_far_window_m": None},
            "segmentation, one window": {**SEGMENTATION, "coarse_far_window_m": None},
            "segmentation": dict(SEGMENTATION)}
#: The sensor whose ring spacing at the far window's range (32 m) the other sensors' far windows
#: are matched to.
REFERENCE_SENSOR = "hdl64e"


def true_ground_height(frame, kind: str, seed: int) -> np.ndarray:
    """(N,) float64: each point's height above the simulator's terrain, metres."""
    from gadet.datasets.semantickitti import is_ground_label
    from gadet.datasets.synthetic.terrain import make_terrain

    duration = 0.1  # one frame at 10 Hz, as simulate_drive sizes its terrain
    terrain = make_terrain(kind, s_min_m=-450.0, s_max_m=14.0 * duration + 450.0,
                           rng=np.random.default_rng(seed))
    T = frame.extras["T_world_lidar"]
    w = frame.points[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    h = w[:, 2] - terrain.height(w[:, 0], w[:, 1])
    ground = is_ground_label(frame.point_labels)
    if not np.median(np.abs(h[ground])) <= 0.02:
        raise RuntimeError(f"{kind} seed {seed}: the labelled ground is not on the terrain drawn "
                           "again (the simulator's draw order changed?)")
    return h


def _scores(pred, ground, region, leak) -> dict:
    tp = int(np.count_nonzero(pred & ground & region))
    fp = int(np.count_nonzero(pred & ~ground & region))
    fn = int(np.count_nonzero(~pred & ground & region))
    return {"precision": tp / (tp + fp) if tp + fp else None,
            "recall": tp / (tp + fn) if tp + fn else None,
            "f1": 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else None,
            "tp": tp, "fp": fp, "fn": fn,
            "leak": float(np.mean(pred[leak])) if leak.any() else None}


def _false_positives(fp, height, cls) -> dict:
    edges = (-np.inf, *FP_HEIGHT_BINS_M, np.inf)
    names = [f"<= {FP_HEIGHT_BINS_M[0]} m", *(f"{a}-{b} m" for a, b in
                                               zip(FP_HEIGHT_BINS_M[:-1], FP_HEIGHT_BINS_M[1:],
                                                   strict=True)), f"> {FP_HEIGHT_BINS_M[-1]} m"]
    by_height = {n: int(np.count_nonzero(fp & (height > lo) & (height <= hi)))
                 for n, lo, hi in zip(names, edges[:-1], edges[1:], strict=True)}
    known = np.zeros(len(cls), bool)
    by_class = {}
    for name, ids in CLASS_GROUPS.items():
        m = np.isin(cls, ids) if ids else ~known
        known |= m
        by_class[name] = {"all": int(np.count_nonzero(fp & m)),
                          "above tolerance": int(np.count_nonzero(fp & m & (height > TOLERANCE_M)))}
    return {"by_height_above_true_ground": by_height, "by_class": by_class}


def ring_ranges_m(elevation_rad: np.ndarray, height_m: float) -> np.ndarray:
    """(R,) float64: where each downward beam of a level spinning lidar ``height_m`` above flat
    ground meets it (BEV range, metres), nearest first."""
    down = np.asarray(elevation_rad, np.float64)
    down = down[down < 0]
    return np.sort(height_m / np.tan(-down))


def ring_gap_m(elevation_rad: np.ndarray, height_m: float, range_m: float) -> float:
    """The distance between the two rings on either side of ``range_m`` (metres)."""
    r = ring_ranges_m(elevation_rad, height_m)
    k = int(np.searchsorted(r, range_m))
    if not 0 < k < len(r):
        raise ValueError(f"no ring on both sides of {range_m} m")
    return float(r[k] - r[k - 1])


def ring_spacing_far_range_m(elevation_rad: np.ndarray, height_m: float,
                             gap_m: float) -> float | None:
    """The range of the nearest ring whose gap to the next is at least ``gap_m`` (metres), or
    None when no gap is that wide."""
    r = ring_ranges_m(elevation_rad, height_m)
    wide = np.flatnonzero(np.diff(r) >= gap_m)
    return float(r[wide[0]]) if len(wide) else None


def ring_spacing_ranges() -> dict[str, float]:
    """Each spinning catalogue sensor's (not the reference's) :func:`ring_spacing_far_range_m`
    for the reference sensor's ring gap at ``DEFAULT_COARSE_FAR_RANGE_M``."""
    from gadet.datasets.synthetic.sensor import RotatingLidar
    from gadet.datasets.synthetic.sensors import make_sensor
    from gadet.geometry.coarse_ground import DEFAULT_COARSE_FAR_RANGE_M

    ref = make_sensor(REFERENCE_SENSOR)
    gap = ring_gap_m(ref.elevation_rad, ref.height_m, DEFAULT_COARSE_FAR_RANGE_M)
    out = {}
    for name in SENSORS:
        sensor = make_sensor(name)
        if name != REFERENCE_SENSOR and isinstance(sensor, RotatingLidar):
            r = ring_spacing_far_range_m(sensor.elevation_rad, sensor.height_m, gap)
            if r is not None:
                out[name] = r
    return out


def evaluate_rig(frame, kind: str, seed: int, z_band=None, far_range_m=None) -> dict:
    from gadet.datasets.evaluation.ground import evaluation_region_mask, leak_mask
    from gadet.datasets.semantickitti import is_ground_label, semantic_class
    from gadet.geometry.grid import BevGrid
    from gadet.geometry.ground import segment_ground

    grid = None if z_band is None else BevGrid(z_min_m=z_band[0], z_max_m=z_band[1])

    height = true_ground_height(frame, kind, seed)
    ground = is_ground_label(frame.point_labels)
    region = evaluation_region_mask(frame.points)
    leak = leak_mask(frame.points, frame.boxes)
    out = {"points": len(frame.points), "z_band_m": None if z_band is None else list(z_band),
           "settings": {}}
    for name, kw in SETTINGS.items():
        pred = segment_ground(frame.points, grid, **kw)[1]
        out["settings"][name] = _scores(pred, ground, region, leak)
        if name == "segmentation":
            out["false_positives"] = _false_positives(pred & ~ground & region, height,
                                                      semantic_class(frame.point_labels))
    if z_band is not None:  # what the default band gives, for the record
        pred = segment_ground(frame.points, **SETTINGS["segmentation"])[1]
        out["segmentation, default z band"] = _scores(pred, ground, region, leak)
    if far_range_m is not None:  # tried, not the default
        pred = segment_ground(frame.points, grid, **SETTINGS["segmentation"],
                              coarse_far_range_m=far_range_m)[1]
        out["segmentation, far window at ring spacing"] = {
            "coarse_far_range_m": far_range_m, **_scores(pred, ground, region, leak)}
    out["true_ground_bound"] = _scores(height <= TOLERANCE_M, ground, region, leak)
    return out


def _frames():
    from gadet.datasets.synthetic.drive import simulate_drive
    from gadet.datasets.synthetic.rig import load_rig, single_sensor_rig

    rigs = {s: single_sensor_rig(s) for s in SENSORS}
    rigs.update({r: load_rig(RIGS / f"{r}.yaml") for r in RIG_FILES})
    for kind, seed, band in WORLDS:
        for name, rig in rigs.items():
            frame = simulate_drive(terrain=kind, n_frames=1, seed=seed, rig=rig)[0]
            yield kind, seed, band, name, frame


def markdown(rows: dict) -> str:
    def f(v):
        return "-" if v is None else f"{100 * v:.1f}"

    def delta(key, r):
        ref = rows.get(key.split("/")[0] + "/hdl64e")
        if ref is None:
            return "-"
        gap = r["settings"]["segmentation"]["f1"] - ref["settings"]["segmentation"]["f1"]
        return f"{100 * gap:+.1f}"

    lines = ["| world / rig | z band (m) | paper F1 | seg., no slope F1 | seg., one window F1 | "
             "seg. F1 (P) | seg. F1 against the HDL-64E's | seg. F1, default z band | "
             "true-ground bound F1 (P) | seg. FP within 0.25 m of the true ground | above | "
             "seg. F1, far window at the ring spacing (from) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for key, r in rows.items():
        s = r["settings"]
        fp = r["false_positives"]["by_height_above_true_ground"]
        within = fp[f"<= {FP_HEIGHT_BINS_M[0]} m"]
        z = r["z_band_m"]
        band = "default" if z is None else f"{z[0]:g} to {z[1]:g}"
        default_band = r.get("segmentation, default z band", {}).get("f1")
        ring = r.get("segmentation, far window at ring spacing")
        ring = "-" if ring is None else f"{f(ring['f1'])} ({ring['coarse_far_range_m']:.1f} m)"
        lines.append(
            f"| {key} | {band} | {f(s['paper']['f1'])} | {f(s['segmentation, no slope']['f1'])} | "
            f"{f(s['segmentation, one window']['f1'])} | "
            f"{f(s['segmentation']['f1'])} ({f(s['segmentation']['precision'])}) | "
            f"{delta(key, r)} | {f(default_band)} | "
            f"{f(r['true_ground_bound']['f1'])} ({f(r['true_ground_bound']['precision'])}) | "
            f"{within:,} | {sum(fp.values()) - within:,} | {ring} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" /
                        "ground_rigs.json")
    args = parser.parse_args(argv)
    ring_ranges = ring_spacing_ranges()
    rows = {f"{kind}/{name}": evaluate_rig(frame, kind, seed, band, ring_ranges.get(name))
            for kind, seed, band, name, frame in _frames()}
    report = {**record_head("ground_rigs", argv), "tolerance_m": TOLERANCE_M,
              "settings": SETTINGS, "ring_spacing_far_range_m": ring_ranges, "rigs": rows,
              "markdown": markdown(rows)}
    write_record(args.out, report)
    return report


if __name__ == "__main__":
    main()
