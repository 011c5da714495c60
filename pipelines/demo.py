#!/usr/bin/env python
"""The main job, end to end on CPU: simulate -> shards -> train -> predict -> evaluate -> report.

Usage::

    make demo          # = .venv/bin/python pipelines/demo.py --out runs/demo
    .venv/bin/python pipelines/demo.py --out runs/demo [--steps 900] [--seed 0]
    .venv/bin/python pipelines/demo.py --kitti-root ~/data/kitti --out runs/kitti_demo

On its embedded default (the synthetic world) it:

1. simulates a small hilly 360° world, training drives from one seed and held-out drives from
   another (``pipelines/simulate.py``, KITTI raw layout);
2. builds webdataset shards, the parquet index and the GT database for both, and MCAP files for
   the held-out drives (``pipelines/build_shards.py``);
3. trains the ground-surface detector for a CPU budget (``pipelines/train.py fit`` with
   ``configs/demo.yaml``);
4. predicts on the held-out drives (``train.py predict``: KITTI label_2 + lidar-frame boxes);
5. evaluates with the paper's 360° protocol (distance and point-density bins, IoU 0.7 / 0.5);
6. runs the ground evaluation (``pipelines/evaluate_ground.py``) on the held-out drives;
7. runs its model and the shipped pretrained weights (:mod:`gadet.models.pretrained`, trained
   on the synthetic world only) on real labelled KITTI frames, where there are any: ``--real-frames
   DIR`` (a KITTI object split folder), by default the sample data's ``kitti_object/training``
   (``GADET_SAMPLE_DATA``, else ``../shared/data`` beside the repository);
8. writes ``<out>/report.md`` with the AP tables, each saying whether its frames are synthetic or
   real, the ground table, the time per stage and the MCAP paths, PNGs under
   ``<out>/pictures/`` and the checkpoint ``<out>/model.ckpt``.

``--kitti-root DIR`` runs the same chain on a real download instead: a KITTI object folder
(``DIR/training/velodyne``; frames split 80/20 by id, or by ``DIR/ImageSets/{train,val}.txt``
when present) or a KITTI raw folder (``DIR/<date>/<date>_drive_<n>_sync``; the last drive is
held out). Everything else is the same code.

The demo is sized to finish within about 10 minutes on 2 cores; ``--steps`` trades time for AP.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from pipelines import chain

DEMO_CONFIG = chain.REPO / "configs" / "demo.yaml"


def default_real_frames() -> Path | None:
    """The sample data's labelled real frames, where they are (else None)."""
    folder = chain.sample_data() / "kitti_object" / "training"
    return folder if (folder / "velodyne").is_dir() else None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=chain.REPO / "runs" / "demo")
    p.add_argument("--kitti-root", type=Path, default=None,
                   help="a KITTI object or raw folder instead of the synthetic world")
    p.add_argument("--config", type=Path, default=DEMO_CONFIG)
    chain.add_world_arguments(p, drives=4, frames=12, heldout_drives=2, heldout_frames=6)
    p.add_argument("--ground", choices=("surface", "plane"), default="surface")
    p.add_argument("--real-frames", type=Path, default=None,
                   help="labelled real KITTI object frames to score both models on (default: "
                   "the sample data's kitti_object/training, where it exists)")
    return p


# -- data ------------------------------------------------------------------------------------------


def synthetic_data(args, times: chain.StageTimes) -> tuple[Path, Path, Path, str]:
    """Simulate and shard the synthetic world; returns (train set, held-out set, world, source)."""
    return (*chain.synthetic_world(args, args.out, times), "synthetic")


