"""The detector weights shipped with gadet-models.

``weights/car_sim2real.ckpt`` is a Car detector trained on the synthetic world alone (KITTI-style
rendering with domain randomisation, then the same world with roadside clutter as hard
negatives; never shown a real label), a Lightning checkpoint without
optimizer state that loads with ``weights_only=True``. How it was trained and what it scores on
real KITTI frames is in BENCHMARKS.md ("Synthetic to real").
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["KEPT_KEYS", "PRETRAINED_CAR", "pretrained_checkpoint", "strip_checkpoint"]

#: The shipped Car detector (inside the installed package).
PRETRAINED_CAR = Path(__file__).with_name("weights") / "car_sim2real.ckpt"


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
    and predicts exactly what ``src`` predicts; it cannot resume training.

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
    torch.save({k: ckpt[k] for k in KEPT_KEYS if k in ckpt}, dst)
    return dst
