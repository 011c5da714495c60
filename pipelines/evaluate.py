#!/usr/bin/env python
"""Evaluate KITTI-format predictions: the official KITTI object protocol or the paper's 360° one.

Usage::

    .venv/bin/python pipelines/evaluate.py --gt GT_label_2 --pred PRED_label_2 --out OUT \\
        [--protocol {kitti,360}] [--classes Car,Pedestrian,Cyclist] [--iou {default,loose}] \\
        [--calib CALIB_DIR] [--velodyne VELODYNE_DIR] [--no-plots]

``--gt`` and ``--pred`` are KITTI ``label_2`` folders (GT with 15 columns, predictions with 16;
files paired by name; a GT frame without prediction file has no detections). The 360° protocol
also needs ``--calib`` (to take the boxes to the lidar frame) and ``--velodyne`` (to count the
points in each box). Writes ``OUT/metrics.json`` (``{class: {metric: {"R11"|"R40":
{difficulty: AP}}}}``), ``OUT/metrics.md`` (the paper's table layout) and
``OUT/plots/pr_<class>_<metric>_<difficulty>.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gadet.datasets.evaluation import evaluate_360, evaluate_kitti, plot_pr_curves
from gadet.datasets.evaluation.files import (
    ALL_KITTI_CLASSES,
    lidar_arrays,
    parse_classes,
    read_label_folders,
)
from gadet.datasets.evaluation.kitti import KITTI_EVAL_CLASSES


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--gt", type=Path, required=True, help="GT label_2 folder (15 columns)")
    p.add_argument("--pred", type=Path, required=True, help="prediction label_2 folder (16)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--protocol", choices=("kitti", "360"), default="kitti")
    p.add_argument("--classes", default="Car,Pedestrian,Cyclist",
                   help="comma-separated class names")
    p.add_argument("--iou", choices=("default", "loose"), default="default",
                   help="KITTI IoU setting (the 360 protocol always uses 0.7 and 0.5)")
    p.add_argument("--calib", type=Path, help="calib folder (360 protocol)")
    p.add_argument("--velodyne", type=Path, help="velodyne .bin folder (360 protocol)")
    p.add_argument("--no-plots", action="store_true", help="skip the PR-curve PNGs")
    return p


def run(args: argparse.Namespace):
    allowed = KITTI_EVAL_CLASSES if args.protocol == "kitti" else ALL_KITTI_CLASSES
    classes = parse_classes(args.classes, allowed=allowed)
    if args.protocol == "360" and (args.calib is None or args.velodyne is None):
        raise ValueError("--protocol 360: expected --calib and --velodyne folders, got "
                         f"--calib {args.calib} and --velodyne {args.velodyne}")
    folders = read_label_folders(args.gt, args.pred, progress=True)
    if args.protocol == "kitti":
        metrics = evaluate_kitti(folders.gt, folders.pred, classes=classes,
                                 iou_setting=args.iou)
    else:
        a = lidar_arrays(folders, args.calib, args.velodyne, progress=True)
        metrics = evaluate_360(a.gt_boxes, a.gt_names, a.gt_n_points, a.pred_boxes,
                               a.pred_names, a.pred_scores, classes=classes,
                               pred_n_points=a.pred_n_points)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "metrics.json").write_text(json.dumps(metrics.to_dict(), indent=2) + "\n")
    md = metrics.to_markdown()
    if folders.n_missing_pred:
        md += (f"\n{folders.n_missing_pred} of {len(folders.frame_ids)} GT frames had no "
               "prediction file and counted as frames without detections.\n")
    (args.out / "metrics.md").write_text(md)
    if not args.no_plots:
        plot_pr_curves(metrics, args.out / "plots")
    return metrics


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        metrics = run(args)
    except ValueError as err:  # input errors name the file and line: show them, no traceback
        print(f"evaluate.py: error: {err}", file=sys.stderr)
        return 2
    print(metrics.to_markdown())
    print(f"wrote {args.out / 'metrics.json'}, {args.out / 'metrics.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