def kitti_data(args, times: chain.StageTimes) -> tuple[Path, Path, Path, str]:
    """Shard a real KITTI object or raw download into a train and a held-out set."""
    root = args.kitti_root.expanduser().resolve()
    train, heldout = args.out / "shards" / "train", args.out / "shards" / "heldout"
    if (root / "training" / "velodyne").is_dir():
        sets = root / "ImageSets"
        if (sets / "train.txt").is_file() and (sets / "val.txt").is_file():
            split_train, split_val = ["--split", "train"], ["--split", "val"]
        else:
            ids = sorted(p.stem for p in (root / "training" / "velodyne").glob("*.bin"))
            cut = max(1, int(round(0.8 * len(ids))))
            if cut >= len(ids):
                raise SystemExit(f"demo.py: {root}/training/velodyne: need at least 2 frames")
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "train_ids.txt").write_text("\n".join(ids[:cut]) + "\n")
            (args.out / "heldout_ids.txt").write_text("\n".join(ids[cut:]) + "\n")
            split_train = ["--split-file", str(args.out / "train_ids.txt")]
            split_val = ["--split-file", str(args.out / "heldout_ids.txt")]
        times.add("build shards", chain.run(chain.build_cmd(
            "kitti-object", root, train, workers=args.workers, extra=split_train)))
        times.add("build shards", chain.run(chain.build_cmd(
            "kitti-object", root, heldout, mcap=True, workers=args.workers, extra=split_val)))
        return train, heldout, root, "kitti-object"
    drives = sorted(root.glob("*/*_drive_*_sync"))
    if len(drives) < 2:
        raise SystemExit(f"demo.py: {root}: neither a KITTI object folder (training/velodyne) nor "
                         "a KITTI raw folder with at least 2 <date>/<date>_drive_<n>_sync drives")
    # one folder per set, of links to the drives, keeps build_shards' "every drive under --root"
    for name, chosen in (("train", drives[:-1]), ("heldout", drives[-1:])):
        link_root = args.out / "raw_links" / name
        for d in chosen:
            (link_root / d.parent.name).mkdir(parents=True, exist_ok=True)
            target = link_root / d.parent.name / d.name
            if not target.exists():
                target.symlink_to(d, target_is_directory=True)
            for calib in d.parent.glob("calib_*.txt"):
                if not (link_root / d.parent.name / calib.name).exists():
                    (link_root / d.parent.name / calib.name).symlink_to(calib)
        times.add("build shards", chain.run(chain.build_cmd(
            "kitti-raw", link_root, train if name == "train" else heldout,
            mcap=name == "heldout", workers=args.workers)))
    return train, heldout, args.out / "raw_links" / "heldout", "kitti-raw"


# -- train, predict, evaluate ----------------------------------------------------------------------


#: KITTI object labels cover only the camera's view: its demo region is the front, at about the
#: cell count of the synthetic demo's 80 x 32 m. (x range, y range), metres.
KITTI_OBJECT_REGION_M = ([0.0, 48.0], [-24.0, 24.0])


def region_overrides(source: str) -> list[str]:
    """The CLI overrides of the data region for ``source`` (none but for KITTI object)."""
    if source != "kitti-object":
        return []
    (x0, x1), (y0, y1) = KITTI_OBJECT_REGION_M
    grid = "--data.transform.grid"
    return [f"{grid}.x_min_m={x0}", f"{grid}.x_max_m={x1}", f"{grid}.y_min_m={y0}",
            f"{grid}.y_max_m={y1}"]


def run_settings(cfg: dict, ground: str, source: str = ""):
    """The input settings the run trains with: the config's ``data.transform``, the ground model
    of ``--ground`` and the region of ``source`` (:func:`region_overrides`)."""
    from dataclasses import replace

    from gadet.models.settings import from_plain
    from gadet.models.transform import TransformSettings

    settings = from_plain(TransformSettings, cfg["data"].get("transform", {})).replace(
        ground=ground)
    if source == "kitti-object":
        (x0, x1), (y0, y1) = KITTI_OBJECT_REGION_M
        grid = replace(settings.grid, x_min_m=x0, x_max_m=x1, y_min_m=y0, y_max_m=y1)
        settings = settings.replace(grid=grid)
    return settings


