#!/usr/bin/env python
"""A checkpoint on the 19 real KITTI frames: recall, unmatched boxes and the official AP.

Usage::

    python bench/evaluate_real.py --ckpt MODEL.ckpt --out runs/real/NAME [--name NAME]
        [--folders kitti_object kitti_object_extra] [--score-threshold 0.3]

For each folder of the sample data (``GADET_SAMPLE_DATA``, default ``../shared/data``) it runs
``gadet-predict --kitti-object`` (camera view, pictures in ``OUT/<folder>/bev``), then reports,
per folder and over all of them:

- recall of the Cars with >= 1 lidar point whose centre lies 0 to 40 m ahead and within 16 m to
  each side, at BEV IoU 0.5 and 0.7, and the detections there per frame with no Car, Van or
  Truck under them (:func:`gadet.datasets.evaluation.recall.region_recall`);
- the official KITTI AP (R40; BEV and 3D at IoU 0.7 and 0.5; easy, moderate, hard) for Cars
  within 50 m of the sensor (labels and detections beyond are left out);
- the same figures for the labels themselves as detections: on so few frames even a perfect
  detector's official AP is far below 100 (:func:`gadet.models.kitti_predict.ceiling_score`).

``--score-threshold`` drops detections below it before both (default: what ``gadet-predict``
applies, the shipped weights' operating threshold for them and 0 for any other checkpoint). It
writes ``OUT/report.json`` and ``OUT/report.md`` and prints the table. The real frames are a test
set: nothing here trains or tunes on them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipelines import chain


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ckpt", type=Path, help="checkpoint (default: the shipped weights)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--name", default="model")
    p.add_argument("--folders", nargs="+", default=["kitti_object", "kitti_object_extra"])
    p.add_argument("--score-threshold", type=float, default=None)
    p.add_argument("--tta", action="store_true",
                   help="flip test-time augmentation (CheckpointDetector(flip_tta=True))")
    args = p.parse_args(argv)

    from gadet.models.infer import CheckpointDetector
    from gadet.models.kitti_predict import (
        ceiling_score,
        pooled_score,
        predict_kitti_object,
        score_kitti_object,
        score_table,
    )
    from gadet.models.pretrained import default_score_threshold, pretrained_checkpoint

    ckpt = args.ckpt if args.ckpt is not None else pretrained_checkpoint()
    if args.score_threshold is None:
        args.score_threshold = default_score_threshold(ckpt)
    detector = CheckpointDetector(ckpt, score_threshold=args.score_threshold,
                                  flip_tta=args.tta)
    root = chain.sample_data()
    scores = {}
    for name in args.folders:
        folder = root / name / "training"
        if not folder.is_dir():
            print(f"evaluate_real.py: error: {folder}: not a folder (set GADET_SAMPLE_DATA)",
                  file=sys.stderr)
            return 2
        predict_kitti_object(detector, folder, args.out / name, progress=False)
        scores[name] = score_kitti_object(args.out / name, folder, detector.classes,
                                          score_threshold=args.score_threshold)
    ceilings = {f"{n}, labels as detections": ceiling_score(root / n / "training")
                for n in args.folders}
    if len(scores) > 1:
        scores["all"] = pooled_score(list(scores.values()))
        ceilings["all, labels as detections"] = pooled_score(list(ceilings.values()))
    scores.update(ceilings)
    text = f"{args.name}: {ckpt}, score >= {args.score_threshold:g}\n\n{score_table(scores)}"
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "report.md").write_text(text + "\n")
    record = {"name": args.name, "ckpt": str(ckpt), "score_threshold": args.score_threshold,
              **{n: {**s.recall.as_dict(), "ap_r40_cars_50m": s.ap} for n, s in scores.items()}}
    (args.out / "report.json").write_text(json.dumps(record, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
