#!/usr/bin/env python
"""Ground benchmark: the local ground surface against a RANSAC plane and Patchwork++.

On the 19 real KITTI object frames (``kitti_object``, 9 frames with ``planes/``, and
``kitti_object_extra``, 10 frames; full 360-degree sweeps) and on a small synthetic hilly world
(2 drives x 5 frames, simulated into a temporary folder), it records in
``bench/results/ground.json`` and ``ground.md``:

- the metrics of ``gadet.datasets.evaluation.ground`` for each method, with the leak by class
  and by the object's distance, per folder and pooled over the 19 frames;
- the time per frame on one pinned core, the methods' calls interleaved frame by frame
  (``_timing.interleaved``), ``--runs`` runs of ``--repeats`` calls;
- beside them on ``kitti_object``: the naive numpy/scipy surface (``_reference.py``), the surface
  without numba, and the minor page faults per call;
- the surface's window and tolerance sweeps (metrics only), chosen on ``kitti_object`` alone;
- the coarse ground's window and rise sweep without its slope limit, and its slope sweep
  (metrics only), on ``kitti_object``; the slope is chosen there and on long synthetic trucks
  (``bench/ground_trucks.py``);
- the coarse ground's far window: its range and width swept on ``kitti_object`` (metrics
  only), chosen there and on the synthetic trucks;
- the segmentation setting with one coarse window everywhere (``coarse_far_window_m=None``, the
  setting before), and without the slope limit too (``coarse_slope=None``, the one before
  that), metrics only;
- per SemanticKITTI class, the false positives and negatives on the synthetic world;
- the targets and whether they are met, for the surface's default (the paper's method) and for
  its segmentation setting (``SEGMENTATION``).

Usage: ``python bench/bench_ground.py [--runs 3] [--repeats 5] [--out PATH]``
"""

from __future__ import annotations

import sys

from _timing import interleaved, one_blas_thread, pin_one_core, spread  # noqa: I001 (bench/)

one_blas_thread()  # before numpy loads BLAS

import argparse  # noqa: E402
import datetime  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import tempfile  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _machine import machine  # noqa: E402
from _reference import naive_segment  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
REAL = {"kitti_object": DATA / "kitti_object", "kitti_object_extra": DATA / "kitti_object_extra"}
SYNTHETIC = {"terrain": "hilly", "drives": 2, "frames": 5, "seed": 0}
WINDOWS_M = (1.5, 1.9, 2.5, 3.0)
TOLERANCES_M = (0.15, 0.25, 0.35)
TALL_Z_BAND_M = (-6.0, 3.0)  # the hilly road drops below the default band's -3 m within 50 m
#: The surface's segmentation setting: pits narrower than 3 cells filled, 1.7 m window, and the
#: coarse ground (cells more than 0.3 m above it lowered onto it, and none more than 0.3 m above
#: it limited to its default slope, 0.15 per metre; its window 6.0 m wide beyond 32 m of the
#: sensor, 3.6 m nearer; gadet.geometry.coarse_ground).
#: The default (the library's window, no fill, no coarse ground) is the paper's method.
SEGMENTATION = {"window_m": 1.7, "fill_pits": True, "max_rise_m": 0.3}
#: The coarse ground's sweep on kitti_object (1.7 m window, pits filled): windows and rises
#: without the slope limit, then slopes at the chosen window and rise.
COARSE_WINDOWS_M = (3.6, 4.4, 5.2)
MAX_RISES_M = (0.2, 0.3, 0.4)
COARSE_SLOPES = (None, 0.1, 0.15, 0.2, 0.3)
#: The far window's sweep on kitti_object (the segmentation setting otherwise): where it begins
#: and how wide it is.
FAR_RANGES_M = (20.0, 25.0, 30.0, 32.0, 35.0, 40.0)
FAR_WINDOWS_M = (6.0, 8.4, 12.0)
#: The per-class leak target applies to classes with at least this many leak points.
CLASS_MIN_POINTS = 100


def _evaluate(frames, source: str, **kw) -> dict:
    from gadet.datasets.evaluation.ground_methods import evaluate_ground

    return evaluate_ground(frames, source=source, progress=False, **kw).to_dict()


