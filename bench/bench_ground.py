#!/usr/bin/env python
"""Ground benchmark: the local ground surface against a RANSAC plane and Patchwork++ (issue 4).

Runs ``gadet.datasets.ground_benchmark.run_benchmark`` on the 9 real KITTI object frames of
``../shared/data/kitti_object`` (full 360-degree sweeps) and on a small synthetic hilly world
simulated into a temporary folder (2 drives x 5 frames, ``gadet.datasets.synthetic``), several
timing runs each, then records medians, spread, the issue's targets and whether they are met in
``bench/results/ground.json`` and ``ground.md``. It also records, to read the timings against:

- a naive numpy/scipy surface (``np.maximum.at`` on float32, ``scipy.ndimage.minimum_filter``)
  on the same frames, the issue's reference point (about 14 ms "here");
- the minor page faults per surface call (the VM charges heavily for them);
- the machine's load average before and after (the CPUs may be shared);
- window and tolerance sweeps of the surface (metrics only), for the trade-off behind the
  defaults in ``gadet.geometry.ground``;
- per-class false positives and negatives on the synthetic world, to see where F1 is lost.

Targets (issue 4, "Must show"): on the 9 KITTI frames, the surface <= 2 ms/frame median on one
core, leak <= 0.5 %, flat recall >= 99 %; on the synthetic hilly world, the surface's F1 >=
Patchwork++'s + 2 points and >= the RANSAC plane's + 15 points. They are checked for the
surface's default (the paper's method: 1.9 m window) and for its segmentation setting
(``SEGMENTATION``: 1.7 m window with the height map's pits filled).

Usage: ``.venv/bin/python bench/bench_ground.py [--runs 3] [--repeats 5] [--out PATH]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _machine import machine  # noqa: E402  (bench/ is the script's folder, on sys.path)
from _reference import naive_segment  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
KITTI_OBJECT = DATA / "kitti_object"
SYNTHETIC = {"terrain": "hilly", "drives": 2, "frames": 5, "seed": 0}
WINDOWS_M = (1.5, 1.9, 2.5, 3.0)
TOLERANCES_M = (0.15, 0.25, 0.35)
TALL_Z_BAND_M = (-6.0, 3.0)  # the hilly road drops below the default band's -3 m within 50 m
#: The surface's segmentation setting (gadet.geometry.ground.DEFAULT_FILL_PITS): pits narrower
#: than 3 cells filled, 1.7 m window. The default (1.9 m, no fill) is the paper's method.
SEGMENTATION = {"window_m": 1.7, "fill_pits": True}


def _spread(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()),
            "values": [float(x) for x in v]}


def _timing_runs(frames, runs: int, repeats: int, source: str, **kw) -> tuple[dict, dict]:
    """``runs`` whole benchmark runs; the first run's metrics, every run's medians.

    ``kw`` goes to ``run_benchmark`` (methods, the surface's window and pit fill)."""
    from gadet.datasets.ground_benchmark import run_benchmark

    first, medians, cpu = None, {}, {}
    for _ in range(runs):
        result = run_benchmark(frames, repeats=repeats, source=source, total=len(frames), **kw)
        d = result.to_dict()
        if first is None:
            first = d
        for name, m in d["methods"].items():
            if not m.get("skipped"):
                medians.setdefault(name, []).append(m["ms_per_frame_median"])
                cpu.setdefault(name, []).append(m["cpu_ms_per_frame_median"])
    timing = {name: {**_spread(v), "cpu_ms": _spread(cpu[name])} for name, v in medians.items()}
    return first, timing


def _reference(fns: dict, frames, repeats: int) -> dict:
    """Per function: median over frames of the median of ``repeats`` calls (wall and CPU ms),
    the calls of the functions interleaved, and the minor page faults per call."""
    for fn in fns.values():
        fn(frames[0].points)
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    faults = dict.fromkeys(fns, 0)
    for f in frames:
        w = {k: [] for k in fns}
        c = {k: [] for k in fns}
        for _ in range(repeats):
            for k, fn in fns.items():
                f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
                c0, w0 = time.thread_time(), time.perf_counter()
                fn(f.points)
                w[k].append((time.perf_counter() - w0) * 1e3)
                c[k].append((time.thread_time() - c0) * 1e3)
                faults[k] += resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
        for k in fns:
            wall[k].append(float(np.median(w[k])))
            cpu[k].append(float(np.median(c[k])))
    calls = len(frames) * repeats
    return {k: {"ms_per_frame_median": float(np.median(wall[k])),
                "cpu_ms_per_frame_median": float(np.median(cpu[k])),
                "minor_page_faults_per_call": faults[k] / calls} for k in fns}


def _sweep(frames, source: str) -> dict:
    from gadet.datasets.ground_benchmark import run_benchmark
    from gadet.geometry.grid import BevGrid
    from gadet.geometry.ground import DEFAULT_TOLERANCE_M, DEFAULT_WINDOW_M

    out = {}
    default_band = (BevGrid().z_min_m, BevGrid().z_max_m)
    points = [(w, DEFAULT_TOLERANCE_M, default_band) for w in WINDOWS_M]
    points += [(DEFAULT_WINDOW_M, t, default_band) for t in TOLERANCES_M
               if t != DEFAULT_TOLERANCE_M]
    points.append((DEFAULT_WINDOW_M, DEFAULT_TOLERANCE_M, TALL_Z_BAND_M))
    points = [(w, t, band, False) for w, t, band in points]
    points += [(w, DEFAULT_TOLERANCE_M, default_band, True) for w in (1.5, 1.7, 1.9, 2.5)]
    for w, t, band, pits in points:
        grid = BevGrid(z_min_m=band[0], z_max_m=band[1])
        r = run_benchmark(frames, methods=("ground_surface",), repeats=1, window_m=w,
                          tolerance_m=t, grid=grid, source=source, fill_pits=pits,
                          progress=False).methods["ground_surface"]
        key = f"window_{w}_tolerance_{t}_z_{band[0]}_{band[1]}" + ("_pits" if pits else "")
        out[key] = {
            "window_m": w, "tolerance_m": t, "z_band_m": list(band), "fill_pits": pits,
            "precision": r.precision, "recall": r.recall,
            "f1": r.f1, "leak": r.leak, "flat_recall": r.flat_recall,
            "flat_recall_camera_fov": r.flat_recall_camera_fov,
        }
    return out


def _class_errors(frames) -> dict:
    """Per SemanticKITTI class: false positives and false negatives of each method (in region)."""
    from gadet.datasets.ground_benchmark import (
        METHODS,
        evaluation_region_mask,
        make_method,
        patchworkpp_available,
    )
    from gadet.datasets.semantickitti import is_ground_label, semantic_class

    out = {}
    for name in METHODS:
        if name == "patchworkpp" and not patchworkpp_available()[0]:
            continue
        fn = make_method(name)
        fp, fn_ = Counter(), Counter()
        for f in frames:
            pred = fn(f.points)
            gt = is_ground_label(f.point_labels)
            cls = semantic_class(f.point_labels)
            region = evaluation_region_mask(f.points)
            fp.update(cls[pred & ~gt & region].tolist())
            fn_.update(cls[~pred & gt & region].tolist())
        out[name] = {"false_positives_by_class": {str(k): v for k, v in sorted(fp.items())},
                     "false_negatives_by_class": {str(k): v for k, v in sorted(fn_.items())}}
    return out


def _with_surface(report: dict, surface_report: dict) -> dict:
    """``report`` with its ground_surface entry taken from ``surface_report``."""
    methods = {**report["methods"], "ground_surface": surface_report["methods"]["ground_surface"]}
    return {**report, "methods": methods}


def _targets(kitti: dict, kitti_timing: dict, synthetic: dict) -> dict:
    gs = kitti["methods"]["ground_surface"]
    sgs = synthetic["methods"]["ground_surface"]
    spw = synthetic["methods"].get("patchworkpp", {})
    sra = synthetic["methods"]["ransac_plane"]
    t = {
        "kitti_ms_per_frame_median": {"value": kitti_timing["ground_surface"]["median"],
                                      "target": "<= 2.0"},
        "kitti_leak": {"value": gs["leak"], "target": "<= 0.005"},
        "kitti_flat_recall": {"value": gs["flat_recall"], "target": ">= 0.99"},
        "kitti_cpu_ms_per_frame_median (reference)": {
            "value": kitti_timing["ground_surface"]["cpu_ms"]["median"], "target": "<= 2.0"},
        "kitti_flat_recall_camera_fov (reference)": {
            "value": gs["flat_recall_camera_fov"], "target": ">= 0.99"},
        "synthetic_f1_minus_ransac_plane": {"value": sgs["f1"] - sra["f1"], "target": ">= 0.15"},
    }
    if not spw.get("skipped") and spw:
        t["synthetic_f1_minus_patchworkpp"] = {"value": sgs["f1"] - spw["f1"], "target": ">= 0.02"}
    # for reference: the same F1 gaps over the points inside the ROI's z band as well
    t["synthetic_roi_z_band_f1_minus_ransac_plane (reference)"] = {
        "value": sgs["roi_z_band"]["f1"] - sra["roi_z_band"]["f1"], "target": ">= 0.15"}
    if not spw.get("skipped") and spw:
        t["synthetic_roi_z_band_f1_minus_patchworkpp (reference)"] = {
            "value": sgs["roi_z_band"]["f1"] - spw["roi_z_band"]["f1"], "target": ">= 0.02"}
    for v in t.values():
        op, bound = v["target"].split()
        v["met"] = bool(v["value"] <= float(bound) if op == "<=" else v["value"] >= float(bound))
    return t


def _markdown(report: dict) -> str:
    def pct(v):
        return "-" if v is None else f"{100 * v:.2f} %"

    m = report["machine"]
    lines = [f"# Ground benchmark ({report['date']})", "",
             f"`{report['command']}`; machine: {m['cpu']['model_name']} "
             f"({m['cpu']['family_model']}), {m['cpu_count']} CPUs, pinned to CPU "
             f"{m['pinned_cpu']}, load average {m['loadavg_before']} before / "
             f"{m['load_avg_1_5_15']} after.", ""]
    for key, title in (("kitti_object", "9 KITTI object frames (full 360-degree sweeps)"),
                       ("synthetic_hilly", "synthetic hilly world (2 drives x 5 frames)")):
        sec = report[key]
        lines += [f"## {title}", "",
                  "| method | ms/frame, median of runs (min-max) | CPU ms/frame | precision "
                  "| recall | F1 | F1 in ROI z band | leak | flat recall "
                  "| flat recall (camera FOV) |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for name, m in sec["report"]["methods"].items():
            if m.get("skipped"):
                lines.append(f"| {name} | {m['note']} | | | | | | | | |")
                continue
            tm = sec["timing_runs"][name]
            lines.append(
                f"| {name} | {tm['median']:.2f} ({tm['min']:.2f}-{tm['max']:.2f}) | "
                f"{tm['cpu_ms']['median']:.2f} | "
                f"{pct(m['precision'])} | {pct(m['recall'])} | {pct(m['f1'])} | "
                f"{pct(m['roi_z_band'].get('f1'))} | "
                f"{pct(m['leak'])} | {pct(m['flat_recall'])} | "
                f"{pct(m['flat_recall_camera_fov'])} |")
        lines.append("")
    ref = report["kitti_object"]["reference"]
    nv, gs, gn = ref["naive_numpy_scipy"], ref["ground_surface"], ref["ground_surface_numpy"]
    kernels = "numba kernels" if report["machine"]["numba_kernels"] else "numpy code"
    lines += ["Naive numpy/scipy surface on the same frames, calls interleaved with the surface's: "
              f"{nv['ms_per_frame_median']:.2f} ms/frame "
              f"({nv['cpu_ms_per_frame_median']:.2f} CPU); "
              f"surface ({kernels}) {gs['ms_per_frame_median']:.2f} ms/frame "
              f"({gs['cpu_ms_per_frame_median']:.2f} CPU, "
              f"{nv['ms_per_frame_median'] / gs['ms_per_frame_median']:.1f}x faster than naive); "
              f"surface without numba {gn['ms_per_frame_median']:.2f} ms/frame "
              f"({gn['cpu_ms_per_frame_median']:.2f} CPU); "
              f"surface ({kernels}) "
              f"{gs['minor_page_faults_per_call']:.0f} minor page faults per call; labels agree "
              f"on >= {100 * ref['naive_label_agreement_min']:.3f} % of the points.", "",
              "## The segmentation setting (1.7 m window, pits filled)", "",
              "| frames | ms/frame, median of runs (min-max) | leak | flat recall "
              "| flat recall (camera FOV) | F1 |", "|---|---:|---:|---:|---:|---:|"]
    for key, name in (("kitti_object", "9 KITTI object frames"),
                      ("synthetic_hilly", "synthetic hilly world")):
        seg = report[key]["segmentation"]
        m, t = seg["report"]["methods"]["ground_surface"], seg["timing_runs"]["ground_surface"]
        lines.append(f"| {name} | {t['median']:.2f} ({t['min']:.2f}-{t['max']:.2f}) | "
                     f"{pct(m['leak'])} | {pct(m['flat_recall'])} | "
                     f"{pct(m['flat_recall_camera_fov'])} | {pct(m['f1'])} |")
    lines += ["", "## Targets", "", "| target | value | bound | met |",
              "|---|---:|---:|---|"]
    for name, v in report["targets"].items():
        lines.append(f"| {name} | {v['value']:.4f} | {v['target']} | "
                     f"{'yes' if v['met'] else 'NO'} |")
    lines += ["", "## Surface sweeps on the KITTI frames (metrics only)", "",
              "| window (m) | tolerance (m) | z band (m) | pits filled | leak | flat recall "
              "| flat recall (camera FOV) |",
              "|---:|---:|---|---|---:|---:|---:|"]
    for v in report["kitti_object"]["sweep"].values():
        lines.append(f"| {v['window_m']} | {v['tolerance_m']} | {v['z_band_m']} | "
                     f"{'yes' if v['fill_pits'] else 'no'} | {pct(v['leak'])} | "
                     f"{pct(v['flat_recall'])} | {pct(v['flat_recall_camera_fov'])} |")
    lines += ["", "## Surface sweeps on the synthetic frames", "",
              "| window (m) | tolerance (m) | z band (m) | pits filled | precision | recall | F1 |",
              "|---:|---:|---|---|---:|---:|---:|"]
    for v in report["synthetic_hilly"]["sweep"].values():
        lines.append(f"| {v['window_m']} | {v['tolerance_m']} | {v['z_band_m']} | "
                     f"{'yes' if v['fill_pits'] else 'no'} | {pct(v['precision'])} | "
                     f"{pct(v['recall'])} | {pct(v['f1'])} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="whole benchmark runs per dataset")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per frame and method")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "ground.json")
    args = parser.parse_args(argv)

    from gadet.datasets.ground_benchmark import (
        open_frames,
        patchworkpp_available,
        pin_one_core,
    )
    from gadet.datasets.synthetic.dataset import simulate_dataset
    from gadet.geometry._jit import numba_enabled
    from gadet.geometry.ground import (
        DEFAULT_TOLERANCE_M,
        DEFAULT_WINDOW_M,
        _estimate,
        segment_ground,
    )

    loadavg_before = [round(x, 2) for x in os.getloadavg()]
    cpu = pin_one_core()
    kitti_frames = [load() for load in open_frames("kitti-object", KITTI_OBJECT)]
    kitti, kitti_timing = _timing_runs(kitti_frames, args.runs, args.repeats,
                                       "kitti-object:../shared/data/kitti_object")
    reference = _reference({
        "naive_numpy_scipy": lambda p: naive_segment(p, window_m=DEFAULT_WINDOW_M,
                                                     tolerance_m=DEFAULT_TOLERANCE_M),
        "ground_surface": segment_ground,
        # the same surface without numba (bit-equal; tests/geometry/test_jit.py)
        "ground_surface_numpy": lambda p: _estimate(p, None, DEFAULT_WINDOW_M,
                                                    tolerance_m=DEFAULT_TOLERANCE_M,
                                                    compiled=False),
    }, kitti_frames, args.repeats)
    # the naive version is the same method: labels differ only by cell rounding (float32 vs
    # float64) and the 0.2 mm height quantum
    agree = [float(np.mean(naive_segment(f.points, window_m=DEFAULT_WINDOW_M,
                                         tolerance_m=DEFAULT_TOLERANCE_M)
                           == segment_ground(f.points)[1])) for f in kitti_frames]
    reference["naive_label_agreement_min"] = min(agree)
    kitti_seg = _timing_runs(kitti_frames, args.runs, args.repeats,
                             "kitti-object:../shared/data/kitti_object",
                             methods=("ground_surface",), **SEGMENTATION)
    kitti_sweep = _sweep(kitti_frames, "kitti-object")

    with tempfile.TemporaryDirectory(prefix="gadet_ground_bench_") as tmp:
        simulate_dataset(tmp, drives=SYNTHETIC["drives"], frames=SYNTHETIC["frames"],
                         terrain=SYNTHETIC["terrain"], seed=SYNTHETIC["seed"], layout="kitti-raw",
                         progress=False)
        syn_frames = [load() for load in open_frames("synthetic", tmp)]
    synthetic, synthetic_timing = _timing_runs(syn_frames, args.runs, args.repeats,
                                               "synthetic:hilly, 2 drives x 5 frames, seed 0")
    synthetic_seg = _timing_runs(syn_frames, args.runs, args.repeats,
                                 "synthetic:hilly, 2 drives x 5 frames, seed 0",
                                 methods=("ground_surface",), **SEGMENTATION)
    synthetic_sweep = _sweep(syn_frames, "synthetic")
    class_errors = _class_errors(syn_frames)

    report = {
        "name": "ground",
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": "python bench/bench_ground.py " + " ".join(argv or sys.argv[1:]),
        "machine": machine(
            pinned_cpu=cpu, loadavg_before=loadavg_before,
            threads={v: os.environ.get(v) for v in
                     ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")},
            torch_imported="torch" in sys.modules,
            numba_kernels=numba_enabled(),
            patchworkpp=patchworkpp_available()[1] or _patchwork_version(),
        ),
        "runs": args.runs,
        "repeats": args.repeats,
        "kitti_object": {"report": kitti, "timing_runs": kitti_timing, "reference": reference,
                         "sweep": kitti_sweep, "segmentation": {
                             "settings": SEGMENTATION, "report": kitti_seg[0],
                             "timing_runs": kitti_seg[1]}},
        "synthetic_hilly": {"settings": SYNTHETIC, "report": synthetic,
                            "timing_runs": synthetic_timing, "sweep": synthetic_sweep,
                            "class_errors": class_errors, "segmentation": {
                                "settings": SEGMENTATION, "report": synthetic_seg[0],
                                "timing_runs": synthetic_seg[1]}},
    }
    report["targets"] = _targets(kitti, kitti_timing, synthetic)
    seg_targets = _targets(_with_surface(kitti, kitti_seg[0]), kitti_seg[1],
                           _with_surface(synthetic, synthetic_seg[0]))
    report["targets"].update({f"segmentation setting: {k}": v for k, v in seg_targets.items()
                              if "reference" not in k})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    md = _markdown(report)
    args.out.with_suffix(".md").write_text(md)
    print(md)
    return report


def _patchwork_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"pypatchworkpp {version('pypatchworkpp')}"
    except PackageNotFoundError:
        return "pypatchworkpp (version unknown)"


if __name__ == "__main__":
    main()
