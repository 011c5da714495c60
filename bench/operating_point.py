#!/usr/bin/env python
"""The shipped weights' operating threshold, chosen on synthetic drives they were not trained on.

Usage::

    .venv/bin/python bench/operating_point.py [--ckpt CKPT] [--out runs/operating_point]
        [--drives 24] [--frames 4] [--seed 777] [--budget 0.3] [--kitti-parking]
        [--kerb-walls P]

1. simulates ``--drives`` held-out drives of the world the shipped weights were trained on last
   (``kitti`` style, domain randomisation, roadside clutter, terrain ``mixed``; with
   ``--kitti-parking``, KITTI's gaps between parked cars; with ``--kerb-walls P``, facades,
   walls, fences and hedges behind narrow sidewalks on a share ``P`` of the road sides) with a
   seed of their own (the training drives' seeds derive from seed 0; ``drive_seed``), in the
   KITTI object layout;
2. runs the checkpoint on them with no threshold (``gadet.models.kitti_predict``, camera view);
3. for each threshold on a 0.05 grid from 0.05 to 0.95, scores what is left as
   ``bench/evaluate_real.py`` scores real frames: recall at BEV IoU 0.5 and 0.7 of the Cars with
   >= 1 point 0 to 40 m ahead and within 16 m to each side, precision at 0.5 (Cars found over
   detections there), and detections there per frame with no vehicle under them;
4. chooses the lowest threshold whose unmatched detections per frame are at most ``--budget``:
   the most recall within that budget. The real frames play no part.

It writes ``bench/results/operating_point.json`` (``--record``) and prints the table. The
threshold is :data:`gadet.models.pretrained.OPERATING_THRESHOLD`; a test checks that the two
agree.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from _machine import record_head, write_record  # noqa: I001 (bench/ is the script's folder)

from pipelines import chain
from pipelines._args import probability

REPO = Path(__file__).resolve().parents[1]

THRESHOLDS = tuple(round(0.05 * k, 2) for k in range(1, 20))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ckpt", type=Path, help="checkpoint (default: the shipped weights)")
    p.add_argument("--out", type=Path, default=None,
                   help="keep the world and predictions here (default: a temporary folder)")
    p.add_argument("--drives", type=int, default=24)
    p.add_argument("--frames", type=int, default=4, help="frames per drive")
    p.add_argument("--seed", type=int, default=777, help="the held-out world's seed")
    p.add_argument("--budget", type=float, default=0.3,
                   help="unmatched detections per frame allowed")
    p.add_argument("--kitti-parking", action="store_true",
                   help="the held-out world parks its rows with KITTI's gaps")
    p.add_argument("--kerb-walls", type=probability, default=0.0, metavar="P",
                   help="the held-out world's probability per road side of kerb walls")
    p.add_argument("--tta", action="store_true",
                   help="flip test-time augmentation (CheckpointDetector(flip_tta=True))")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--record", type=Path,
                   default=REPO / "bench" / "results" / "operating_point.json")
    return p


def sweep(predicted: Path, root: Path, classes) -> list[dict]:
    """One row per threshold of :data:`THRESHOLDS`: recall, precision and unmatched boxes."""
    from gadet.models.kitti_predict import score_kitti_object

    rows = []
    for t in THRESHOLDS:
        r = score_kitti_object(predicted, root, classes, score_threshold=t).recall
        found = r.found[0.5]
        precision = found / r.n_detections if r.n_detections else float("nan")
        rows.append({"threshold": t, "recall_bev50": r.recall(0.5), "recall_bev70": r.recall(0.7),
                     "precision_bev50": precision, "detections": r.n_detections,
                     "unmatched": r.n_unmatched, "unmatched_per_frame": r.unmatched_per_frame})
    return rows


def choose(rows: list[dict], budget: float) -> float | None:
    """The lowest threshold whose unmatched detections per frame are within ``budget``."""
    within = [r["threshold"] for r in rows if r["unmatched_per_frame"] <= budget]
    return min(within) if within else None


def markdown(rows: list[dict], chosen: float | None, n_frames: int, n_cars: int) -> str:
    lines = [f"{n_frames} held-out synthetic frames, {n_cars} Cars; chosen threshold: {chosen}",
             "", "| threshold | recall @0.5 | recall @0.7 | precision @0.5 | unmatched / frame |",
             "|---:|---:|---:|---:|---:|"]
    for r in rows:
        mark = "**" if r["threshold"] == chosen else ""
        lines.append(f"| {mark}{r['threshold']:.2f}{mark} | {100 * r['recall_bev50']:.1f} | "
                     f"{100 * r['recall_bev70']:.1f} | {100 * r['precision_bev50']:.1f} | "
                     f"{r['unmatched_per_frame']:.2f} |")
    return "\n".join(lines)


def run(args, work: Path) -> dict:
    from gadet.models.infer import CheckpointDetector
    from gadet.models.kitti_predict import predict_kitti_object, score_kitti_object
    from gadet.models.pretrained import pretrained_checkpoint

    world = work / "world"
    if not world.is_dir():
        chain.run(chain.simulate_cmd(world, drives=args.drives, frames=args.frames,
                                     seed=args.seed, terrain="mixed", workers=args.workers,
                                     style="kitti", randomise=True, roadside_clutter=True,
                                     kitti_parking=args.kitti_parking, layout="kitti-object",
                                     kerb_walls=args.kerb_walls))
    ckpt = args.ckpt if args.ckpt is not None else pretrained_checkpoint()
    detector = CheckpointDetector(ckpt, flip_tta=args.tta)  # no threshold: the sweep applies each
    root = world / "training"
    predict_kitti_object(detector, root, work / "predicted", pictures=False, progress=True)
    rows = sweep(work / "predicted", root, detector.classes)
    chosen = choose(rows, args.budget)
    full = score_kitti_object(work / "predicted", root, detector.classes).recall
    shown = Path(ckpt).resolve()
    shown = shown.relative_to(REPO) if shown.is_relative_to(REPO) else shown
    return {**record_head("operating_point", sys.argv[1:]), "ckpt": str(shown),
            "world": {"drives": args.drives, "frames": args.frames, "seed": args.seed,
                      "style": "kitti", "randomise": True, "roadside_clutter": True,
                      "kitti_parking": args.kitti_parking, "kerb_walls": args.kerb_walls,
                      "terrain": "mixed"},
            "flip_tta": args.tta,
            "frames": full.n_frames, "cars": full.n_targets, "budget": args.budget,
            "chosen_threshold": chosen, "rows": rows,
            "markdown": markdown(rows, chosen, full.n_frames, full.n_targets)}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        record = run(args, args.out)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            record = run(args, Path(tmp))
    write_record(args.record, record)
    return 0 if record["chosen_threshold"] is not None else 1


if __name__ == "__main__":
    sys.exit(main())