def _methods(**surface) -> dict:
    """Fresh instances of each method for timing (Patchwork++ where installed)."""
    from gadet.datasets.evaluation.ground_methods import make_method, patchworkpp_available

    fns = {"ground_surface": make_method("ground_surface"),
           "ground_surface_segmentation": make_method("ground_surface", **surface),
           "ransac_plane": make_method("ransac_plane")}
    if patchworkpp_available()[0]:
        fns["patchworkpp"] = make_method("patchworkpp")
    return fns


def _timing_runs(fns_factory, clouds, runs: int, repeats: int) -> list[dict]:
    """``runs`` interleaved timing runs, each on fresh method instances."""
    return [interleaved(fns_factory(), clouds, repeats) for _ in range(runs)]


def _summary(runs: list[dict], frames: slice | None = None) -> dict:
    """Per method: the spread over runs of each run's median (over ``frames``), wall and CPU."""
    out = {}
    for name in runs[0]:
        wall = [float(np.median(r[name]["ms_per_frame"][frames or slice(None)])) for r in runs]
        cpu = [r[name]["cpu_ms_per_frame_median"] for r in runs]
        out[name] = {**spread(wall), "cpu_ms": spread(cpu)}
    return out


def _numpy_surface():
    """The surface without numba (bit-equal to the compiled path), or None if not reachable."""
    from gadet.geometry import ground

    estimate = getattr(ground, "_estimate", None)
    if estimate is None or "compiled" not in inspect.signature(estimate).parameters:
        return None
    return lambda p: estimate(p, None, ground.DEFAULT_WINDOW_M,
                              tolerance_m=ground.DEFAULT_TOLERANCE_M, compiled=False)


def _reference(clouds, repeats: int) -> dict:
    from gadet.geometry.ground import DEFAULT_TOLERANCE_M, DEFAULT_WINDOW_M, segment_ground

    def naive(p):
        return naive_segment(p, window_m=DEFAULT_WINDOW_M, tolerance_m=DEFAULT_TOLERANCE_M)

    fns = {"naive_numpy_scipy": naive, "ground_surface": segment_ground}
    numpy_surface = _numpy_surface()
    if numpy_surface is not None:
        fns["ground_surface_numpy"] = numpy_surface
    ref = {k: {kk: vv for kk, vv in v.items() if kk != "ms_per_frame"}
           for k, v in interleaved(fns, clouds, repeats).items()}
    # the naive version is the same method: labels differ only by cell rounding (float32 vs
    # float64) and the height quantum
    ref["naive_label_agreement_min"] = min(
        float(np.mean(naive(p) == segment_ground(p)[1])) for p in clouds)
    return ref


def _sweep(frames, source: str) -> dict:
    from gadet.geometry.grid import BevGrid
    from gadet.geometry.ground import DEFAULT_TOLERANCE_M, DEFAULT_WINDOW_M

    band = (BevGrid().z_min_m, BevGrid().z_max_m)
    points = [(w, DEFAULT_TOLERANCE_M, band, False) for w in WINDOWS_M]
    points += [(DEFAULT_WINDOW_M, t, band, False) for t in TOLERANCES_M
               if t != DEFAULT_TOLERANCE_M]
    points.append((DEFAULT_WINDOW_M, DEFAULT_TOLERANCE_M, TALL_Z_BAND_M, False))
    points += [(w, DEFAULT_TOLERANCE_M, band, True) for w in (1.5, 1.7, 1.9, 2.5)]
    out = {}
    for w, t, z, pits in points:
        m = _evaluate(frames, source, methods=("ground_surface",), window_m=w, tolerance_m=t,
                      grid=BevGrid(z_min_m=z[0], z_max_m=z[1]), fill_pits=pits,
                      )["methods"]["ground_surface"]
        key = f"window_{w}_tolerance_{t}_z_{z[0]}_{z[1]}" + ("_pits" if pits else "")
        out[key] = {"window_m": w, "tolerance_m": t, "z_band_m": list(z), "fill_pits": pits,
                    **{k: m[k] for k in ("precision", "recall", "f1", "leak", "flat_recall",
                                         "flat_recall_camera_fov")}}
    return out


