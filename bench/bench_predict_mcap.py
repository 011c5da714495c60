#!/usr/bin/env python
"""gadet-predict on a recorded drive: frames per second and peak memory, against
``gadet-train predict`` on the same frames as shards, and memory against the drive's length.

Usage: ``.venv/bin/python bench/bench_predict_mcap.py [--frames 200] [--short 50]
[--azimuth-steps 300] [--out PATH]``

A synthetic drive (``gadet.datasets.synthetic.simulate_drive``, flat terrain, the HDL-64E with
``--azimuth-steps`` firings per turn: about 17k points a frame at 300) is written as gadet's own
MCAP (``--frames`` frames, and its first ``--short`` frames as a second file) and as one
webdataset shard. A detector of the demo's shape (configs/demo.yaml: 80 x 32 m at 0.2 m, Car,
the tiny network) is trained for one step on 4 other frames, so that its speed, not its
accuracy, is what counts. Then, each in a fresh process with one torch thread:

- ``mcap``: ``gadet-predict --mcap`` on the long and the short drive;
- ``shards``: ``gadet-train predict`` on the shard (``num_workers=0``, batch size 1, the
  prediction writer on, as a user runs it).

Frames per second is the steady rate, between the first and the last frame's end (the model
load and the trainer's start-up are left out; each run's total wall time is recorded too).
Peak memory is the process's peak resident set (``VmHWM``); the gadet-predict runs also
record the resident set (``VmRSS``) after every 50th frame. Writes
``bench/results/predict_mcap.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CAR = [3.9, 1.6, 1.56]
DATA = {
    "transform": {
        "grid": {"x_min_m": -40.0, "x_max_m": 40.0, "y_min_m": -16.0, "y_max_m": 16.0,
                 "cell_size_m": 0.2},
        "classes": ["Car"], "anchor_sizes": {"Car": CAR}, "ground": "surface",
        "ground_window_m": 3.0, "anchor_prune": "non_ground",
    },
    "loader": {"batch_size": 1, "num_workers": 0, "epoch_length": 1},
    "augment": None,
}
MODEL = {
    "backbone": {"widths": [16, 32, 32], "convs_per_stage": 1, "feature_channels": 16},
    "rpn": {"hidden": [64], "batch_size": 128, "pre_nms_top_n": [1024, 512],
            "post_nms_top_n": [128, 64]},
    "roi": {"hidden": [64], "batch_size": 64, "score_threshold": 0.3},
    "optimizer": {"learning_rate": 0.003},
}
TRAINER = {"accelerator": "cpu", "devices": 1, "logger": False, "enable_progress_bar": False,
           "enable_model_summary": False, "num_sanity_val_steps": 0}


def _peak_mib() -> float:
    """This process's peak resident set, MiB: ``VmHWM`` (``ru_maxrss`` would carry the
    parent's peak across the child's exec)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _rss_mib() -> float:
    """This process's resident set now, MiB (``VmRSS``)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _steady_fps(ends: list[float]) -> float:
    return (len(ends) - 1) / (ends[-1] - ends[0]) if len(ends) > 1 else float("nan")


def child_mcap(src: str, out: str, ckpt: str) -> dict:
    """One gadet-predict run (this process); the frame end times from its callback."""
    from gadet.datasets.shards.detections_mcap import annotate_recording
    from gadet.models.infer import CheckpointDetector

    t0 = time.perf_counter()
    detector = CheckpointDetector(ckpt)
    ends: list[float] = []
    rss: dict[int, float] = {}

    def on_frame(index, *_):
        ends.append(time.perf_counter())
        if (index + 1) % 50 == 0:
            rss[index + 1] = round(_rss_mib(), 1)

    result = annotate_recording(src, out, lambda p, c: detector(p, name=str(c.stamp_ns)),
                                on_frame=on_frame, progress=False)
    return {"frames": result.n_clouds, "wall_s": time.perf_counter() - t0,
            "fps": _steady_fps(ends), "peak_rss_mib": _peak_mib(), "rss_mib_after_frame": rss}


def child_shards(config: str, ckpt: str, out: str) -> dict:
    """One ``gadet-train predict`` run (this process)."""
    from lightning.pytorch.callbacks import Callback

    from gadet.models.cli import main

    ends: list[float] = []

    class Clock(Callback):
        def on_predict_batch_end(self, *args, **kwargs):
            ends.append(time.perf_counter())

    t0 = time.perf_counter()
    main(["predict", "--config", config, f"--ckpt_path={ckpt}",
          f"--trainer.default_root_dir={out}", f"--prediction_writer.output_dir={out}"],
         trainer_defaults={"callbacks": [Clock()]})
    return {"frames": len(ends), "wall_s": time.perf_counter() - t0, "fps": _steady_fps(ends),
            "peak_rss_mib": _peak_mib()}


def _run_child(*args: str) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, __file__, "--child", *args], capture_output=True,
                          text=True, env=env, cwd=REPO, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"child {args[0]} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def prepare(root: Path, *, frames: int, short: int, azimuth_steps: int) -> dict[str, str]:
    """Write the drives, the shard, the configs and the one-step checkpoint under ``root``."""
    import yaml

    from gadet.datasets.shards.mcap_writer import write_mcap
    from gadet.datasets.shards.sample import frame_to_sample
    from gadet.datasets.shards.tar_writer import write_tar
    from gadet.datasets.synthetic import simulate_drive
    from gadet.models.cli import main

    drive = simulate_drive(terrain="flat", n_frames=frames, seed=7, azimuth_steps=azimuth_steps)
    paths = {"long": str(root / "drive_long.mcap"), "short": str(root / "drive_short.mcap"),
             "shard": str(root / "drive-000000.tar"), "train": str(root / "train-000000.tar")}
    write_mcap(paths["long"], drive)
    write_mcap(paths["short"], drive[:short])
    write_tar(paths["shard"], (frame_to_sample(f) for f in drive))
    n_points = sum(len(f.points) for f in drive) / len(drive)
    del drive
    train = simulate_drive(terrain="flat", n_frames=4, seed=8, azimuth_steps=azimuth_steps)
    write_tar(paths["train"], (frame_to_sample(f) for f in train))
    cfg = {"data": {**DATA, "train_shards": paths["train"], "val_shards": paths["train"],
                    "predict_shards": paths["shard"]},
           "model": MODEL, "trainer": TRAINER}
    paths["config"] = str(root / "config.yaml")
    Path(paths["config"]).write_text(yaml.safe_dump(cfg))
    cli = main(["fit", "--config", paths["config"], f"--trainer.default_root_dir={root}",
                "--trainer.max_steps=1", "--trainer.limit_val_batches=0"])
    paths["ckpt"] = str(root / "model.ckpt")
    cli.trainer.save_checkpoint(paths["ckpt"])
    paths["points_per_frame"] = n_points
    return paths


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--short", type=int, default=50)
    p.add_argument("--azimuth-steps", type=int, default=300)
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "predict_mcap.json")
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        import torch

        torch.set_num_threads(1)
        kind, *rest = args.child
        record = child_mcap(*rest) if kind == "mcap" else child_shards(*rest)
        print(json.dumps(record))
        return 0
    with tempfile.TemporaryDirectory(prefix="bench_predict_mcap_") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        paths = prepare(root, frames=args.frames, short=args.short,
                        azimuth_steps=args.azimuth_steps)
        print(f"prepared in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        runs = {
            "mcap_long": _run_child("mcap", paths["long"], str(root / "o1.mcap"), paths["ckpt"]),
            "mcap_short": _run_child("mcap", paths["short"], str(root / "o2.mcap"),
                                     paths["ckpt"]),
            "shards_long": _run_child("shards", paths["config"], paths["ckpt"],
                                      str(root / "pred")),
        }
    record = {
        "frames": args.frames, "short_frames": args.short,
        "azimuth_steps": args.azimuth_steps,
        "points_per_frame": round(paths["points_per_frame"]),
        "grid": "80 x 32 m at 0.2 m (configs/demo.yaml), the demo's tiny network",
        "threads": 1, "runs": runs,
        "memory_growth_mib": runs["mcap_long"]["peak_rss_mib"] - runs["mcap_short"]["peak_rss_mib"],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    for name, r in runs.items():
        print(f"{name:12s} {r['frames']:4d} frames  {r['fps']:6.2f} frames/s (steady)  "
              f"{r['wall_s']:6.1f} s wall  peak RSS {r['peak_rss_mib']:7.1f} MiB")
    print(f"gadet-predict RSS after frame: {runs['mcap_long']['rss_mib_after_frame']}")
    print(f"peak RSS {args.frames} vs {args.short} frames: "
          f"{record['memory_growth_mib']:+.1f} MiB; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
