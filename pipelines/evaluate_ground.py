#!/usr/bin/env python
"""Ground evaluation: the local ground surface, a RANSAC plane and Patchwork++ on the same frames.

Usage::

    python pipelines/evaluate_ground.py --source kitti-object --root ../shared/data/kitti_object \\
        --out runs/ground/report.json [--frames N] [--methods ground_surface ransac_plane]
    python pipelines/evaluate_ground.py --source semantickitti --root DIR --out report.json
    python pipelines/evaluate_ground.py --source synthetic --root runs/synthetic --out report.json

``--source`` is one of kitti-object (full 360-degree sweeps), kitti-raw, semantickitti and
synthetic, read by the shard build's source adapters. Writes the JSON report, a markdown table
beside it (``report.md``: the scores, then the leak by class and by distance of the object) and
a BEV PNG of the first frame's ground surface with its ground and non-ground points
(``report.png``, or ``--png``). Metrics: ``gadet.datasets.evaluation.ground``; the time is one
call per frame, with BLAS threads set to 1 (the speed benchmark is ``bench/bench_ground.py``).
Exit codes: 0 done, 2 bad input (a missing or wrong folder, named in the message).
"""

from __future__ import annotations

import os
import sys

# One BLAS thread, set before numpy loads BLAS, so the methods are compared on one core. A
# process that imported numpy already (a test session, a caller's script) keeps its threads.
if "numpy" not in sys.modules:
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
from pathlib import Path  # noqa: E402

from pipelines._args import positive_int  # noqa: E402

PROG = "evaluate_ground.py"
SOURCES = ("kitti-object", "kitti-raw", "semantickitti", "synthetic")
METHODS = ("ground_surface", "ransac_plane", "patchworkpp")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--source", choices=SOURCES, required=True, help="the kind of folder")
    p.add_argument("--root", type=Path, required=True, metavar="DIR", help="the dataset folder")
    p.add_argument("--out", type=Path, required=True, help="the JSON report to write")
    p.add_argument("--frames", type=positive_int, default=None, help="use the first N frames")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS),
                   help="which methods (default: all)")
    p.add_argument("--window-m", type=float, default=None,
                   help="the surface's min-filter window, metres (default: the library's)")
    p.add_argument("--fill-pits", action="store_true",
                   help="fill the height map's pits narrower than 3 cells first")
    p.add_argument("--max-rise-m", type=float, default=None, metavar="M",
                   help="lower surface cells more than M above the coarse ground onto it, "
                        "and cap them M above it limited to its slope (default: off, the "
                        "paper's method; the segmentation setting: "
                        "--window-m 1.7 --fill-pits --max-rise-m 0.3)")
    p.add_argument("--png", type=Path, default=None, help="BEV PNG (default: beside --out)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from gadet.datasets.evaluation.ground_methods import evaluate_ground, open_ground_source
    from gadet.datasets.plots import plot_ground_bev
    from gadet.datasets.shards.sources import frame_keys, iter_frames
    from gadet.geometry.grid import BevGrid
    from gadet.geometry.ground import window_cells

    try:
        source = open_ground_source(args.source, args.root)
        keys = frame_keys(source, max_frames=args.frames)
    except ValueError as exc:
        print(f"{PROG}: error: --root ({args.source}): {exc}", file=sys.stderr)
        return 2
    if not keys:
        print(f"{PROG}: error: --root ({args.source}): {args.root}: holds no frames",
              file=sys.stderr)
        return 2
    surface = {"fill_pits": args.fill_pits, "max_rise_m": args.max_rise_m}
    if args.max_rise_m is not None and not (math.isfinite(args.max_rise_m)
                                            and args.max_rise_m >= 0):
        print(f"{PROG}: error: --max-rise-m: expected a finite value >= 0, got "
              f"{args.max_rise_m}", file=sys.stderr)
        return 2
    if args.window_m is not None:
        try:
            window_cells(args.window_m, BevGrid().cell_size_m)
        except ValueError as exc:
            print(f"{PROG}: error: --window-m: {exc}", file=sys.stderr)
            return 2
        surface["window_m"] = args.window_m
    result = evaluate_ground(iter_frames(source, keys), methods=tuple(args.methods),
                             source=f"{args.source}:{args.root}", total=len(keys),
                             progress=not args.no_progress, **surface)
    report = result.to_dict()
    report["settings"]["torch_imported"] = "torch" in sys.modules
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    md = args.out.with_suffix(".md")
    md.write_text(result.to_markdown())
    png = args.png or args.out.with_suffix(".png")
    first = source.load(*keys[0])
    keep = [n != "DontCare" for n in first.names]
    plot_ground_bev(first.points, png, boxes=first.boxes[keep] if any(keep) else None,
                    title=f"{args.source} frame {first.frame_id}: ground surface, "
                          "ground / non-ground")
    print(result.to_markdown())
    print(f"wrote {args.out}, {md} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
