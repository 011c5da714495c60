#!/usr/bin/env python
"""Ground cost against points per frame, and ground quality on every simulated sensor and rig.

Three ground methods run in one process, pinned to one core (``os.sched_setaffinity``, the same
as ``taskset -c 1``), their calls interleaved method by method and cloud by cloud within every
repeat (the order turned at every repeat), so that the shared machine's swings in speed hit
every method and every size alike:

- ``ground_surface``: :func:`gadet.geometry.ground.segment_ground` (surface and labels in one
  pass, the default window and tolerance);
- ``naive``: the textbook numpy/scipy surface of ``bench/_reference.py`` (``naive_segment``);
- ``patchworkpp``: Patchwork++ (PyPI ``pypatchworkpp``, its default parameters, sensor height
  1.723 m; the vehicle frame's origin sits 1.73 m above the road, so the height matches).

Frames:

- ``kitti``: the 19 real KITTI object sweeps (``kitti_object`` and ``kitti_object_extra``,
  full 360 deg) merged into clouds of 30k to 480k points: below one sweep, a seeded random
  subset of sweep 000000; above, whole sweeps concatenated, sweep ``j`` shifted by
  ``(0.05 j, 0.03 j, 0)`` m, its labelled boxes with it, cut to the size.
- ``sim``: one simulated world per terrain (``hilly`` seed 0, ``urban`` seed 1) rendered by
  each catalogue sensor alone and by the rigs of ``configs/rigs/`` (the same world for each,
  by construction). In the hilly world each rig drives 3 frames, and the clouds of 1, 2 and 3
  consecutive frames merged (each brought into frame 0's vehicle frame) give each rig three
  sizes for its own fit, up to about 570k points for the HDL-64E + 4 VLP-16 rig. Quality is
  scored on single frames only (objects move between frames), and for the ground surface's
  segmentation setting too (``bench_ground.SEGMENTATION``: pit fill and coarse ground; quality
  only, not timed).

Recorded per method: the median time per frame (of ``--repeats`` calls), both wall time and
the thread's CPU time (``time.thread_time``: on a shared machine the wall time also counts
the slices other processes took from the pinned core, the CPU time does not; the tables quote
CPU time), the linear fit ``ms = fixed + slope * N`` over each frame set and over each rig's
three sizes (fixed cost in ms, cost per point in ns), the slope between the 120k and 480k KITTI
clouds and the growth from 30k to 480k; on the simulated
frames (per-point labels) precision, recall and F1 of the ground class over the points of the
grid's x/y region (100 x 60 m) and the leak (share of the points high inside an object, more
than 0.3 m above its box's bottom, called ground); on merged rigs also the recall of each
sensor's own ground points. Nothing is tuned per rig: Patchwork++ assumes one sensor at the
origin, and what it does on merged clouds is what is recorded.

Usage: ``.venv/bin/python bench/bench_ground_scaling.py [--repeats 5] [--out PATH]
[--bev-png PATH]`` (writes ``bench/results/ground_scaling.json`` and prints the markdown tables;
``--bev-png`` also saves a bird's-eye view of the hilly HDL-64E + 4 VLP-16 frame: each sensor's
points, and the ground surface's heights).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _machine import machine  # noqa: E402  (bench/ is the script's folder, on sys.path)
from _reference import naive_segment  # noqa: E402
from _timing import pin_one_core  # noqa: E402
from bench_ground import SEGMENTATION  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
KITTI_ROOTS = (DATA / "kitti_object", DATA / "kitti_object_extra")
RIGS = REPO / "configs" / "rigs"
KITTI_SIZES = (30_000, 60_000, 120_000, 240_000, 480_000)
SWEEP_OFFSET_M = (0.05, 0.03, 0.0)
WORLDS = (("hilly", 0), ("urban", 1))
SENSORS = ("hdl64e", "vlp16", "vlp32c", "os1_128", "livox_mid40")
RIG_FILES = ("two_vlp32c_roof", "hdl64_plus_4_vlp16", "three_livox_front")
METHODS = ("ground_surface", "naive", "patchworkpp")


def make_methods() -> dict:
    from gadet.datasets.evaluation.ground_methods import make_method, patchworkpp_available
    from gadet.geometry.ground import DEFAULT_TOLERANCE_M, DEFAULT_WINDOW_M, segment_ground

    methods = {
        "ground_surface": lambda p: segment_ground(p)[1],
        "naive": lambda p: naive_segment(p, window_m=DEFAULT_WINDOW_M,
                                         tolerance_m=DEFAULT_TOLERANCE_M),
    }
    available, why = patchworkpp_available()
    if not available:
        print(f"patchworkpp skipped: {why} (pip install 'gadet-datasets[patchwork]')",
              file=sys.stderr)
        return methods
    methods["patchworkpp"] = make_method("patchworkpp")
    return methods


# ----------------------------------------------------------------------------- frames


def kitti_clouds() -> list[dict]:
    """The merged real clouds, each ``{"name", "points" (N, 4) float32, "boxes" (M, 7)}``."""
    from gadet.datasets.kitti.object import KittiObjectDataset

    sweeps = []
    for root in KITTI_ROOTS:
        ds = KittiObjectDataset(root, crop_fov=False)
        sweeps += [ds[i] for i in range(len(ds))]
    rng = np.random.default_rng(0)
    clouds = []
    for n in KITTI_SIZES:
        if n <= len(sweeps[0].points):
            pick = np.sort(rng.choice(len(sweeps[0].points), n, replace=False))
            pts, boxes = sweeps[0].points[pick], sweeps[0].boxes
        else:
            parts, box_parts, total, j = [], [], 0, 0
            while total < n:
                off = np.asarray(SWEEP_OFFSET_M, np.float32) * j
                p = sweeps[j % len(sweeps)].points.copy()
                p[:, :3] += off
                b = sweeps[j % len(sweeps)].boxes.astype(np.float64).copy()
                b[:, :3] += off
                parts.append(p)
                box_parts.append(b)
                total += len(p)
                j += 1
            pts, boxes = np.concatenate(parts)[:n], np.concatenate(box_parts)
        clouds.append({"name": f"kitti_{n // 1000}k", "points": np.ascontiguousarray(pts),
                       "boxes": boxes, "labels": None, "sensor": None})
    return clouds


def _merge(frames) -> dict:
    """The frames' points in frame 0's vehicle frame, with their labels and sensor ids."""
    T0_inv = np.linalg.inv(frames[0].extras["T_world_lidar"])
    parts = []
    for f in frames:
        T = T0_inv @ f.extras["T_world_lidar"]
        p = f.points.copy()
        p[:, :3] = (p[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
        parts.append(p)
    return {"points": np.concatenate(parts),
            "labels": np.concatenate([f.point_labels for f in frames]),
            "sensor": np.concatenate([f.extras["point_sensor"] for f in frames]),
            "boxes": frames[0].boxes}


def sim_clouds() -> list[dict]:
    """Every sensor and rig over the same worlds, with per-point labels and sensor ids."""
    from gadet.datasets.synthetic.drive import simulate_drive
    from gadet.datasets.synthetic.rig import load_rig, single_sensor_rig

    rigs = {s: single_sensor_rig(s) for s in SENSORS}
    rigs.update({r: load_rig(RIGS / f"{r}.yaml") for r in RIG_FILES})
    clouds = []
    for terrain, seed in WORLDS:
        n_frames = 3 if terrain == "hilly" else 1
        for name, rig in rigs.items():
            frames = simulate_drive(terrain=terrain, n_frames=n_frames, seed=seed, rig=rig)
            for k in range(1, n_frames + 1):
                suffix = "" if k == 1 else f" x{k}"
                clouds.append({"name": f"{terrain}/{name}{suffix}", "rig": name,
                               "terrain": terrain, "sweeps": k, **_merge(frames[:k])})
            print(f"  simulated {terrain}/{name}: "
                  f"{[len(c['points']) for c in clouds[-n_frames:]]} points", file=sys.stderr)
    return clouds


# ----------------------------------------------------------------------------- timing


def time_interleaved(methods: dict, clouds: list[dict], repeats: int) -> dict:
    """Per method, the median ms per cloud (wall and thread CPU), calls interleaved.

    Each repeat goes over every cloud, and on each cloud over every method (the order turned
    at every repeat and cloud), so that a burst of load on the shared machine reaches all
    sizes and methods alike instead of one cloud's repeats.
    """
    names = list(methods)
    for c in clouds:
        for m in names:
            methods[m](c["points"])  # warm: compiled kernels, buffers
    w = [{m: [] for m in names} for _ in clouds]
    u = [{m: [] for m in names} for _ in clouds]
    for r in range(repeats):
        for i, c in enumerate(clouds):
            p = c["points"]
            turn = (r + i) % len(names)
            for m in names[turn:] + names[:turn]:
                c0, w0 = time.thread_time(), time.perf_counter()
                methods[m](p)
                w[i][m].append((time.perf_counter() - w0) * 1e3)
                u[i][m].append((time.thread_time() - c0) * 1e3)
    return {"wall_ms": {m: [float(np.median(x[m])) for x in w] for m in names},
            "cpu_ms": {m: [float(np.median(x[m])) for x in u] for m in names}}


def linear_fit(n_points, ms) -> dict:
    """``ms = fixed_ms + ns_per_point * N / 1e6`` by least squares."""
    slope, intercept = np.polyfit(np.asarray(n_points, float), np.asarray(ms, float), 1)
    return {"fixed_ms": float(intercept), "ns_per_point": float(slope * 1e6)}


# ----------------------------------------------------------------------------- quality


def quality(c: dict, pred: np.ndarray) -> dict:
    """Precision, recall, F1 over the grid's x/y region, the leak, and per-sensor recall."""
    from gadet.datasets.evaluation.ground import evaluation_region_mask, leak_mask
    from gadet.datasets.semantickitti import is_ground_label

    p = c["points"]
    if c.get("sweeps", 1) > 1:
        return {}
    region = evaluation_region_mask(p)
    leak = leak_mask(p, c["boxes"]) if len(c["boxes"]) else np.zeros(len(p), bool)
    out = {"leak_pct": 100.0 * float(pred[leak].mean()) if leak.any() else None,
           "leak_points": int(leak.sum())}
    if c.get("labels") is None:
        return out
    truth = is_ground_label(c["labels"])
    t, q = truth[region], pred[region]
    tp, fp, fn = int((t & q).sum()), int((~t & q).sum()), int((t & ~q).sum())
    prec = tp / (tp + fp) if tp + fp else 0.0
    rec = tp / (tp + fn) if tp + fn else 0.0
    out.update(precision_pct=100 * prec, recall_pct=100 * rec,
               f1_pct=200 * prec * rec / (prec + rec) if prec + rec else 0.0)
    sid = c.get("sensor")
    if sid is not None and sid.max() > 0:
        out["recall_pct_by_sensor"] = {
            int(k): 100.0 * float(q[(sid[region] == k) & t].mean())
            for k in np.unique(sid) if ((sid[region] == k) & t).any()}
    return out