def train_and_predict(args, train: Path, heldout: Path, times: chain.StageTimes,
                      calib_dir: Path | None, source: str) -> Path:
    """Fit and predict; the checkpoint is copied to ``<out>/model.ckpt``."""
    ckpt, pred = chain.fit_and_predict(
        args, config=args.config, ground=args.ground, train=train, heldout=heldout,
        run_dir=args.out / "train", times=times,
        extra=region_overrides(source),
        predict_extra=[] if calib_dir is None else [f"--prediction_writer.calib_dir={calib_dir}"],
    )
    shutil.copyfile(ckpt, args.out / "model.ckpt")
    return pred


def kitti_protocol(args, root: Path, pred: Path, eval_frames: list, classes) -> float:
    """KITTI object frames also get the official protocol, through pipelines/evaluate.py.

    Its ``--gt`` is a folder of links to the held-out frames' label files only, since a GT frame
    without a prediction file counts as one with no detections.
    """
    gt = args.out / "eval_kitti" / "gt_label_2"
    gt.mkdir(parents=True, exist_ok=True)
    for f in eval_frames:
        frame_id = f.key.rsplit("/", 1)[-1]
        link = gt / f"{frame_id}.txt"
        if not link.exists():
            link.symlink_to(root / "training" / "label_2" / f"{frame_id}.txt")
    return chain.run(chain.python(
        "evaluate.py", "--gt", gt, "--pred", pred / "kitti-object" / "label_2",
        "--protocol", "kitti", "--classes", ",".join(classes),
        "--out", args.out / "eval_kitti"))


#: The ground benchmark's frame cap: enough for stable medians, and minutes even on a full download.
GROUND_FRAMES = 50


def ground_benchmark(args, world: Path, source: str, times: chain.StageTimes) -> dict | None:
    """The ground evaluation on the held-out data (None for a source it does not read)."""
    if source not in ("synthetic", "kitti-object", "kitti-raw"):
        return None
    out = args.out / "ground" / "report.json"
    times.add("ground benchmark", chain.run(chain.python(
        "evaluate_ground.py", "--source", source, "--root", world, "--out", out,
        "--frames", GROUND_FRAMES)))
    return json.loads(out.read_text())


# -- pictures --------------------------------------------------------------------------------------


def pictures(args, settings, frames: list, pred_frames: list, times: chain.StageTimes,
             ) -> list[Path]:
    """Anchors before/after pruning and detections against the GT on held-out frames."""
    t0 = time.perf_counter()
    from gadet.datasets.plots import plot_anchors, plot_detections
    from gadet.geometry.anchors import generate_anchors
    from gadet.models.data.encoder import FrameEncoder

    enc = FrameEncoder(settings)
    grid = enc.grid
    extent = ((grid.x_min_m, grid.x_max_m), (grid.y_min_m, grid.y_max_m))
    out = args.out / "pictures"
    written = []
    frame = frames[0]
    pts = enc.crop_points(frame.points)
    ground = enc.ground_model(pts)
    counted = pts if enc.prune == "all" else pts[~ground.is_ground(pts)]
    anchors = generate_anchors(counted, grid, ground, enc.anchor_sizes,
                               stride_m=enc.anchor_stride_m, min_points=enc.min_points)
    written.append(plot_anchors(pts, anchors.boxes, anchors.keep, out / "anchors_pruning.png",
                                extent=extent, title=f"ground-aware anchors ({enc.prune} points "
                                f"counted), {frame.drive} frame {frame.frame_id}"))
    wanted = {c.lower() for c in settings.classes}
    for k, f in enumerate(pred_frames[: min(2, len(pred_frames))]):
        gt = np.array([n.lower() in wanted for n in f.gt_names], bool)
        written.append(plot_detections(
            f.points, f.gt_boxes[gt], f.pred_boxes, f.pred_scores,
            out / f"detections_{k}.png", extent=extent,
            title=f"held-out {f.key}: detections (red) vs ground truth (green)"))
    times.add("pictures", time.perf_counter() - t0)
    return written


# -- report ----------------------------------------------------------------------------------------


