#!/usr/bin/env python
"""The paper's ablation (table 2): the local ground surface against one RANSAC plane.

Usage::

    .venv/bin/python bench/ablation.py [--out runs/ablation] [--steps 2000] [--seed 0]

Both variants train with the same seed, steps, data and model (``configs/ablation.yaml``), on a
hilly synthetic world; only ``--data.transform.ground`` differs (anchor z, BEV height slices and
GT sampling all follow it). Both are evaluated on held-out drives simulated with other seeds, with
the 360° protocol at IoU 0.7 and 0.5 (``pipelines.chain`` states what GT counts). Writes
``bench/results/ablation.json`` and prints the markdown table that BENCHMARKS.md quotes.

The paper's claim: on hard Cars (20 to 50 m) the surface beats the plane by about +15.8 AP3D
while easy ones stay within about 1 point. Sized for about 90 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

from _machine import machine  # bench/, the script's folder, is on sys.path

from gadet.models.settings import from_plain
from gadet.models.transform import TransformSettings
from pipelines import chain

REPO = Path(__file__).resolve().parents[1]
RESULT = REPO / "bench" / "results" / "ablation.json"
CONFIG = REPO / "configs" / "ablation.yaml"
VARIANTS = ("surface", "plane")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=REPO / "runs" / "ablation")
    p.add_argument("--config", type=Path, default=CONFIG)
    chain.add_world_arguments(p, drives=8, frames=15, heldout_drives=4, heldout_frames=8)
    p.add_argument("--result", type=Path, default=RESULT)
    return p


def table(results: dict, cls: str = "Car") -> str:
    """Markdown: AP R40 per variant for 3D and BEV at both IoUs, by distance and points bin."""
    bins = ("distance_easy", "distance_hard", "points_easy", "points_moderate", "points_hard")
    heads = ("Dist <= 20 m", "Dist 20-50 m", "Pts >= 685", "Pts 126-685", "Pts <= 126")
    rows = ["| metric | ground | " + " | ".join(heads) + " |", "|---|---|" + "---:|" * len(bins)]
    for metric in ("3d@0.7", "3d@0.5", "bev@0.7", "bev@0.5"):
        for v in VARIANTS:
            ap = results[v]["metrics"][cls][metric]["R40"]
            cells = ["–" if ap[b] is None else f"{ap[b]:.2f}" for b in bins]
            rows.append(f"| {metric} | {v} | " + " | ".join(cells) + " |")
        gains = []
        for b in bins:
            s, p = (results[v]["metrics"][cls][metric]["R40"][b] for v in VARIANTS)
            gains.append("–" if s is None or p is None else f"{s - p:+.2f}")
        rows.append(f"| {metric} | **gain** | " + " | ".join(gains) + " |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = args.out.resolve()
    cfg = chain.load_yaml(args.config)
    settings = from_plain(TransformSettings, cfg["data"]["transform"])
    classes, grid = list(settings.classes), settings.grid
    times = chain.StageTimes()
    train, heldout, _ = chain.synthetic_world(args, out, times)

    results = {}
    for variant in VARIANTS:
        run_dir = out / variant
        _, pred = chain.fit_and_predict(
            args, config=args.config, ground=variant, train=train, heldout=heldout,
            run_dir=run_dir, times=times, label=variant)
        frames = chain.load_eval_frames(heldout, pred, classes, (grid.x_min_m, grid.x_max_m),
                                        (grid.y_min_m, grid.y_max_m))
        metrics = chain.evaluate_frames(frames, classes)
        (run_dir / "metrics.md").write_text(metrics.to_markdown())
        results[variant] = {
            "metrics": metrics.to_dict(),
            "n_gt": {d: metrics.n_gt(classes[0], d) for d in metrics.difficulties},
        }

    md = table(results, classes[0])
    record = {
        "name": "ablation",
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "command": "python bench/ablation.py " + " ".join(argv or sys.argv[1:]),
        "machine": machine(),
        "config": str(args.config.relative_to(REPO)) if args.config.is_relative_to(REPO)
        else str(args.config),
        "steps": args.steps or cfg["trainer"]["max_steps"],
        "seed": args.seed,
        "world": {"terrain": "hilly", "train": [args.train_drives, args.train_frames, args.seed],
                  "heldout": [args.heldout_drives, args.heldout_frames, args.seed + 1000]},
        "seconds": times.seconds,
        "results": results,
        "table_R40": md,
        "paper_claim": "hard (20-50 m) Car AP3D: surface - plane ~ +15.8; easy within ~1",
        "goal": "hard Car AP3D gain >= +10 with easy within 2",
    }
    chain.write_json(args.result, record)
    print(md)
    print(f"wrote {args.result}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