# ----------------------------------------------------------------------------- report


def fit_by_rig(frames: list[dict], methods: list[str]) -> dict:
    """Per rig, the fit of CPU ms over its hilly clouds of 1, 2 and 3 sweeps."""
    out = {}
    for rig in dict.fromkeys(f["rig"] for f in frames):
        rows = [f for f in frames if f["rig"] == rig and f["terrain"] == "hilly"]
        if len(rows) < 2:
            continue
        n = [f["n_points"] for f in rows]
        out[rig] = {"n_points": n, **{m: linear_fit(n, [f["cpu_ms"][m] for f in rows])
                                      for m in methods}}
    return out


def markdown(result: dict) -> str:
    methods = result["methods"]
    kit = result["kitti"]
    lines = ["| points per frame | " + " | ".join(f"{n // 1000}k" for n in kit["n_points"])
             + " | growth 30k -> 480k | ns/point 120k -> 480k | fit: fixed ms | fit: ns/point |",
             "|---|" + "---:|" * (len(kit["n_points"]) + 4)]
    for m in methods:
        ms = kit["cpu_ms"][m]
        lines.append(f"| {m}, ms | " + " | ".join(f"{v:.2f}" for v in ms)
                     + f" | {ms[-1] / ms[0]:.1f}x | {kit['ns_per_point_120k_480k'][m]:.2f} | "
                     f"{kit['fit'][m]['fixed_ms']:.2f} | {kit['fit'][m]['ns_per_point']:.2f} |")
    ratio = kit["patchworkpp_over_surface_480k"]
    if ratio is not None:
        lines.append(f"\nPatchwork++ / ground surface at 480k: {ratio:.1f}x (CPU time, same "
                     "run).")
    lines += ["", "| world / rig | points | " + " | ".join(
        f"{m} ms | {m} F1 | {m} recall | {m} leak" for m in methods) + " |",
        "|---|---:|" + "---:|" * (4 * len(methods))]
    for row in result["sim"]["frames"]:
        if row["sweeps"] > 1:
            continue
        cells = [row["name"], str(row["n_points"])]
        for m in methods:
            q = row["quality"][m]
            leak = "-" if q["leak_pct"] is None else f"{q['leak_pct']:.2f} %"
            cells += [f"{row['cpu_ms'][m]:.2f}", f"{q['f1_pct']:.1f}",
                      f"{q['recall_pct']:.1f}", leak]
        lines.append("| " + " | ".join(cells) + " |")
    seg = {row["name"]: row["quality"] for row in result["sim"]["segmentation_quality"]}
    lines += ["", "Quality only, the ground surface's segmentation setting "
              f"({', '.join(f'{k}={v}' for k, v in SEGMENTATION.items())}) beside its default:",
              "", "| world / rig | default F1 | segmentation F1 | precision | recall | leak |",
              "|---|---:|---:|---:|---:|---:|"]
    for row in result["sim"]["frames"]:
        if row["sweeps"] == 1:
            q = seg[row["name"]]
            leak = "-" if q["leak_pct"] is None else f"{q['leak_pct']:.2f} %"
            lines.append(f"| {row['name']} | {row['quality']['ground_surface']['f1_pct']:.1f} | "
                         f"{q['f1_pct']:.1f} | {q['precision_pct']:.1f} | "
                         f"{q['recall_pct']:.1f} | {leak} |")
    fit = result["sim"]["fit"]
    lines.append("\nAll simulated clouds, linear fit of CPU ms: " + "; ".join(
        f"{m} {fit[m]['fixed_ms']:.2f} ms + {fit[m]['ns_per_point']:.2f} ns/point"
        for m in methods) + ".")
    lines += ["", "| rig (hilly, 1-3 sweeps) | points | " + " | ".join(
        f"{m} fixed ms | {m} ns/point" for m in methods) + " |",
        "|---|---|" + "---:|" * (2 * len(methods))]
    for rig, f in result["sim"]["fit_by_rig"].items():
        lines.append(f"| {rig} | {f['n_points'][0] // 1000}k-{f['n_points'][-1] // 1000}k | "
                     + " | ".join(f"{f[m]['fixed_ms']:.2f} | {f[m]['ns_per_point']:.2f}"
                                  for m in methods) + " |")
    per_sensor = [(row["name"], m, row["quality"][m]["recall_pct_by_sensor"])
                  for row in result["sim"]["frames"] if row["sweeps"] == 1 for m in methods
                  if "recall_pct_by_sensor" in row["quality"][m]]
    if per_sensor:
        lines += ["", "| merged rig | method | ground recall by sensor id (%) |", "|---|---|---|"]
        lines += [f"| {n} | {m} | " + ", ".join(f"{k}: {v:.1f}" for k, v in r.items()) + " |"
                  for n, m, r in per_sensor]
    return "\n".join(lines)


