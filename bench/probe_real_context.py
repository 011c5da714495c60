#!/usr/bin/env python
"""A real Car's best box and score, with and without the points of regions around it.

Usage::

    python bench/probe_real_context.py --frame kitti_object/000002 --car 34.7,-3.2 \
        --remove 28,42,-99,-4.2 [--remove ...] [--ckpt CKPT]

Runs the checkpoint (default: the shipped weights; every detection the model returns, down to
its second stage's own floor) on the frame's whole 360° scan, as ``gadet-predict`` does, and
prints for the labelled Car nearest to ``--car`` (x, y in the lidar frame, metres) the best BEV
IoU of a detection with it and the highest score among the detections at BEV IoU >= 0.5 (0
where there is none): on the scan as it is, then with the points inside each ``--remove``
region (``x_min,x_max,y_min,y_max``, metres, the whole height) taken out.

It is a diagnosis of a test frame (``GADET_SAMPLE_DATA``, default ``../shared/data``): it trains
and tunes nothing, and ``BENCHMARKS.md`` says what each use of it led to.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from pipelines import chain


def floats(text: str) -> tuple[float, ...]:
    """``"1,2,3"`` as floats, or argparse's usage error."""
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas, got {text!r}"
                                         ) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frame", required=True, help="FOLDER/ID under the sample data")
    p.add_argument("--car", type=floats, required=True, help="x,y of the Car (lidar frame, m)")
    p.add_argument("--remove", type=floats, action="append", default=[],
                   help="x_min,x_max,y_min,y_max of points to take out (repeatable)")
    p.add_argument("--ckpt", type=Path, help="checkpoint (default: the shipped weights)")
    return p


def best_match(detector, points: np.ndarray, car: np.ndarray, name: str) -> tuple[float, float]:
    """``(best BEV IoU, best score at IoU >= 0.5)`` of the detections with one (7,) box."""
    from gadet.geometry.boxes import iou_bev

    det = detector(points, name=name)
    if len(det.boxes) == 0:
        return 0.0, 0.0
    iou = iou_bev(car[None], det.boxes[:, :7])[0]
    hit = iou >= 0.5
    return float(iou.max()), float(det.scores[hit].max()) if hit.any() else 0.0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from gadet.datasets.errors import DataFormatError
    from gadet.datasets.kitti.object import KittiObjectDataset
    from gadet.models.infer import CheckpointDetector
    from gadet.models.pretrained import pretrained_checkpoint

    folder, _, frame_id = args.frame.rpartition("/")
    if len(args.car) != 2 or any(len(r) != 4 for r in args.remove):
        print("probe_real_context.py: error: --car takes x,y and --remove "
              "x_min,x_max,y_min,y_max", file=sys.stderr)
        return 2
    try:
        frame = KittiObjectDataset(chain.sample_data() / folder, crop_fov=False)[frame_id]
    except (DataFormatError, FileNotFoundError) as err:  # a missing folder, frame or file
        print(f"probe_real_context.py: error: {err}", file=sys.stderr)
        return 2
    cars = np.flatnonzero([n == "Car" for n in frame.names])
    if len(cars) == 0:
        print(f"probe_real_context.py: error: {args.frame} labels no Car", file=sys.stderr)
        return 2
    k = cars[np.argmin(np.hypot(*(frame.boxes[cars, :2] - np.asarray(args.car)).T))]
    car = frame.boxes[k]
    detector = CheckpointDetector(args.ckpt if args.ckpt else pretrained_checkpoint())
    name = f"kitti-object//{frame_id}"
    print(f"{args.frame}: the Car at x {car[0]:.1f}, y {car[1]:.1f} m "
          f"({car[3]:.2f} m long)\n")
    print("| points | taken out | best BEV IoU | score at IoU >= 0.5 |\n|---|---:|---:|---:|")
    iou, score = best_match(detector, frame.points, car, name)
    print(f"| the scan as it is | 0 | {iou:.2f} | {score:.2f} |")
    for x0, x1, y0, y1 in args.remove:
        p = frame.points
        out = (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
        iou, score = best_match(detector, p[~out], car, name)
        print(f"| without x {x0:g}..{x1:g}, y {y0:g}..{y1:g} | {int(out.sum())} | {iou:.2f} "
              f"| {score:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