def ground_table(report: dict | None) -> str:
    if report is None:
        return "_No ground evaluation for this source._"
    keys = ["ms_per_frame_median", "precision", "recall", "f1", "leak", "flat_recall"]
    rows = ["| method | " + " | ".join(keys) + " |", "|---|" + "---:|" * len(keys)]
    for name, m in report.get("methods", {}).items():
        cells = []
        for k in keys:
            v = m.get(k) if isinstance(m, dict) else None
            cells.append("–" if v is None else (f"{v:.2f}" if k.startswith("ms") else
                                                 f"{100 * v:.2f} %"))
        note = m.get("note") if isinstance(m, dict) else None
        rows.append(f"| {name}{' (' + note + ')' if note else ''} | " + " | ".join(cells) + " |")
    return f"{report.get('frames', '?')} frames.\n\n" + "\n".join(rows)


def demote(markdown: str) -> str:
    """Push an evaluator's headings two levels down, to nest them in the report."""
    return "\n".join("##" + line if line.startswith("#") else line
                     for line in markdown.splitlines())


def kitti_section(args) -> list[str]:
    md = args.out / "eval_kitti" / "metrics.md"
    if not md.is_file():
        return []
    return ["## Detection (official KITTI object protocol, held-out frames)", "",
            demote(md.read_text()), ""]


def real_frames_section(args, times: chain.StageTimes) -> list[str]:
    """The demo model and the shipped weights on labelled real KITTI frames (report lines)."""
    folder = args.real_frames or default_real_frames()
    head = ["## On real KITTI frames", ""]
    if folder is None:
        return head + ["Not run: no labelled real frames (pass `--real-frames DIR`, a KITTI "
                       "object split folder, or set `GADET_SAMPLE_DATA`).", ""]
    from gadet.models.infer import CheckpointDetector
    from gadet.models.kitti_predict import (
        ceiling_score,
        predict_kitti_object,
        score_kitti_object,
        score_table,
    )
    from gadet.models.pretrained import PRETRAINED_CAR, default_score_threshold

    t0 = time.perf_counter()
    models = {"this demo's model (synthetic hilly world)": args.out / "model.ckpt"}
    if PRETRAINED_CAR.is_file():
        models["pretrained weights (synthetic, KITTI style; score >= "
               f"{default_score_threshold(PRETRAINED_CAR):g})"] = PRETRAINED_CAR
    rows = {}
    for k, (name, ckpt) in enumerate(models.items()):
        detector = CheckpointDetector(ckpt, score_threshold=default_score_threshold(ckpt))
        out = args.out / "real" / f"model_{k}"
        predict_kitti_object(detector, folder, out, progress=False)
        rows[name] = score_kitti_object(out, folder, detector.classes)
    rows["the labels as detections (the ceiling)"] = ceiling_score(folder)
    times.add("real frames", time.perf_counter() - t0)
    return head + [
        f"`{folder}`: real frames, real labels. Neither model was trained on a real label. "
        "Cars with at least one point 0 to 40 m ahead and within 16 m to each side: recall at BEV "
        "IoU 0.5 and 0.7, and detections there per frame with no vehicle under them; the "
        "official AP (R40) for Cars within 50 m, camera view. On so few frames even the labels "
        "score far below 100 (the last row): the devkit's R40 sampling moves one recall step "
        "per true positive.", "", score_table(rows).replace("| folder |", "| model |"), "",
        "BEV pictures of the detections: `real/model_*/bev/`.", ""]


