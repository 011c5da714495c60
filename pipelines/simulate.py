#!/usr/bin/env python
"""Simulate a synthetic lidar dataset in a real KITTI layout.

Usage::

    .venv/bin/python pipelines/simulate.py --out runs/synthetic --drives 4 --frames 20 \
        --terrain hilly --seed 0 [--layout kitti-raw|kitti-object] [--workers 2] \
        [--azimuth-steps 2000]

``kitti-raw`` writes ``<out>/2030_01_01/2030_01_01_drive_<nnnn>_sync/`` drives (read them with
``gadet.datasets.kitti.raw.KittiRawDrive(out, "2030_01_01", "0001")``); ``kitti-object`` writes
``<out>/training/`` (``gadet.datasets.kitti.object.KittiObjectDataset(out)``). An output folder
that holds anything else is refused before anything is written.
"""

from __future__ import annotations

import argparse
import sys

from gadet.datasets.synthetic.dataset import simulate_dataset
from gadet.datasets.synthetic.drive import TERRAIN_CHOICES
from gadet.datasets.synthetic.writers import LAYOUTS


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
    p.add_argument("--out", required=True, help="dataset root (absent or empty)")
    p.add_argument("--drives", type=_positive, required=True)
    p.add_argument("--frames", type=_positive, required=True, help="frames per drive (10 Hz)")
    p.add_argument("--terrain", choices=TERRAIN_CHOICES, required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--layout", choices=LAYOUTS, default="kitti-raw")
    p.add_argument("--workers", type=_positive, default=1)
    p.add_argument("--azimuth-steps", type=_positive, default=2000)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        written = simulate_dataset(
            args.out, drives=args.drives, frames=args.frames, terrain=args.terrain,
            seed=args.seed, layout=args.layout, workers=args.workers,
            azimuth_steps=args.azimuth_steps,
        )
    except ValueError as exc:
        print(f"simulate.py: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {len(written)} drive(s) of {args.frames} frame(s) under {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
