#!/usr/bin/env python
"""Train a detector on the KITTI-style synthetic world only, for the real KITTI frames.

Usage::

    .venv/bin/python bench/sim_to_real.py [--out runs/sim_to_real] [--drives 100] [--frames 8]
        [--seed 0] [--workers 2] [--steps N] [--style kitti|default] [--no-randomise]
        [--roadside-clutter] [--kitti-parking] [--kerb-walls P] [--resume CKPT | --init CKPT]
        [--object-parts] [--learning-rate LR] [--lr-decay-steps N] [--dry-run]

1. simulates ``--drives`` drives of ``--frames`` frames in the ``kitti`` world style with
   per-drive domain randomisation (``pipelines/simulate.py --style kitti --randomise``, terrain
   ``mixed``, fixed ``--seed``; ``--roadside-clutter`` adds hedges, porous shrubs, undergrowth
   and kerb-side objects, ``--kitti-parking`` parks rows with KITTI's gaps between neighbours,
   ``--kerb-walls P`` puts facades, walls, fences and hedges at the back of narrow sidewalks on
   a share ``P`` of the road sides);
2. builds the shards and the GT database (``pipelines/build_shards.py``);
3. trains on them alone (``pipelines/train.py fit --config configs/sim_to_real.yaml``), never on
   a real label, and copies the last checkpoint to ``<out>/model.ckpt``; ``--resume CKPT``
   continues that checkpoint's training (weights, optimizer, schedule) to ``--steps`` on the
   world under ``--out`` (simulated and sharded first where missing); ``--init CKPT`` starts
   from that checkpoint's weights with a fresh optimizer and schedule (``--model.init_from``;
   ``--learning-rate`` and ``--lr-decay-steps`` set it); ``--object-parts`` turns on the
   object-part dropout and thinning of :data:`OBJECT_PARTS` (SE-SSD's shape-aware
   augmentation, ``gadet.geometry.augment.drop_object_parts``);
4. prints the commands that evaluate it on the 19 real KITTI frames of the sample data
   (``bench/evaluate_real.py``), beside the ``make demo`` model.

The shipped weights (``gadet.models.pretrained``) are six runs of it, 6,000 steps on the
``kitti`` world, then 3,000 more on the same world with the roadside clutter, then 3,000 more on
150 drives of that world, then 3,000 from those weights with the object-part dropout and a fresh
schedule at a quarter of the first rate, then 3,000 more the same way on 150 drives with kerb
walls::

    python bench/sim_to_real.py --drives 50 --steps 3000
    python bench/sim_to_real.py --drives 50 --steps 6000 --resume runs/sim_to_real/model_3000.ckpt
    python bench/sim_to_real.py --drives 50 --steps 9000 --roadside-clutter \
        --resume runs/sim_to_real/model_6000.ckpt --out runs/sim_to_real_roadside
    python bench/sim_to_real.py --drives 150 --steps 12000 --roadside-clutter \
        --resume runs/sim_to_real_roadside/model.ckpt --out runs/sim_to_real_more
    python bench/sim_to_real.py --drives 150 --steps 3000 --roadside-clutter \
        --init runs/sim_to_real_more/model.ckpt --object-parts --learning-rate 0.0005 \
        --lr-decay-steps 500 --out runs/sim_to_real_parts
    python bench/sim_to_real.py --drives 150 --steps 3000 --roadside-clutter --kerb-walls 0.3 \
        --init runs/sim_to_real_parts/model.ckpt --object-parts --learning-rate 0.0005 \
        --lr-decay-steps 500 --out runs/s2r_f

(``model_3000.ckpt`` and ``model_6000.ckpt`` are copies of ``<out>/model.ckpt`` after the first
two runs. The fifth run's world is the fourth's, the same seed: simulated again under its
``--out``, or ``world`` and ``shards`` linked there from the fourth's.) It writes
``<out>/times.json`` (wall seconds per stage, seconds per simulated frame and per training step,
start-up included) and prints them. A world already simulated under ``<out>``
is kept. ``--dry-run`` prints the commands without running them. The real frames are the test
set: nothing here reads them.
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import sys
from pathlib import Path

from pipelines import chain
from pipelines._args import probability

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "sim_to_real.yaml"
#: ``--object-parts``: per labelled object of a training frame, the probability that one of its
#: six parts loses its points and that one is thinned. Not tuned: one setting, a quarter each,
#: so that most objects stay whole.
OBJECT_PARTS = {"part_drop_p": 0.25, "part_sparsify_p": 0.25}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=REPO / "runs" / "sim_to_real")
    p.add_argument("--config", type=Path, default=CONFIG)
    p.add_argument("--drives", type=int, default=100)
    p.add_argument("--frames", type=int, default=8, help="frames per drive (10 Hz)")
    p.add_argument("--seed", type=int, default=0, help="world and training seed")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--steps", type=int, default=None, help="training steps (default: config)")
    p.add_argument("--style", default="kitti", help="world style (the ablation: default)")
    p.add_argument("--no-randomise", action="store_true", help="no domain randomisation")
    p.add_argument("--roadside-clutter", action="store_true",
                   help="hedges, porous shrubs, undergrowth and kerb-side objects in the world")
    p.add_argument("--kitti-parking", action="store_true",
                   help="parked rows with KITTI's gaps between neighbours in the world")
    p.add_argument("--kerb-walls", type=probability, default=0.0, metavar="P",
                   help="probability per road side of facades, walls, fences and hedges at the "
                   "back of a narrow sidewalk (default 0)")
    p.add_argument("--resume", type=Path, default=None,
                   help="continue this checkpoint's training to --steps on the world under "
                   "--out (simulated and sharded first where missing, then reused)")
    p.add_argument("--init", type=Path, default=None,
                   help="start from this checkpoint's weights, with a fresh optimizer and "
                   "schedule (fine-tuning; the world is reused as with --resume)")
    p.add_argument("--object-parts", action="store_true",
                   help="drop or thin one part of some training objects (OBJECT_PARTS)")
    p.add_argument("--learning-rate", type=float, default=None, help="default: the config's")
    p.add_argument("--lr-decay-steps", type=int, default=None, help="default: the config's")
    p.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    return p


def commands(args) -> dict[str, list[str]]:
    """The simulate, build and fit command lines, by stage."""
    world, shards = args.out / "world", args.out / "shards"
    fit = chain.python(
        "train.py", "fit", "--config", args.config,
        f"--data.train_shards={chain.shard_glob(shards)}", "--data.val_shards=null",
        f"--data.gt_database={shards / 'gt_database.parquet'}",
        f"--trainer.default_root_dir={args.out / 'train'}", f"--seed_everything={args.seed}",
        *([] if args.steps is None else [f"--trainer.max_steps={args.steps}"]),
        *([] if args.resume is None else [f"--ckpt_path={args.resume.resolve()}"]),
        *([] if args.init is None else [f"--model.init_from={args.init.resolve()}"]),
        *([f"--data.augment.{k}={v}" for k, v in OBJECT_PARTS.items()]
          if args.object_parts else []),
        *([] if args.learning_rate is None
          else [f"--model.optimizer.learning_rate={args.learning_rate}"]),
        *([] if args.lr_decay_steps is None
          else [f"--model.optimizer.lr_decay_steps={args.lr_decay_steps}"]))
    return {
        "simulate": chain.simulate_cmd(world, drives=args.drives, frames=args.frames,
                                       seed=args.seed, terrain="mixed", workers=args.workers,
                                       style=args.style, randomise=not args.no_randomise,
                                       roadside_clutter=args.roadside_clutter,
                                       kitti_parking=args.kitti_parking,
                                       kerb_walls=args.kerb_walls),
        "build shards": chain.build_cmd("synthetic", world, shards, workers=args.workers),
        "train": fit,
    }


def evaluation_commands(out: Path) -> list[str]:
    """How to evaluate the model, and the ``make demo`` model beside it, on the real frames."""
    py = ".venv/bin/python"
    return [
        f"{py} bench/evaluate_real.py --ckpt {out / 'model.ckpt'} --out {out / 'real'} "
        "--name sim_to_real",
        f"{py} bench/evaluate_real.py --ckpt runs/demo/model.ckpt --out {out / 'real_demo'} "
        "--name demo",
        f"gadet-predict --kitti-object ../shared/data/kitti_object --ckpt_path "
        f"{out / 'model.ckpt'} --out {out / 'pictures'}",
    ]


def max_steps(config: Path, override: int | None) -> int:
    """The training steps: ``--steps``, or the config's ``trainer.max_steps``."""
    if override is not None:
        return int(override)
    return int(chain.load_yaml(config)["trainer"]["max_steps"])


