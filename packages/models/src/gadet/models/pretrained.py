"""The detector weights shipped with gadet-models.

``weights/car_sim2real.ckpt`` is a Car detector trained on the synthetic world alone (KITTI-style
rendering with domain randomisation; never shown a real label), a Lightning checkpoint without
optimizer state that loads with ``weights_only=True``. How it was trained and what it scores on
real KITTI frames is in BENCHMARKS.md ("Synthetic to real").
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["PRETRAINED_CAR", "pretrained_checkpoint"]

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
