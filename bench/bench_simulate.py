#!/usr/bin/env python
"""Seconds per full synthetic frame (HDL-64E, 64 x 2,000 rays) on one CPU core.

Usage: ``.venv/bin/python bench/bench_simulate.py [--runs 5] [--frames 4] [--style kitti
[--randomise]]``

Each run simulates one drive of ``--frames`` frames per terrain (world generation included, so the
figure is what ``pipelines/simulate.py`` pays per frame) and divides its wall time by the frame
count; the table shows the median over runs, and the spread. The process is pinned to one core and
numpy's thread pools to one thread. Writes ``bench/results/simulate.json`` (with ``--style
kitti``: ``simulate_kitti.json``, the KITTI-like world of ``gadet.datasets.synthetic.style``).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _machine import machine  # noqa: E402  (bench/ is the script's folder, on sys.path)

from gadet.datasets.synthetic import simulate_drive  # noqa: E402
from gadet.datasets.synthetic.style import STYLES, make_style  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "simulate.json"
TARGET_S = 1.0


def _pin() -> int | None:
    if hasattr(os, "sched_setaffinity"):
        cpu = sorted(os.sched_getaffinity(0))[-1]
        os.sched_setaffinity(0, {cpu})
        return cpu
    return None


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--frames", type=int, default=4)
    parser.add_argument("--azimuth-steps", type=int, default=2000)
    parser.add_argument("--style", choices=STYLES, default="default")
    parser.add_argument("--randomise", action="store_true")
    args = parser.parse_args(argv)
    style = make_style(args.style, randomise=args.randomise)
    results_path = RESULTS if style is None else RESULTS.with_name(f"simulate_{args.style}.json")
    cpu = _pin()
    simulate_drive(terrain="flat", n_frames=1, seed=0, azimuth_steps=200)  # warm-up
    results = {}
    print(f"{'terrain':<8} {'median s/frame':>15} {'min':>7} {'max':>7} {'points/frame':>13}")
    for terrain in ("flat", "hilly", "urban"):
        per_frame, points = [], []
        for run in range(args.runs):
            t0 = time.perf_counter()
            frames = simulate_drive(terrain=terrain, n_frames=args.frames, seed=1000 + run,
                                    azimuth_steps=args.azimuth_steps, style=style)
            per_frame.append((time.perf_counter() - t0) / args.frames)
            points += [len(f.points) for f in frames]
        res = {
            "median_s_per_frame": float(np.median(per_frame)),
            "min_s_per_frame": float(np.min(per_frame)),
            "max_s_per_frame": float(np.max(per_frame)),
            "p90_s_per_frame": float(np.percentile(per_frame, 90)),
            "runs": args.runs, "frames_per_run": args.frames,
            "azimuth_steps": args.azimuth_steps, "style": args.style,
            "randomise": args.randomise,
            "points_per_frame_median": int(np.median(points)),
            "points_per_frame_min": int(np.min(points)),
            "points_per_frame_max": int(np.max(points)),
            "target_s_per_frame": TARGET_S,
        }
        results[terrain] = res
        print(f"{terrain:<8} {res['median_s_per_frame']:>15.3f} {res['min_s_per_frame']:>7.3f} "
              f"{res['max_s_per_frame']:>7.3f} {res['points_per_frame_median']:>13,}")
    out = {
        "name": "simulate",
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": "python bench/bench_simulate.py " + " ".join(argv or sys.argv[1:]),
        "machine": machine(pinned_cpu=cpu),
        "results": results,
    }
    results_path.parent.mkdir(parents=True, exist_ok=True)
    results_path.write_text(json.dumps(out, indent=2) + "\n")
    return out


if __name__ == "__main__":
    main()