def _scores(frames, **setting) -> dict:
    """``segment_ground(points, **setting)`` scored over ``frames``, pooled (metrics only)."""
    from gadet.datasets.evaluation.ground import GroundScores, frame_truth, score
    from gadet.geometry.ground import segment_ground

    total = GroundScores()
    for f in frames:
        p = np.ascontiguousarray(f.points, dtype=np.float32)
        total = total + score(frame_truth(f), segment_ground(p, **setting)[1])
    return total.to_dict()


def _coarse_sweep(frames, source: str) -> dict:
    """The coarse ground's window and rise without the slope limit, then its slope at the 3.6 m
    window and 0.3 m rise, on ``frames`` (metrics only); chosen on kitti_object: the least leak
    (for the slope: the least Truck leak of bench/ground_trucks.py) whose flat recall stays
    >= 99 %."""
    points = [(w, rise, None) for w in COARSE_WINDOWS_M for rise in MAX_RISES_M]
    points += [(3.6, 0.3, g) for g in COARSE_SLOPES if g is not None]
    out = {}
    for w, rise, g in points:
        m = _scores(frames, window_m=1.7, fill_pits=True, max_rise_m=rise, coarse_window_m=w,
                    coarse_slope=g)
        out[f"coarse_{w}_rise_{rise}_slope_{g}"] = {
            "coarse_window_m": w, "max_rise_m": rise, "coarse_slope": g, "source": source,
            **{k: m[k] for k in ("leak", "flat_recall", "flat_recall_camera_fov")}}
    return out


def _far_sweep(frames, source: str) -> dict:
    """The coarse ground's far window: each range of :data:`FAR_RANGES_M` and width of
    :data:`FAR_WINDOWS_M`, in the segmentation setting, on ``frames`` (metrics only); chosen on
    kitti_object and bench/ground_trucks.py: the least synthetic Truck leak whose flat recall
    here stays >= 99 %."""
    out = {}
    for r in FAR_RANGES_M:
        for w in FAR_WINDOWS_M:
            m = _scores(frames, **SEGMENTATION, coarse_far_window_m=w, coarse_far_range_m=r)
            out[f"far_{r}_window_{w}"] = {
                "coarse_far_range_m": r, "coarse_far_window_m": w, "source": source,
                **{k: m[k] for k in ("leak", "flat_recall", "flat_recall_camera_fov")}}
    return out


def _class_errors(frames) -> dict:
    """Per SemanticKITTI class: false positives and false negatives of each method (in region)."""
    from gadet.datasets.evaluation.ground import evaluation_region_mask
    from gadet.datasets.evaluation.ground_methods import (
        METHODS,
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


def _target(value, op: str, bound: float) -> dict:
    met = None if value is None else bool(value <= bound if op == "<=" else value >= bound)
    return {"value": value, "target": f"{op} {bound}", "met": met}


def _worst_class(method: dict) -> tuple[str | None, float | None]:
    rates = {k: v["rate"] for k, v in method["leak_by_class"].items()
             if v["points"] >= CLASS_MIN_POINTS}
    if not rates:
        return None, None
    worst = max(rates, key=rates.get)
    return worst, rates[worst]


def _metrics(section: dict, surface: str) -> dict:
    """The metrics of ``ground_surface`` or ``ground_surface_segmentation`` in a section."""
    if surface == "ground_surface_segmentation":
        return section["segmentation"]["methods"]["ground_surface"]
    return section["report"]["methods"][surface]


def _targets(real: dict, kitti_timing: dict, all_timing: dict, synthetic: dict,
             surface: str) -> dict:
    """The targets for one surface entry (``ground_surface`` or its segmentation setting)."""
    gs = _metrics(real["all_19"], surface)
    worst, rate = _worst_class(gs)
    t = {
        "ms/frame on one core, 9 KITTI frames": _target(kitti_timing[surface]["median"], "<=", 2.0),
        "leak, 19 real frames": _target(gs["leak"], "<=", 0.005),
        f"leak of the worst class with >= {CLASS_MIN_POINTS} points ({worst}), 19 real frames":
            _target(rate, "<=", 0.01),
        "flat recall, the 9 frames with planes": _target(
            _metrics(real["kitti_object"], surface)["flat_recall"], ">=", 0.99),
    }
    if "patchworkpp" in all_timing:
        t["Patchwork++ ms / surface ms, 19 real frames, same run"] = _target(
            all_timing["patchworkpp"]["median"] / all_timing[surface]["median"], ">=", 8.0)
    sgs = _metrics(synthetic, surface)
    sra = synthetic["report"]["methods"]["ransac_plane"]
    t["synthetic F1 - RANSAC plane F1"] = _target(sgs["f1"] - sra["f1"], ">=", 0.15)
    spw = synthetic["report"]["methods"].get("patchworkpp", {})
    if spw and not spw.get("skipped"):
        t["synthetic F1 - Patchwork++ F1"] = _target(sgs["f1"] - spw["f1"], ">=", 0.02)
    return t


# ----------------------------------------------------------------------------- markdown


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.2f} %"


