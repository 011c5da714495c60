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
  within 50 m of the sensor (labels and detections beyond are left out).

``--score-threshold`` drops detections below it before both (default: keep what the model
writes). It writes ``OUT/report.json`` and ``OUT/report.md`` and prints the table. The real frames
are a test set: nothing here trains or tunes on them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SAMPLE_DATA = Path(os.environ.get("GADET_SAMPLE_DATA", REPO.parent / "shared" / "data"))
AP_RANGE_M = 50.0


def _within(objects, max_range_m: float):
    """The label rows whose location lies within ``max_range_m`` of the camera (BEV)."""
    return [o for o in objects
            if float(np.hypot(o.location[0], o.location[2])) <= max_range_m]


def _recall_frames(dataset, pred_dir: Path, classes, score_threshold: float):
    from gadet.datasets.evaluation.recall import RecallFrame

    frames = []
    for fid in dataset.frame_ids:
        f = dataset[fid]
        table = np.load(pred_dir / "boxes_lidar" / f"{fid}.npy")
        table = table[table[:, 7] >= score_threshold]
        frames.append(RecallFrame(points=f.points, gt_boxes=f.boxes, gt_names=f.names,
                                  pred_boxes=table[:, :7],
                                  pred_names=[classes[int(c)] for c in table[:, 8]]))
    return frames


def _ap_inputs(dataset, pred_dir: Path, score_threshold: float) -> tuple[list, list]:
    """Per frame: the label rows and the detections within :data:`AP_RANGE_M`."""
    from gadet.datasets.evaluation.files import read_predictions

    gt, pred = [], []
    for fid in dataset.frame_ids:
        gt.append(_within(dataset.read_objects(fid), AP_RANGE_M))
        rows = read_predictions(pred_dir / "label_2" / f"{fid}.txt")
        pred.append([o for o in _within(rows, AP_RANGE_M) if o.score >= score_threshold])
    return gt, pred


def official_ap(gt: list, pred: list) -> dict:
    """``{"bev@0.7": {difficulty: AP}, "3d@0.7", "bev@0.5", "3d@0.5"}``: Car, R40, percent."""
    from gadet.datasets.evaluation.kitti import evaluate_kitti_settings

    settings = evaluate_kitti_settings(gt, pred, classes=("Car",),
                                       iou_settings=("strict", "loose"))
    out = {}
    for setting, iou in (("strict", "0.7"), ("loose", "0.5")):
        m = settings[setting]
        for metric in ("bev", "3d"):
            out[f"{metric}@{iou}"] = {d: m.ap("Car", metric, d, recall="R40")
                                      for d in ("easy", "moderate", "hard")}
    return out


def evaluate_folder(detector, folder: Path, out: Path, score_threshold: float) -> dict:
    """Predict on one real folder and return its figures (and the recall frames)."""
    from gadet.datasets.evaluation.recall import region_recall
    from gadet.datasets.kitti.object import KittiObjectDataset
    from gadet.models.kitti_predict import predict_kitti_object

    predict_kitti_object(detector, folder, out, fov="camera", pictures=True, progress=False)
    dataset = KittiObjectDataset(folder, crop_fov=False)
    frames = _recall_frames(dataset, out, list(detector.classes), score_threshold)
    gt, pred = _ap_inputs(dataset, out, score_threshold)
    return {"recall": region_recall(frames), "frames": frames, "gt": gt, "pred": pred,
            "ap": official_ap(gt, pred)}


def _row(name: str, report, ap: dict) -> str:
    cells = [name, str(report.n_frames), str(report.n_targets),
             f"{100 * report.recall(0.5):.1f}", f"{100 * report.recall(0.7):.1f}",
             f"{report.unmatched_per_frame:.2f}"]
    cells += ["/".join(f"{ap[key][d]:.1f}" for d in ("easy", "moderate", "hard"))
              for key in ("bev@0.7", "3d@0.7", "bev@0.5")]
    return "| " + " | ".join(cells) + " |"


HEADER = ("| folder | frames | Cars | recall @0.5 | recall @0.7 | unmatched / frame | "
          "BEV AP@0.7 R40 e/m/h | 3D AP@0.7 R40 e/m/h | BEV AP@0.5 R40 e/m/h |\n"
          "|---|---:|---:|---:|---:|---:|---|---|---|")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ckpt", type=Path, help="checkpoint (default: the shipped weights)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--name", default="model")
    p.add_argument("--folders", nargs="+", default=["kitti_object", "kitti_object_extra"])
    p.add_argument("--score-threshold", type=float, default=0.0)
    args = p.parse_args(argv)

    from gadet.datasets.evaluation.recall import region_recall
    from gadet.models.infer import CheckpointDetector
    from gadet.models.pretrained import pretrained_checkpoint

    ckpt = args.ckpt if args.ckpt is not None else pretrained_checkpoint()
    detector = CheckpointDetector(ckpt)
    results, all_frames, all_gt, all_pred = {}, [], [], []
    for name in args.folders:
        folder = SAMPLE_DATA / name / "training"
        if not folder.is_dir():
            print(f"evaluate_real.py: error: {folder}: not a folder (set GADET_SAMPLE_DATA)",
                  file=sys.stderr)
            return 2
        r = evaluate_folder(detector, folder, args.out / name, args.score_threshold)
        all_frames += r["frames"]
        all_gt += r["gt"]
        all_pred += r["pred"]
        results[name] = r
    total, total_ap = region_recall(all_frames), official_ap(all_gt, all_pred)
    lines = [f"{args.name}: {ckpt}", "", HEADER]
    lines += [_row(n, r["recall"], r["ap"]) for n, r in results.items()]
    lines.append(_row("all", total, total_ap))
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "report.md").write_text(text + "\n")
    record = {"name": args.name, "ckpt": str(ckpt), "score_threshold": args.score_threshold,
              "all": {**total.as_dict(), "ap_r40_cars_50m": total_ap},
              **{n: {**r["recall"].as_dict(), "ap_r40_cars_50m": r["ap"]}
                 for n, r in results.items()}}
    (args.out / "report.json").write_text(json.dumps(record, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
