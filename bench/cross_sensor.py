#!/usr/bin/env python
"""Cross-sensor detection: one world rendered by several lidars, two models, one table.

Usage::

    .venv/bin/python bench/cross_sensor.py [--out runs/cross_sensor] [--steps 2000] [--seed 0]
        [--train-worlds 12] [--heldout-drives 4]

The paper says a model trained on one Velodyne "works seamlessly" on point clouds from others.
This bench trains the detector of ``configs/ablation.yaml`` (Car, a 100 x 32 m 360° region at
0.2 m) twice, with the same seed, steps and worlds:

- **hdl64e**: the training worlds rendered by KITTI's HDL-64E alone;
- **randomised**: the same worlds, each rendered by another sensor or rig of
  :data:`TRAIN_MIX` (several sensors and rigs in one training set).

Each model then predicts on held-out worlds (seed + 1000) rendered by each of :data:`EVAL` (the
same world, sensor for sensor, like for like), and the paper's 360° protocol scores it: AP R40,
BEV and 3D at IoU 0.5 and 0.7, by distance and point bins. The frames of every sensor and rig are
in the vehicle frame of :mod:`gadet.datasets.synthetic.rig` (KITTI's lidar frame, 1.73 m above
the road), so one model reads all of them.

Training worlds are one drive per seed (``seed + k``), merged into one KITTI raw root by
symlinks (a drive folder per world), so that one shard build, one GT database and one training
run see them all. Writes ``bench/results/cross_sensor.json`` and prints the table.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shutil
import sys
from pathlib import Path

from _machine import machine  # bench/, the script's folder, is on sys.path

from gadet.models.settings import from_plain
from gadet.models.transform import TransformSettings
from pipelines import chain

REPO = Path(__file__).resolve().parents[1]

RESULT = REPO / "bench" / "results" / "cross_sensor.json"
CONFIG = REPO / "configs" / "ablation.yaml"
RIGS = REPO / "configs" / "rigs"
#: What renders the k-th training world of the randomised set (cycled).
TRAIN_MIX = ("hdl64e", "vlp32c", "os1_128", "vlp16", "rig:two_vlp32c_roof",
             "rig:hdl64_plus_4_vlp16")
#: What renders the held-out worlds.
EVAL = ("hdl64e", "vlp32c", "os1_128", "rig:two_vlp32c_roof")
DATE = "2030_01_01"


def sensor_args(name: str) -> list[str]:
    """``--sensor NAME`` or ``--rig configs/rigs/NAME.yaml`` for ``name`` (``rig:NAME``)."""
    if name.startswith("rig:"):
        return ["--rig", str(RIGS / f"{name[4:]}.yaml")]
    return ["--sensor", name]


def simulate(out: Path, *, drives: int, frames: int, seed: int, sensor: str, workers: int,
             times: chain.StageTimes) -> Path:
    """One world (once) in the KITTI raw layout, rendered by ``sensor``."""
    if not (out / "synthetic.json").is_file():
        times.add("simulate", chain.run(chain.python(
            "simulate.py", "--out", out, "--drives", drives, "--frames", frames,
            "--terrain", "hilly", "--seed", seed, "--workers", workers, *sensor_args(sensor))))
    return out


def merge_drives(worlds: list[Path], out: Path) -> Path:
    """One KITTI raw root whose drive ``k + 1`` is the first drive of ``worlds[k]`` (symlinks).

    The date folder's calibration files and ``synthetic.json`` are the first world's: every
    world of the simulator shares KITTI's calibration.
    """
    if out.exists():
        shutil.rmtree(out)
    day = out / DATE
    day.mkdir(parents=True)
    for f in (worlds[0] / DATE).glob("calib_*.txt"):
        shutil.copyfile(f, day / f.name)
    manifest = json.loads((worlds[0] / "synthetic.json").read_text())
    manifest["drives"] = len(worlds)
    (out / "synthetic.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    for k, world in enumerate(worlds):
        (drive,) = sorted((world / DATE).glob(f"{DATE}_drive_*_sync"))[:1]
        (day / f"{DATE}_drive_{k + 1:04d}_sync").symlink_to(drive.resolve())
    return out


def build(root: Path, out: Path, *, workers: int, times: chain.StageTimes,
          mcap: bool = False) -> Path:
    if out.exists():
        shutil.rmtree(out)
    times.add("build shards", chain.run(chain.build_cmd("synthetic", root, out, workers=workers,
                                                        mcap=mcap)))
    return out


def predict(config: Path, ckpt: Path, heldout: Path, out: Path, times: chain.StageTimes) -> Path:
    """``train.py predict`` of a checkpoint on a held-out shard set (settings from the ckpt)."""
    if out.exists():
        shutil.rmtree(out)
    times.add("predict", chain.run(chain.python(
        "train.py", "predict", "--config", config, f"--ckpt_path={ckpt}",
        f"--data.predict_shards={chain.shard_glob(heldout)}",
        f"--trainer.default_root_dir={out.parent / 'predict_logs'}",
        f"--prediction_writer.output_dir={out}")))
    return out


def table(results: dict, metrics=("bev@0.5", "bev@0.7", "3d@0.5", "3d@0.7")) -> str:
    """Markdown: one row per model and evaluated sensor; AP R40 by bin, then the loss against
    the model's own HDL-64E score in the hard distance bin."""
    bins = ("distance_easy", "distance_hard", "points_easy", "points_moderate", "points_hard")
    heads = ["model", "evaluated on"]
    for m in metrics:
        heads += [f"{m} {b.replace('distance_', 'd ').replace('points_', 'p ')}" for b in bins]
    rows = ["| " + " | ".join(heads) + " |", "|---|---|" + "---:|" * (len(metrics) * len(bins))]
    for model, per_sensor in results.items():
        for sensor, r in per_sensor.items():
            cells = []
            for m in metrics:
                ap = r["metrics"]["Car"][m]["R40"]
                cells += ["–" if ap[b] is None else f"{ap[b]:.1f}" for b in bins]
            rows.append(f"| {model} | {sensor} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def losses(results: dict, metric: str = "bev@0.5", bin_: str = "distance_hard") -> dict:
    """``{model: {sensor: AP(hdl64e) - AP(sensor)}}`` in one metric and bin (points of AP)."""
    out = {}
    for model, per_sensor in results.items():
        base = per_sensor["hdl64e"]["metrics"]["Car"][metric]["R40"][bin_]
        out[model] = {s: (None if base is None or r["metrics"]["Car"][metric]["R40"][bin_] is None
                          else round(base - r["metrics"]["Car"][metric]["R40"][bin_], 2))
                      for s, r in per_sensor.items() if s != "hdl64e"}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=REPO / "runs" / "cross_sensor")
    p.add_argument("--config", type=Path, default=CONFIG)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train-worlds", type=int, default=12)
    p.add_argument("--train-frames", type=int, default=12)
    p.add_argument("--heldout-drives", type=int, default=4)
    p.add_argument("--heldout-frames", type=int, default=6)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--result", type=Path, default=RESULT)
    args = p.parse_args(argv)
    out = args.out.resolve()
    cfg = chain.load_yaml(args.config)
    transform = from_plain(TransformSettings, cfg["data"]["transform"])  # the nested config
    grid, classes = transform.grid, list(transform.classes)
    region = ((grid.x_min_m, grid.x_max_m), (grid.y_min_m, grid.y_max_m))
    times = chain.StageTimes()

    train_sets = {}
    for model in ("hdl64e", "randomised"):
        worlds = []
        for k in range(args.train_worlds):
            sensor = "hdl64e" if model == "hdl64e" else TRAIN_MIX[k % len(TRAIN_MIX)]
            worlds.append(simulate(out / "world" / f"train_{k}_{sensor.replace(':', '_')}",
                                   drives=1, frames=args.train_frames, seed=args.seed + k,
                                   sensor=sensor, workers=args.workers, times=times))
        root = merge_drives(worlds, out / "world" / f"train_{model}")
        train_sets[model] = build(root, out / "shards" / f"train_{model}", workers=args.workers,
                                  times=times)
    heldout = {}
    for sensor in EVAL:
        world = simulate(out / "world" / f"heldout_{sensor.replace(':', '_')}",
                         drives=args.heldout_drives, frames=args.heldout_frames,
                         seed=args.seed + 1000, sensor=sensor, workers=args.workers, times=times)
        heldout[sensor] = build(world, out / "shards" / f"heldout_{sensor.replace(':', '_')}",
                                workers=args.workers, times=times)

    results: dict = {}
    fit_args = argparse.Namespace(seed=args.seed, steps=args.steps)
    for model, train in train_sets.items():
        run_dir = out / model
        ckpt, _ = chain.fit_and_predict(
            fit_args, config=args.config, ground="surface", train=train,
            heldout=heldout["hdl64e"], run_dir=run_dir, times=times, label=model)
        results[model] = {}
        for sensor, shards in heldout.items():
            pred = predict(args.config, ckpt, shards,
                           run_dir / "eval" / sensor.replace(":", "_"), times)
            frames = chain.load_eval_frames(shards, pred, classes, *region)
            metrics = chain.evaluate_frames(frames, classes)
            results[model][sensor] = {
                "metrics": metrics.to_dict(),
                "n_gt": {d: metrics.n_gt(classes[0], d) for d in metrics.difficulties},
                "points_per_frame": round(sum(len(f.points) for f in frames) / len(frames)),
            }

    md = table(results)
    record = {
        "name": "cross_sensor",
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "command": "python bench/cross_sensor.py " + " ".join(argv or sys.argv[1:]),
        "machine": machine(),
        "config": str(args.config.relative_to(REPO)) if args.config.is_relative_to(REPO)
        else str(args.config),
        "steps": args.steps, "seed": args.seed, "train_mix": TRAIN_MIX, "eval": EVAL,
        "world": {"terrain": "hilly", "train": [args.train_worlds, 1, args.train_frames],
                  "heldout": [args.heldout_drives, args.heldout_frames, args.seed + 1000]},
        "seconds": times.seconds,
        "results": results,
        "loss_bev50_hard": losses(results),
        "table_R40": md,
        "goal": "randomised model: BEV AP@0.5 (hard distance bin) within 5 points of its "
                "HDL-64E score on every other sensor and the two-lidar rig",
    }
    chain.write_json(args.result, record)
    print(md)
    print(json.dumps(record["loss_bev50_hard"], indent=1))
    print(f"wrote {args.result}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
