#!/usr/bin/env python
"""Fingerprints of results a refactor must not change, on the 9 real KITTI sweeps.

Usage: ``.venv/bin/python bench/result_hash.py``

Prints two sha256 prefixes:

- ``batch``: the first 6 training batches of the data module (GT sampling on, 0.2 m, seed 0):
  every tensor and array of each batch, in field order;
- ``ground``: the surface heights and the ground labels of each sweep (0.1 m, the paper's
  1.9 m window and 0.25 m tolerance).

Run it at two commits (for one of them, put that tree's ``packages/*/src`` on ``PYTHONPATH``):
equal prints mean the move changed neither the training input nor the ground surface.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import os
import tempfile
from pathlib import Path

import numpy as np
import torch

from gadet.datasets.kitti.object import KittiObjectDataset
from gadet.datasets.shards import write_shards
from gadet.geometry.grid import BevGrid
from gadet.geometry.ground import segment_ground
from gadet.models.data import ShardDataModule

SAMPLE_DATA = Path(os.environ.get("GADET_SAMPLE_DATA",
                                  Path(__file__).resolve().parents[2] / "shared" / "data"))


def feed(h, x, name: str = "") -> None:
    """Hash ``x`` into ``h``: tensors and arrays by their bytes, containers field by field."""
    if isinstance(x, torch.Tensor):
        h.update(name.encode())
        h.update(x.detach().cpu().contiguous().numpy().tobytes())
    elif isinstance(x, np.ndarray):
        h.update(name.encode())
        h.update(np.ascontiguousarray(x).tobytes())
    elif dataclasses.is_dataclass(x):
        for f in dataclasses.fields(x):
            feed(h, getattr(x, f.name), f"{name}.{f.name}")
    elif isinstance(x, (list, tuple)):
        for i, v in enumerate(x):
            feed(h, v, f"{name}[{i}]")
    elif isinstance(x, dict):
        for k in sorted(x):
            feed(h, x[k], f"{name}[{k}]")
    elif isinstance(x, (int, float, str, bool)) or x is None:
        h.update(f"{name}={x!r}".encode())


def main() -> int:
    ds = KittiObjectDataset(SAMPLE_DATA / "kitti_object", crop_fov=False)
    frames = [ds[i] for i in range(len(ds))]
    batches = hashlib.sha256()
    with tempfile.TemporaryDirectory() as tmp:
        write_shards(frames, tmp, split="train")
        params = inspect.signature(ShardDataModule).parameters
        if "transform" in params:  # the settings grouped into records
            from gadet.models.settings import LoaderSettings
            from gadet.models.transform import TransformSettings

            settings = {
                "transform": TransformSettings(grid=BevGrid(cell_size_m=0.2), ground_window_m=2.0,
                                               ground_tolerance_m=0.25),
                "loader": LoaderSettings(batch_size=2, num_workers=0, epoch_length=6),
            }
        else:  # flat keywords; the tolerance became one in the redesign, older trees fix 0.25
            settings = {"cell_size_m": 0.2, "ground_window_m": 2.0, "batch_size": 2,
                        "num_workers": 0, "epoch_length": 6,
                        **({"ground_tolerance_m": 0.25} if "ground_tolerance_m" in params else {})}
        dm = ShardDataModule(train_shards=f"{tmp}/shards/*.tar",
                             gt_database=f"{tmp}/gt_database.parquet", seed=0, **settings)
        dm.setup("fit")
        for i, batch in zip(range(6), dm.train_dataloader(), strict=False):
            feed(batches, batch, f"b{i}")
    ground = hashlib.sha256()
    grid = BevGrid(x_min_m=-50, x_max_m=50, y_min_m=-30, y_max_m=30, cell_size_m=0.1)
    for f in frames:
        surface, is_ground = segment_ground(f.points, grid, window_m=1.9, tolerance_m=0.25)
        ground.update(np.asarray(is_ground).tobytes())
        ground.update(np.nan_to_num(surface.height, nan=-99.0).tobytes())
    print(f"batch {batches.hexdigest()[:16]}  ground {ground.hexdigest()[:16]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