def save_bev(c: dict, path: Path) -> None:
    """Two panels: the cloud's points coloured by sensor id, and the ground surface's height."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gadet.geometry.ground import estimate_ground_surface

    surface = estimate_ground_surface(c["points"])
    g = surface.grid
    fig, axes = plt.subplots(1, 2, figsize=(14, 6.2), constrained_layout=True)
    p, sid = c["points"], c["sensor"]
    inside = (np.abs(p[:, 0]) < 50) & (np.abs(p[:, 1]) < 30)
    for k in np.unique(sid):
        m = inside & (sid == k)
        axes[0].scatter(p[m, 0], p[m, 1], s=0.2, label=f"sensor {k} ({m.sum()} points)")
    axes[0].legend(markerscale=20, loc="upper right", fontsize=8)
    axes[0].set_title(f"{c['name']}: points by sensor")
    im = axes[1].imshow(surface.height.T, origin="lower", cmap="terrain",
                        extent=(g.x_min_m, g.x_max_m, g.y_min_m, g.y_max_m))
    fig.colorbar(im, ax=axes[1], label="ground height (m, vehicle frame)")
    axes[1].set_title("ground surface (cells with points)")
    for ax in axes:
        ax.set_xlim(-50, 50)
        ax.set_ylim(-30, 30)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "ground_scaling.json")
    ap.add_argument("--bev-png", type=Path, default=None)
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    core = pin_one_core()
    methods = make_methods()
    print("loading KITTI sweeps and simulating the rigs ...", file=sys.stderr)
    kitti = kitti_clouds()
    sim = sim_clouds()
    print("timing ...", file=sys.stderr)
    tk = time_interleaved(methods, kitti, args.repeats)
    ts = time_interleaved(methods, sim, args.repeats)
    n_k = [len(c["points"]) for c in kitti]
    n_s = [len(c["points"]) for c in sim]
    i120, i480 = n_k.index(120_000), n_k.index(480_000)
    kit = {
        "n_points": n_k, **tk,
        "fit": {m: linear_fit(n_k, tk["cpu_ms"][m]) for m in methods},
        "fit_wall": {m: linear_fit(n_k, tk["wall_ms"][m]) for m in methods},
        "ns_per_point_120k_480k": {
            m: (tk["cpu_ms"][m][i480] - tk["cpu_ms"][m][i120]) / (n_k[i480] - n_k[i120]) * 1e6
            for m in methods},
        "leak_pct": {m: [quality(c, methods[m](c["points"]))["leak_pct"] for c in kitti]
                     for m in methods},
        "patchworkpp_over_surface_480k": (
            tk["cpu_ms"]["patchworkpp"][i480] / tk["cpu_ms"]["ground_surface"][i480]
            if "patchworkpp" in methods else None),
    }
    frames = []
    for i, c in enumerate(sim):
        frames.append({
            "name": c["name"], "rig": c["rig"], "terrain": c["terrain"], "sweeps": c["sweeps"],
            "n_points": len(c["points"]), "sensors": int(c["sensor"].max()) + 1,
            "wall_ms": {m: ts["wall_ms"][m][i] for m in methods},
            "cpu_ms": {m: ts["cpu_ms"][m][i] for m in methods},
            "quality": {m: quality(c, methods[m](c["points"])) for m in methods},
        })
    from gadet.geometry.ground import segment_ground

    seg_quality = [{"name": c["name"], "setting": SEGMENTATION,
                    "quality": quality(c, segment_ground(c["points"], **SEGMENTATION)[1])}
                   for c in sim if c["sweeps"] == 1]
    result = {
        "benchmark": "bench/bench_ground_scaling.py",
        "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": machine(pinned_core=core, threads=1),
        "repeats": args.repeats, "methods": list(methods),
        "kitti": kit,
        "sim": {"frames": frames, "fit": {m: linear_fit(n_s, ts["cpu_ms"][m]) for m in methods},
                "fit_by_rig": fit_by_rig(frames, list(methods)),
                "segmentation_quality": seg_quality},
        "run_s": round(time.perf_counter() - t_start, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(markdown(result))
    if args.bev_png is not None:
        save_bev(next(c for c in sim if c["name"] == "hilly/hdl64_plus_4_vlp16"), args.bev_png)
        print(f"saved {args.bev_png}", file=sys.stderr)
    print(f"\nwrote {args.out} in {result['run_s']} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