def _entries(section: dict) -> dict:
    """method name -> (metrics dict, timing entry or None), the segmentation setting included."""
    out = {}
    timing = section.get("timing", {})
    for name, m in section["report"]["methods"].items():
        out[name] = (m, timing.get(name))
        if name == "ground_surface" and "segmentation" in section:
            out["ground_surface_segmentation"] = (
                section["segmentation"]["methods"]["ground_surface"],
                timing.get("ground_surface_segmentation"))
        for variant in ("no_slope", "one_window"):
            if name == "ground_surface" and f"segmentation_{variant}" in section:
                out[f"ground_surface_segmentation_{variant}"] = (
                    section[f"segmentation_{variant}"], None)
    return out


def _section_md(title: str, section: dict, *, f1: bool) -> list[str]:
    entries = _entries(section)
    cols = "precision | recall | F1" if f1 else "leak | flat recall | flat recall (camera FOV)"
    lines = [f"## {title}", "",
             f"| method | ms/frame, median of runs (min-max) | CPU ms | {cols} |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, (m, tm) in entries.items():
        if m.get("skipped"):
            lines.append(f"| {name} | {m['note']} | | | | |")
            continue
        ms = "-" if tm is None else f"{tm['median']:.2f} ({tm['min']:.2f}-{tm['max']:.2f})"
        cpu = "-" if tm is None else f"{tm['cpu_ms']['median']:.2f}"
        keys = ("precision", "recall", "f1") if f1 else ("leak", "flat_recall",
                                                          "flat_recall_camera_fov")
        lines.append(f"| {name} | {ms} | {cpu} | " + " | ".join(_pct(m[k]) for k in keys) + " |")
    scored = {n: m for n, (m, _) in entries.items() if not m.get("skipped")}
    for what, attr in (("class", "leak_by_class"), ("distance", "leak_by_distance")):
        keys = list(dict.fromkeys(k for m in scored.values() for k in m[attr]))
        if not keys:
            continue
        lines += ["", f"Leak by {what} (of the object), called ground of the points more than "
                  "0.3 m above a box's bottom:", "",
                  f"| {what} | points | " + " | ".join(scored) + " |",
                  "|---|---:|" + "---:|" * len(scored)]
        for k in keys:
            shares = [m[attr].get(k) for m in scored.values()]
            n = next((s["points"] for s in shares if s), 0)
            cells = ["-" if not s or not s["points"] else f"{_pct(s['rate'])} ({s['called']})"
                     for s in shares]
            lines.append(f"| {k} | {n:,} | " + " | ".join(cells) + " |")
    return lines + [""]


def _markdown(report: dict) -> str:
    m = report["machine"]
    lines = [f"# Ground benchmark ({report['date']})", "",
             f"`{report['command']}`; {m['cpu']['model_name']} ({m['cpu']['family_model']}), "
             f"{m['cpu_count']} CPUs, pinned to CPU {m['pinned_cpu']}, load average "
             f"{m['loadavg_before']} before / {m['load_avg_1_5_15']} after; "
             f"{'numba kernels' if m['numba_kernels'] else 'numpy code'}; {m['patchworkpp']}.",
             ""]
    for key, title in (("kitti_object", "kitti_object: 9 KITTI object frames (with planes)"),
                       ("kitti_object_extra", "kitti_object_extra: 10 KITTI object frames"),
                       ("all_19", "All 19 real frames")):
        lines += _section_md(title, report["real"][key], f1=False)
    lines += _section_md("Synthetic hilly world (2 drives x 5 frames)", report["synthetic_hilly"],
                         f1=True)
    ref = report["real"]["kitti_object"]["reference"]
    nv, gs = ref["naive_numpy_scipy"], ref["ground_surface"]
    numpy_row = ref.get("ground_surface_numpy")
    lines += ["## Beside the naive surface (kitti_object, calls interleaved)", "",
              "| function | ms/frame | CPU ms | minor page faults per call |",
              "|---|---:|---:|---:|"]
    for name, v in (("naive numpy/scipy", nv), ("ground surface", gs),
                    ("ground surface without numba", numpy_row)):
        if v is not None:
            lines.append(f"| {name} | {v['ms_per_frame_median']:.2f} | "
                         f"{v['cpu_ms_per_frame_median']:.2f} | "
                         f"{v['minor_page_faults_per_call']:.0f} |")
    lines += ["", f"Labels agree with the naive surface's on >= "
              f"{100 * ref['naive_label_agreement_min']:.3f} % of the points.", "",
              "## Targets", "", "| setting | target | value | bound | met |",
              "|---|---|---:|---:|---|"]
    for setting, targets in report["targets"].items():
        for name, v in targets.items():
            value = "-" if v["value"] is None else f"{v['value']:.4f}"
            met = {True: "yes", False: "NO", None: "-"}[v["met"]]
            lines.append(f"| {setting} | {name} | {value} | {v['target']} | {met} |")
    for key, title, cols in (
            ("kitti_object", "kitti_object", ("leak", "flat_recall", "flat_recall_camera_fov")),
            ("synthetic_hilly", "the synthetic world", ("precision", "recall", "f1"))):
        sweep = (report["real"][key] if key == "kitti_object" else report[key])["sweep"]
        lines += ["", f"## Surface sweeps on {title} (metrics only)", "",
                  "| window (m) | tolerance (m) | z band (m) | pits filled | "
                  + " | ".join(cols) + " |", "|---:|---:|---|---|---:|---:|---:|"]
        for v in sweep.values():
            lines.append(f"| {v['window_m']} | {v['tolerance_m']} | {v['z_band_m']} | "
                         f"{'yes' if v['fill_pits'] else 'no'} | "
                         + " | ".join(_pct(v[c]) for c in cols) + " |")
    lines += ["", "## Coarse ground sweep on kitti_object (1.7 m window, pits filled; metrics "
              "only)", "", "| coarse window (m) | max rise (m) | slope | leak | flat recall "
              "| flat recall (camera FOV) |", "|---:|---:|---:|---:|---:|---:|"]
    for v in report["real"]["kitti_object"]["coarse_sweep"].values():
        lines.append(f"| {v['coarse_window_m']} | {v['max_rise_m']} | {v['coarse_slope']} | "
                     f"{_pct(v['leak'])} | {_pct(v['flat_recall'])} | "
                     f"{_pct(v['flat_recall_camera_fov'])} |")
    lines += ["", "## The coarse ground's far window on kitti_object (the segmentation setting; "
              "metrics only)", "", "| far range (m) | far window (m) | leak | flat recall "
              "| flat recall (camera FOV) |", "|---:|---:|---:|---:|---:|"]
    for v in report["real"]["kitti_object"].get("far_sweep", {}).values():
        # three decimals: the choice is made at 99 % (98.995 % is not 99.00 %)
        lines.append(f"| {v['coarse_far_range_m']} | {v['coarse_far_window_m']} | "
                     f"{_pct(v['leak'])} | {100 * v['flat_recall']:.3f} % | "
                     f"{100 * v['flat_recall_camera_fov']:.3f} % |")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="timing runs per dataset")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per frame and method")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "ground.json")
    args = parser.parse_args(argv)

    from gadet.datasets.evaluation.ground_methods import (
        open_ground_source,
        patchworkpp_version,
    )
    from gadet.datasets.shards.sources import iter_frames
    from gadet.datasets.synthetic.dataset import simulate_dataset
    from gadet.geometry._kernels import numba_enabled

    loadavg_before = [round(x, 2) for x in os.getloadavg()]
    cpu = pin_one_core()
    frames = {k: list(iter_frames(open_ground_source("kitti-object", v))) for k, v in REAL.items()}
    every = frames["kitti_object"] + frames["kitti_object_extra"]
    clouds = [np.ascontiguousarray(f.points, dtype=np.float32) for f in every]
    n_first = len(frames["kitti_object"])
    runs = _timing_runs(lambda: _methods(**SEGMENTATION), clouds, args.runs, args.repeats)
    slices = {"kitti_object": slice(0, n_first), "kitti_object_extra": slice(n_first, None),
              "all_19": slice(None)}
    real = {}
    for key, part in slices.items():
        sel = every[part]
        source = f"kitti-object:{'+'.join(REAL) if key == 'all_19' else key}"
        real[key] = {"report": _evaluate(sel, source),
                     "segmentation": _evaluate(sel, source, methods=("ground_surface",),
                                               **SEGMENTATION),
                     "segmentation_no_slope": _scores(sel, **SEGMENTATION, coarse_slope=None,
                                                      coarse_far_window_m=None),
                     "segmentation_one_window": _scores(sel, **SEGMENTATION,
                                                        coarse_far_window_m=None),
                     "timing": _summary(runs, part)}
    real["kitti_object"]["reference"] = _reference(clouds[:n_first], args.repeats)
    real["kitti_object"]["sweep"] = _sweep(frames["kitti_object"], "kitti-object")
    real["kitti_object"]["coarse_sweep"] = _coarse_sweep(frames["kitti_object"], "kitti-object")
    real["kitti_object"]["far_sweep"] = _far_sweep(frames["kitti_object"], "kitti-object")

    with tempfile.TemporaryDirectory(prefix="gadet_ground_bench_") as tmp:
        simulate_dataset(tmp, drives=SYNTHETIC["drives"], frames=SYNTHETIC["frames"],
                         terrain=SYNTHETIC["terrain"], seed=SYNTHETIC["seed"], layout="kitti-raw",
                         progress=False)
        syn_frames = list(iter_frames(open_ground_source("synthetic", tmp)))
    source = "synthetic:hilly, 2 drives x 5 frames, seed 0"
    syn_clouds = [np.ascontiguousarray(f.points, dtype=np.float32) for f in syn_frames]
    synthetic = {
        "settings": SYNTHETIC, "report": _evaluate(syn_frames, source),
        "segmentation": _evaluate(syn_frames, source, methods=("ground_surface",), **SEGMENTATION),
        "segmentation_no_slope": _scores(syn_frames, **SEGMENTATION, coarse_slope=None,
                                         coarse_far_window_m=None),
        "segmentation_one_window": _scores(syn_frames, **SEGMENTATION, coarse_far_window_m=None),
        "timing": _summary(_timing_runs(lambda: _methods(**SEGMENTATION), syn_clouds, args.runs,
                                        args.repeats)),
        "sweep": _sweep(syn_frames, "synthetic"), "class_errors": _class_errors(syn_frames),
    }

    version = patchworkpp_version()
    report = {
        "name": "ground",
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": "python bench/bench_ground.py " + " ".join(argv or sys.argv[1:]),
        "machine": machine(
            pinned_cpu=cpu, loadavg_before=loadavg_before,
            threads={v: os.environ.get(v) for v in
                     ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")},
            torch_imported="torch" in sys.modules, numba_kernels=numba_enabled(),
            patchworkpp=f"pypatchworkpp {version}" if version else "pypatchworkpp not installed",
        ),
        "runs": args.runs, "repeats": args.repeats, "segmentation_setting": SEGMENTATION,
        "real": real, "synthetic_hilly": synthetic,
    }
    report["targets"] = {
        setting: _targets(real, real["kitti_object"]["timing"], real["all_19"]["timing"],
                          synthetic, surface)
        for setting, surface in (("default", "ground_surface"),
                                 ("segmentation", "ground_surface_segmentation"))}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    md = _markdown(report)
    args.out.with_suffix(".md").write_text(md)
    print(md)
    return report


if __name__ == "__main__":
    main()
