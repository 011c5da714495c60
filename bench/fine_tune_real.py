#!/usr/bin/env python
"""The real-label rows beside the synthetic-only model: fine-tuned, and trained on 9 frames.

Usage::

    .venv/bin/python bench/fine_tune_real.py --ckpt runs/sim_to_real/model.ckpt \\
        [--out runs/fine_tune_real] [--fine-tune-steps 400] [--scratch-steps 800] [--seed 0]

The protocol keeps the two real folders of the sample data apart: the 9 frames of
``kitti_object`` are the training set, the 10 of ``kitti_object_extra`` the test set.

1. builds shards of ``kitti_object`` (camera view) and their GT database;
2. **fine-tuned**: resumes the synthetic model's training (``train.py fit --ckpt_path``: its
   weights, optimizer and learning-rate schedule) for ``--fine-tune-steps`` more steps on the 9
   real frames;
3. **real only**: trains the same detector (``configs/sim_to_real.yaml``) from scratch on the 9
   real frames for ``--scratch-steps`` steps;
4. evaluates the synthetic model, the fine-tuned and the real-only one on ``kitti_object_extra``
   with ``bench/evaluate_real.py`` and prints the three rows.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from pipelines import chain

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "sim_to_real.yaml"


def fit(config: Path, shards: Path, run_dir: Path, *, steps: int, seed: int,
        resume: Path | None, times: chain.StageTimes, label: str) -> Path:
    """``train.py fit`` on ``shards``; returns the last checkpoint."""
    if run_dir.exists():
        shutil.rmtree(run_dir)
    resume_args = [] if resume is None else [f"--ckpt_path={resume}"]
    times.add(f"train {label}", chain.run(chain.python(
        "train.py", "fit", "--config", config,
        f"--data.train_shards={chain.shard_glob(shards)}", "--data.val_shards=null",
        f"--data.gt_database={shards / 'gt_database.parquet'}",
        f"--trainer.default_root_dir={run_dir}", f"--seed_everything={seed}",
        f"--trainer.max_steps={steps}", *resume_args)))
    return chain.last_checkpoint(run_dir)


def bench_script(script: str, *args) -> list[str]:
    """``[sys.executable, bench/<script>, *args]``."""
    return [sys.executable, str(REPO / "bench" / script), *[str(a) for a in args]]


def start_step(ckpt: Path) -> int:
    """The optimizer steps a checkpoint has taken (``global_step``)."""
    import torch

    return int(torch.load(ckpt, map_location="cpu", weights_only=True)["global_step"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ckpt", type=Path, required=True, help="the synthetic-only model")
    p.add_argument("--out", type=Path, default=REPO / "runs" / "fine_tune_real")
    p.add_argument("--config", type=Path, default=CONFIG)
    p.add_argument("--fine-tune-steps", type=int, default=400)
    p.add_argument("--scratch-steps", type=int, default=800)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    out = args.out.resolve()
    times = chain.StageTimes()
    shards = out / "shards"
    if shards.exists():
        shutil.rmtree(shards)
    times.add("build shards", chain.run(chain.build_cmd(
        "kitti-object", chain.sample_data() / "kitti_object", shards, workers=1)))
    tuned = fit(args.config, shards, out / "fine_tuned",
                steps=start_step(args.ckpt) + args.fine_tune_steps, seed=args.seed,
                resume=args.ckpt.resolve(), times=times, label="fine-tune")
    scratch = fit(args.config, shards, out / "real_only", steps=args.scratch_steps,
                  seed=args.seed, resume=None, times=times, label="real only")
    for name, ckpt in (("synthetic only", args.ckpt.resolve()), ("fine-tuned", tuned),
                       ("real only", scratch)):
        times.add(f"evaluate {name}", chain.run(bench_script(
            "evaluate_real.py", "--ckpt", ckpt, "--out", out / "eval" / name.replace(" ", "_"),
            "--name", name, "--folders", "kitti_object_extra")))
    print("\n" + times.to_markdown())
    for name in ("synthetic only", "fine-tuned", "real only"):
        print(f"\n{name}:")
        print((out / "eval" / name.replace(" ", "_") / "report.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