def _per(seconds: float | None, n: int) -> float | None:
    return None if seconds is None else seconds / n


def trained_steps(args) -> int:
    """The steps this run trained: all of them, or those after ``--resume``'s."""
    steps = max_steps(args.config, args.steps)
    if args.resume is None:
        return steps
    import torch

    return steps - int(torch.load(args.resume, map_location="cpu",
                                  weights_only=True)["global_step"])


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.resume is not None and args.init is not None:
        parser.error("--resume continues a training, --init starts one: give one of them")
    args.out = args.out.resolve()
    cmds = commands(args)
    if args.dry_run:
        for name, cmd in cmds.items():
            print(f"# {name}\n{' '.join(shlex.quote(c) for c in cmd)}")
    else:
        times = chain.StageTimes()
        if not (args.out / "world").is_dir():
            times.add("simulate", chain.run(cmds["simulate"]))
        reuse = args.resume is not None or args.init is not None
        if not reuse or not (args.out / "shards").is_dir():
            times.add("build shards", chain.run(cmds["build shards"]))
        times.add("train", chain.run(cmds["train"]))
        shutil.copyfile(chain.last_checkpoint(args.out / "train"), args.out / "model.ckpt")
        n_frames = args.drives * args.frames
        # a stage this run skipped (a kept world, a resumed training) has no figure: None
        per = {"sim_s_per_frame": _per(times.seconds.get("simulate"), n_frames),
               "build_s_per_frame": _per(times.seconds.get("build shards"), n_frames),
               "train_s_per_step": times.seconds["train"] / trained_steps(args)}
        chain.write_json(args.out / "times.json", {"stages_s": times.seconds, **per,
                                                    "frames": n_frames, "seed": args.seed})
        print("\n" + times.to_markdown())
        print(", ".join(f"{k} {v:.3f}" for k, v in per.items() if v is not None))
        print(f"\nmodel: {args.out / 'model.ckpt'}")
    print("\n# evaluate on the 19 real KITTI frames (the test set):")
    for line in evaluation_commands(args.out):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