def write_report(args, settings, metrics, ground, times, pictures_written, heldout: Path,
                 source: str, real: list[str]) -> Path:
    mcaps = sorted((heldout / "mcap").glob("*.mcap")) if (heldout / "mcap").is_dir() else []
    g = settings.grid
    rel = [p.relative_to(args.out) for p in pictures_written]
    lines = [
        "# gadet demo report",
        "",
        f"Source: **{source}**"
        + (f" (`{args.kitti_root}`)" if args.kitti_root else
           f"; {args.train_drives} training drives x {args.train_frames} frames (seed {args.seed}),"
           f" {args.heldout_drives} held-out drives x {args.heldout_frames} frames "
           f"(seed {args.seed + 1000}), hilly terrain."),
        f"Detector: ground = **{args.ground}**, region x {[g.x_min_m, g.x_max_m]} m, "
        f"y {[g.y_min_m, g.y_max_m]} m at {g.cell_size_m} m, classes "
        f"{list(settings.classes)}; checkpoint `model.ckpt`.",
        "",
        "## Detection (360° protocol, held-out drives"
        + (", synthetic world)" if source == "synthetic" else ")"),
        "",
        ("The figures of this section and of the ground segmentation benchmark come from the "
         "synthetic world (simulated drives and their exact labels); only the section on real "
         "KITTI frames is real. " if source == "synthetic" else "")
        + "GT outside the BEV region or without a single lidar point is not counted "
        "(see pipelines/chain.py).",
        "",
        demote(metrics.to_markdown()),
        "",
        *kitti_section(args),
        "## Ground segmentation benchmark (held-out drives)",
        "",
        ground_table(ground),
        "",
        *real,
        "## Time per stage",
        "",
        times.to_markdown(),
        "",
        "## Files",
        "",
        *[f"- MCAP (open in Foxglove): `{p}`" for p in mcaps],
        f"- metrics: `{(args.out / 'eval' / 'metrics.json').relative_to(args.out)}`, PR curves "
        "under `eval/plots/`",
        "",
        *[f"![{p.stem}]({p})" for p in rel],
        "",
    ]
    path = args.out / "report.md"
    path.write_text("\n".join(lines))
    return path


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.out = args.out.resolve()
    args.out.mkdir(parents=True, exist_ok=True)
    cfg = chain.load_yaml(args.config)
    classes = list(run_settings(cfg, args.ground).classes)
    times = chain.StageTimes()
    if args.kitti_root is None:
        train, heldout, world, source = synthetic_data(args, times)
        calib_dir = None
    else:
        train, heldout, world, source = kitti_data(args, times)
        calib_dir = world / "training" / "calib" if source == "kitti-object" else None
    pred = train_and_predict(args, train, heldout, times, calib_dir, source)
    settings = run_settings(cfg, args.ground, source)
    grid = settings.grid

    t0 = time.perf_counter()
    from gadet.datasets.evaluation import plot_pr_curves

    eval_frames = chain.load_eval_frames(heldout, pred, classes, (grid.x_min_m, grid.x_max_m),
                                         (grid.y_min_m, grid.y_max_m))
    metrics = chain.evaluate_frames(eval_frames, classes)
    chain.write_json(args.out / "eval" / "metrics.json", metrics.to_dict())
    (args.out / "eval" / "metrics.md").write_text(metrics.to_markdown())
    plot_pr_curves(metrics, args.out / "eval" / "plots")
    times.add("evaluate", time.perf_counter() - t0)
    if source == "kitti-object":
        times.add("evaluate", kitti_protocol(args, world, pred, eval_frames, classes))

    ground = ground_benchmark(args, world, source, times)
    frames = chain.read_shard_frames(heldout)
    written = pictures(args, settings, frames, eval_frames, times)
    for png in (f"pr_{classes[0]}_bev_iou0.5_distance_easy.png",
                f"pr_{classes[0]}_bev_iou0.5_distance_hard.png"):
        if (args.out / "eval" / "plots" / png).is_file():
            written.append(args.out / "eval" / "plots" / png)
    ground_png = args.out / "ground"
    written += sorted(ground_png.glob("*.png")) if ground_png.is_dir() else []
    real = real_frames_section(args, times) if source == "synthetic" else []
    report = write_report(args, settings, metrics, ground, times, written, heldout, source, real)
    head = chain.headline(metrics, classes[0])
    chain.write_json(args.out / "summary.json", {"headline_R40": head, "seconds": times.seconds})
    print(f"\n{classes[0]} AP (R40): " + ", ".join(
        f"{k} {v:.1f}" for k, v in head.items() if k.startswith(("bev@0.5", "3d@0.7"))
        and not np.isnan(v)))
    print(f"demo done in {times.total():.0f} s: {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
