"""The detector weights shipped with gadet-models.

``weights/car_sim2real.ckpt`` is a Car detector trained on the synthetic world alone (KITTI-style
rendering with domain randomisation, then the same world with roadside clutter as hard
negatives, then three times as many drives of it, then a fresh schedule with object parts
dropped, then the same on drives with kerb walls; never shown a real label), a Lightning
checkpoint without optimizer state that loads with ``weights_only=True``. How it was trained
and what it scores on real KITTI frames is in BENCHMARKS.md ("Synthetic to real").

Its operating threshold, :data:`OPERATING_THRESHOLD`, is chosen on synthetic drives it was not
trained on (``bench/operating_point.py``), never on real frames: the lowest score, on a 0.05
grid, at which those drives show at most :data:`UNMATCHED_BUDGET` detections a frame with no
vehicle under them, which keeps the most recall within that budget. ``gadet-predict`` applies
it to the shipped weights by default (``--score-threshold 0`` writes everything, for an AP
curve); other checkpoints keep all that they return.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["KEPT_KEYS", "OPERATING_THRESHOLD", "PRETRAINED_CAR", "UNMATCHED_BUDGET",
           "default_score_threshold", "pretrained_checkpoint", "strip_checkpoint"]

#: The shipped Car detector (inside the installed package).
PRETRAINED_CAR = Path(__file__).with_name("weights") / "car_sim2real.ckpt"

#: Detections a frame with no vehicle under them that the operating threshold allows on the
#: held-out synthetic drives (Cars 0-40 m ahead and within 16 m to each side).
UNMATCHED_BUDGET = 0.3

#: The shipped weights' operating threshold (``bench/results/operating_point.json``).
OPERATING_THRESHOLD = 0.65


def default_score_threshold(ckpt_path: str | os.PathLike | None) -> float:
    """The score threshold a checkpoint predicts with by default.

    :data:`OPERATING_THRESHOLD` for the shipped weights (``None`` or their path), 0 for any
    other checkpoint (its own second-stage floor applies).
    """
    if ckpt_path is None:
        return OPERATING_THRESHOLD
    same = Path(ckpt_path).resolve() == PRETRAINED_CAR.resolve()
    return OPERATING_THRESHOLD if same else 0.0


def pretrained_checkpoint() -> Path:
    """The shipped checkpoint's path.

    Raises
    ------
    FileNotFoundError
        Where this copy of the package was installed without its weights (naming the path).
    """
    if not PRETRAINED_CAR.is_file():
        raise FileNotFoundError(
            f"{PRETRAINED_CAR}: the pretrained weights are not in this installation; pass "
            "--ckpt_path with a checkpoint of gadet-train fit")
    return PRETRAINED_CAR


#: What a shipped checkpoint keeps: enough for ``load_from_checkpoint``, no optimizer state.
KEPT_KEYS = ("state_dict", "hyper_parameters", "pytorch-lightning_version", "epoch",
             "global_step")


def strip_checkpoint(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Write ``src`` without its optimizer, scheduler and callback states (for shipping).

    The result loads with ``GroundAwareDetector.load_from_checkpoint(..., weights_only=True)``
    and predicts exactly what ``src`` predicts; it cannot resume training. Its ``init_from``
    hyperparameter (the weights ``src``'s training started from, a path on the machine that
    trained it) is cleared: the shipped file names no local path.

    Returns
    -------
    Path
        ``dst``.
    """
    import torch

    ckpt = torch.load(src, map_location="cpu", weights_only=True)
    missing = [k for k in ("state_dict", "hyper_parameters") if k not in ckpt]
    if missing:
        raise ValueError(f"{src}: not a gadet training checkpoint (no {', '.join(missing)})")
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    kept = {k: ckpt[k] for k in KEPT_KEYS if k in ckpt}
    if kept["hyper_parameters"].get("init_from") is not None:
        kept["hyper_parameters"] = {**kept["hyper_parameters"], "init_from": None}
    torch.save(kept, dst)
    return dst
