"""The steps that pipelines/demo.py and bench/ablation.py chain together.

Each step runs one of the project's own command-line pipelines (``simulate.py``,
``build_shards.py``, ``train.py``) in a subprocess, exactly as a user would type it, with its
progress bars passed through to the terminal. Evaluation runs in-process on the held-out shards
and the ``boxes_lidar`` files that ``train.py predict`` writes.

Evaluation choices (written here because they shape the numbers):

- GT boxes whose centre lies outside the detector's BEV region are dropped: the detector cannot
  see them, as KITTI's protocol drops what lies outside the camera's view.
- GT boxes that hold no lidar point are dropped, as nuScenes and the Waymo Open Dataset do:
  there is nothing to detect. Everything else (any size, any distance within the region) counts.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PIPELINES = REPO / "pipelines"


def sample_data() -> Path:
    """The real sample data folder: ``GADET_SAMPLE_DATA``, else ``../shared/data`` beside the
    repository (as the tests find it)."""
    return Path(os.environ.get("GADET_SAMPLE_DATA", REPO.parent / "shared" / "data"))


@dataclass
class StageTimes:
    """Wall seconds per named stage, in the order they ran."""

    seconds: dict[str, float] = field(default_factory=dict)

    def add(self, name: str, seconds: float) -> None:
        self.seconds[name] = self.seconds.get(name, 0.0) + float(seconds)

    def total(self) -> float:
        return float(sum(self.seconds.values()))

    def to_markdown(self) -> str:
        rows = ["| stage | wall (s) |", "|---|---:|"]
        rows += [f"| {k} | {v:.1f} |" for k, v in self.seconds.items()]
        rows.append(f"| **total** | **{self.total():.1f}** |")
        return "\n".join(rows)


def run(cmd: Sequence[str | os.PathLike], *, log: Path | None = None,
        env: dict[str, str] | None = None) -> float:
    """Run a command, echo it, let its output (and progress bars) through; return wall seconds.

    Raises
    ------
    RuntimeError
        When the command exits non-zero; the message holds the command line.
    """
    cmd = [str(c) for c in cmd]
    line = " ".join(shlex.quote(c) for c in cmd)
    print(f"\n$ {line}", flush=True)
    if log is not None:
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open("a") as f:
            f.write(line + "\n")
    t0 = time.perf_counter()
    rc = subprocess.call(cmd, cwd=REPO, env={**os.environ, **(env or {})})
    if rc != 0:
        raise RuntimeError(f"command failed with exit status {rc}: {line}")
    return time.perf_counter() - t0


def load_yaml(path: Path) -> dict:
    """A YAML config as plain dicts (PyYAML comes with jsonargparse)."""
    import yaml

    return yaml.safe_load(Path(path).read_text())


def python(script: str, *args) -> list[str]:
    """``[sys.executable, pipelines/<script>, *args]``."""
    return [sys.executable, str(PIPELINES / script), *[str(a) for a in args]]


def simulate_cmd(out: Path, *, drives: int, frames: int, seed: int, terrain: str = "hilly",
                 workers: int = 2, style: str = "default", randomise: bool = False,
                 roadside_clutter: bool = False, layout: str | None = None,
                 kitti_parking: bool = False, kerb_walls: float = 0.0) -> list[str]:
    styled = ([] if style == "default" else ["--style", style]) + (
        [] if layout is None else ["--layout", layout]) + (
        ["--randomise"] if randomise else []) + (
        ["--roadside-clutter"] if roadside_clutter else []) + (
        ["--kitti-parking"] if kitti_parking else []) + (
        ["--kerb-walls", kerb_walls] if kerb_walls else [])
    return python("simulate.py", "--out", out, "--drives", drives, "--frames", frames,
                  "--terrain", terrain, "--seed", seed, "--workers", workers, *styled)


def build_cmd(source: str, root: Path, out: Path, *, mcap: bool = False, workers: int = 2,
              extra: Sequence[str] = ()) -> list[str]:
    cmd = python("build_shards.py", "--source", source, "--root", root, "--out", out,
                 "--workers", workers, *extra)
    return cmd + (["--mcap"] if mcap else [])


def last_checkpoint(run_dir: Path) -> Path:
    """The newest ``last.ckpt`` under a training run's folder (Lightning nests it by version)."""
    found = sorted(Path(run_dir).rglob("last.ckpt"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise FileNotFoundError(f"{run_dir}: training wrote no last.ckpt")
    return found[-1]


def add_world_arguments(p, *, drives: int, frames: int, heldout_drives: int,
                        heldout_frames: int) -> None:
    """The synthetic world's size and seed, shared by the demo and the ablation."""
    p.add_argument("--seed", type=int, default=0, help="training world and training seed; "
                   "the held-out drives use seed + 1000")
    p.add_argument("--train-drives", type=int, default=drives)
    p.add_argument("--train-frames", type=int, default=frames)
    p.add_argument("--heldout-drives", type=int, default=heldout_drives)
    p.add_argument("--heldout-frames", type=int, default=heldout_frames)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--steps", type=int, default=None, help="training steps (default: config)")
    p.add_argument("--style", choices=("default", "kitti"), default="default",
                   help="the synthetic world's style (simulate.py --style)")
    p.add_argument("--randomise", action="store_true",
                   help="per-drive domain randomisation (simulate.py --randomise)")


def synthetic_world(args, out: Path, times: StageTimes) -> tuple[Path, Path, Path]:
    """Simulate (once) and shard a hilly training world and held-out drives of another seed.

    Returns the training shard set, the held-out shard set (with MCAP) and the held-out world.
    """
    world = out / "world"
    for name, drives, frames, seed in (
        ("train", args.train_drives, args.train_frames, args.seed),
        ("heldout", args.heldout_drives, args.heldout_frames, args.seed + 1000),
    ):
        if not (world / name).is_dir():
            times.add("simulate", run(simulate_cmd(
                world / name, drives=drives, frames=frames, seed=seed, workers=args.workers,
                style=getattr(args, "style", "default"),
                randomise=getattr(args, "randomise", False))))
        times.add("build shards", run(build_cmd(
            "synthetic", world / name, out / "shards" / name, mcap=name == "heldout",
            workers=args.workers)))
    return out / "shards" / "train", out / "shards" / "heldout", world / "heldout"


def fit_and_predict(
    args, *, config: Path, ground: str, train: Path, heldout: Path, run_dir: Path,
    times: StageTimes, label: str = "", extra: Sequence[str] = (),
    predict_extra: Sequence[str] = (),
) -> tuple[Path, Path]:
    """``train.py fit`` on the training set, then ``train.py predict`` on the held-out set.

    Returns the last checkpoint and the predictions folder (``run_dir/predictions``, rewritten).
    """
    import shutil

    common = ["--config", config, *extra, f"--data.transform.ground={ground}",
              f"--data.train_shards={shard_glob(train)}", "--data.val_shards=null",
              f"--data.predict_shards={shard_glob(heldout)}",
              f"--data.gt_database={train / 'gt_database.parquet'}",
              f"--trainer.default_root_dir={run_dir}", f"--seed_everything={args.seed}"]
    steps = [] if args.steps is None else [f"--trainer.max_steps={args.steps}"]
    suffix = f" {label}" if label else ""
    times.add("train" + suffix, run(python("train.py", "fit", *common, *steps)))
    ckpt = last_checkpoint(run_dir)
    pred = run_dir / "predictions"
    if pred.exists():
        shutil.rmtree(pred)
    times.add("predict" + suffix, run(python(
        "train.py", "predict", *common, f"--ckpt_path={ckpt}",
        f"--prediction_writer.output_dir={pred}", *predict_extra)))
    return ckpt, pred


def shard_glob(shard_set: Path) -> str:
    """The webdataset pattern of every tar of a shard set."""
    return str(shard_set / "shards" / "*.tar")


# -- evaluation ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EvalFrame:
    """One held-out frame: its points and GT, and the detections read back from predict."""

    key: str
    points: np.ndarray
    gt_boxes: np.ndarray
    gt_names: tuple[str, ...]
    pred_boxes: np.ndarray
    pred_scores: np.ndarray
    pred_names: tuple[str, ...]


def read_shard_frames(shard_set: Path):
    """Every frame of a shard set, in the shards' order (``gadet.datasets.Frame``)."""
    import webdataset as wds

    from gadet.datasets.shards import sample_to_frame

    urls = sorted(str(p) for p in (shard_set / "shards").glob("*.tar"))
    if not urls:
        raise FileNotFoundError(f"{shard_set / 'shards'}: no *.tar shard")
    return [sample_to_frame(s) for s in wds.WebDataset(urls, shardshuffle=False, empty_check=False)]


def in_region(boxes: np.ndarray, x_range: Sequence[float], y_range: Sequence[float]) -> np.ndarray:
    """(M,) bool: the box centre lies inside the BEV region."""
    b = np.asarray(boxes).reshape(-1, 7)
    return ((b[:, 0] >= x_range[0]) & (b[:, 0] < x_range[1])
            & (b[:, 1] >= y_range[0]) & (b[:, 1] < y_range[1]))


def load_eval_frames(shard_set: Path, predictions: Path, classes: Sequence[str],
                     x_range: Sequence[float], y_range: Sequence[float]) -> list[EvalFrame]:
    """Pair each held-out frame with its ``boxes_lidar`` predictions (see the module notes).

    A frame without a prediction file has no detections.
    """
    from gadet.geometry.boxes import count_points_in_boxes

    out = []
    for frame in read_shard_frames(shard_set):
        keep = in_region(frame.boxes, x_range, y_range)
        if keep.any():
            keep[keep] = count_points_in_boxes(frame.points, frame.boxes[keep]) > 0
        path = predictions / frame.source / frame.drive / "boxes_lidar" / f"{frame.frame_id}.npy"
        table = np.load(path) if path.is_file() else np.zeros((0, 9), np.float32)
        out.append(EvalFrame(
            key=f"{frame.source}/{frame.drive}/{frame.frame_id}",
            points=frame.points,
            gt_boxes=frame.boxes[keep],
            gt_names=tuple(n for n, k in zip(frame.names, keep, strict=True) if k),
            pred_boxes=table[:, :7],
            pred_scores=table[:, 7],
            pred_names=tuple(classes[int(c)] for c in table[:, 8]),
        ))
    return out


def evaluate_frames(frames: Sequence[EvalFrame], classes: Sequence[str]):
    """The paper's 360° protocol (IoU 0.7 and 0.5) over the held-out frames."""
    from gadet.datasets.evaluation import evaluate_360
    from gadet.geometry.boxes import count_points_in_boxes

    return evaluate_360(
        [f.gt_boxes for f in frames], [f.gt_names for f in frames],
        [count_points_in_boxes(f.points, f.gt_boxes) for f in frames],
        [f.pred_boxes for f in frames], [f.pred_names for f in frames],
        [f.pred_scores for f in frames], classes=classes,
        pred_n_points=[count_points_in_boxes(f.points, f.pred_boxes) for f in frames],
    )


def headline(metrics, cls: str = "Car") -> dict[str, float]:
    """The few numbers a summary quotes: AP R40 per metric and bin for ``cls``."""
    out = {}
    for metric in metrics.metrics:
        for d in metrics.difficulties:
            out[f"{metric}/{d}"] = round(float(metrics.ap(cls, metric, d, recall="R40")), 2)
    return out


def write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n")
