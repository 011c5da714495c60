#!/usr/bin/env python
"""Ground benchmark: the local ground surface, a RANSAC plane and Patchwork++ on the same frames.

Usage::

    .venv/bin/python pipelines/bench_ground.py --kitti-object ../shared/data/kitti_object \\
        --out runs/ground/report.json [--frames N] [--repeats 3] [--png PATH]
    .venv/bin/python pipelines/bench_ground.py --semantickitti DIR --out report.json
    .venv/bin/python pipelines/bench_ground.py --synthetic runs/synthetic --out report.json

Writes the JSON report, a markdown table beside it (``report.md``) and a BEV PNG of the first
frame's ground surface with its ground and non-ground points (``report.png``, or ``--png``).
Times are per call on one core: BLAS/OpenMP threads are set to 1 before numpy loads, and the
process is pinned to one CPU where the OS allows. Metrics: ``gadet.datasets.ground_benchmark``.
Exit codes: 0 done, 2 bad input (a missing or wrong folder, named in the message).
"""

from __future__ import annotations

import os

# One core, before numpy (or anything that loads BLAS) is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--kitti-object", type=Path, metavar="DIR",
                     help="KITTI object folder (training/ or its parent), full 360-degree sweeps")
    src.add_argument("--semantickitti", type=Path, metavar="DIR",
                     help="SemanticKITTI folder holding sequences/")
    src.add_argument("--synthetic", type=Path, metavar="DIR",
                     help="a folder written by pipelines/simulate.py (either layout)")
    p.add_argument("--out", type=Path, required=True, help="the JSON report to write")
    p.add_argument("--frames", type=_positive, default=None, help="use the first N frames")
    p.add_argument("--repeats", type=_positive, default=3, help="timed calls per frame and method")
    p.add_argument("--methods", nargs="+", default=None,
                   help="subset of ground_surface ransac_plane patchworkpp (default: all)")
    p.add_argument("--window-m", type=float, default=None,
                   help="the surface's min-filter window, metres (default: the library's, 1.9)")
    p.add_argument("--fill-pits", action="store_true",
                   help="fill the height map's pits narrower than 3 cells first (with "
                        "--window-m 1.7: the segmentation setting)")
    p.add_argument("--png", type=Path, default=None, help="BEV PNG (default: beside --out)")
    p.add_argument("--no-pin", action="store_true", help="do not pin the process to one CPU")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from gadet.datasets.ground_benchmark import (
        METHODS,
        BenchmarkInputError,
        open_frames,
        pin_one_core,
        plot_ground_bev,
        run_benchmark,
    )
    from gadet.geometry.grid import BevGrid

    kind, root = next((k, v) for k, v in (("kitti-object", args.kitti_object),
                                          ("semantickitti", args.semantickitti),
                                          ("synthetic", args.synthetic)) if v is not None)
    methods = tuple(args.methods) if args.methods else METHODS
    bad = [m for m in methods if m not in METHODS]
    if bad:
        print(f"bench_ground.py: error: unknown methods {bad}; choose from {METHODS}",
              file=sys.stderr)
        return 2
    try:
        loaders = open_frames(kind, root, max_frames=args.frames)
    except BenchmarkInputError as exc:
        print(f"bench_ground.py: error: --{kind}: {exc}", file=sys.stderr)
        return 2
    cpu = None if args.no_pin else pin_one_core()
    surface = {"fill_pits": args.fill_pits}
    if args.window_m is not None:
        from gadet.geometry.ground import window_cells

        try:
            window_cells(args.window_m, BevGrid().cell_size_m)
        except ValueError as exc:
            print(f"bench_ground.py: error: --window-m: {exc}", file=sys.stderr)
            return 2
        surface["window_m"] = args.window_m
    result = run_benchmark((load() for load in loaders), methods=methods, repeats=args.repeats,
                           source=f"{kind}:{root}", total=len(loaders), **surface)
    report = result.to_dict()
    report["settings"]["pinned_cpu"] = cpu
    report["settings"]["torch_imported"] = "torch" in sys.modules
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    md = args.out.with_suffix(".md")
    md.write_text(result.to_markdown())
    png = args.png or args.out.with_suffix(".png")
    first = loaders[0]()
    boxes = first.boxes[[n != "DontCare" for n in first.names]] if len(first.names) else None
    plot_ground_bev(first.points, png, boxes=boxes,
                    title=f"{kind} frame {first.frame_id}: ground surface, ground / non-ground")
    print(result.to_markdown())
    print(f"wrote {args.out}, {md} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
