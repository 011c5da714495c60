#!/usr/bin/env python
"""The paper's ablation (table 2): the local ground surface against one RANSAC plane.

Usage::

    .venv/bin/python bench/ablation.py [--out runs/ablation] [--steps 2000] [--seed 0]

Both variants train with the same seed, steps, data and model (``configs/ablation.yaml``), on a
hilly synthetic world; only ``--data.ground`` differs (anchor z, BEV height slices and GT
sampling all follow it). Both are evaluated on held-out drives simulated with other seeds, with
the 360° protocol at IoU 0.7 and 0.5 (pipelines/chain.py states what GT counts). Writes
``bench/results/ablation.json`` and prints the markdown table that BENCHMARKS.md quotes.

The paper's claim: on hard Cars (20 to 50 m) the surface beats the plane by about +15.8 AP3D
while easy ones stay within about 1 point. Sized for about 90 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import datetime as dt
import platform
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "pipelines"))

import chain  # noqa: E402

RESULT = REPO / "bench" / "results" / "ablation.json"
CONFIG = REPO / "configs" / "ablation.yaml"
VARIANTS = ("surface", "plane")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=REPO / "runs" / "ablation")
    p.add_argument("--config", type=Path, default=CONFIG)
    p.add_argument("--steps", type=int, default=None, help="default: the config's max_steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train-drives", type=int, default=8)
    p.add_argument("--train-frames", type=int, default=15)
    p.add_argument("--heldout-drives", type=int, default=4)
    p.add_argument("--heldout-frames", type=int, default=8)
    p.add_argument("--workers", type=int, default=2)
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
    data = cfg["data"]
    classes = data["classes"]
    times = chain.StageTimes()
    world = out / "world"
    for name, drives, frames, seed in (
        ("train", args.train_drives, args.train_frames, args.seed),
        ("heldout", args.heldout_drives, args.heldout_frames, args.seed + 1000),
    ):
        if not (world / name).is_dir():
            times.add("simulate", chain.run(chain.simulate_cmd(
                world / name, drives=drives, frames=frames, seed=seed, workers=args.workers)))
        times.add("build shards", chain.run(chain.build_cmd(
            "synthetic", world / name, out / "shards" / name, workers=args.workers)))
    train, heldout = out / "shards" / "train", out / "shards" / "heldout"

    results = {}
    for variant in VARIANTS:
        run_dir = out / variant
        common = ["--config", args.config, f"--data.ground={variant}",
                  f"--data.train_shards={chain.shard_glob(train)}", "--data.val_shards=null",
                  f"--data.predict_shards={chain.shard_glob(heldout)}",
                  f"--data.gt_database={train / 'gt_database.parquet'}",
                  f"--trainer.default_root_dir={run_dir}", f"--seed_everything={args.seed}"]
        steps = [] if args.steps is None else [f"--trainer.max_steps={args.steps}"]
        times.add(f"train {variant}", chain.run(chain.python("train.py", "fit", *common, *steps)))
        ckpt = chain.last_checkpoint(run_dir)
        pred = run_dir / "predictions"
        times.add(f"predict {variant}", chain.run(chain.python(
            "train.py", "predict", *common, f"--ckpt_path={ckpt}",
            f"--prediction_writer.output_dir={pred}")))
        frames = chain.load_eval_frames(heldout, pred, classes, data["x_range_m"],
                                        data["y_range_m"])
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
        "machine": {"cpu_count": __import__("os").cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version()},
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
