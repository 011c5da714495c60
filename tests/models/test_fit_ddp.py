"""A 2-process CPU DDP fit (gloo) of the detector on tiny shards.

The test writes one tiny shard of toy frames (flat ground and car clusters, as in
tests/models/test_cli.py), then runs this file as a script in a subprocess with a timeout, so a
hang fails the test instead of blocking the suite: a Lightning ``Trainer`` with
``strategy="ddp"`` (as configs/trainer/ddp_cpu.yaml), ``accelerator="cpu"`` and ``devices=2``
fits a small :class:`~gadet.models.lit.GroundAwareDetector` for a few steps. Each rank writes
how many training steps it ran, its losses and a digest of its parameters; rank 0 saves a
checkpoint.

It shows that both ranks step the same number of times, that the gradient all-reduce keeps the
two replicas identical (bit for bit) while they move away from their start, that the ranks
trained on different batches (different losses), and that the checkpoint holds the step count
and loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

STEPS = 3
TIMEOUT_S = 300
REGION = {"x_min_m": -10.0, "x_max_m": 10.0, "y_min_m": -10.0, "y_max_m": 10.0,
          "cell_size_m": 0.4}
CAR = [3.9, 1.6, 1.56]


def _test_cli_module():
    path = Path(__file__).with_name("test_cli.py")
    spec = importlib.util.spec_from_file_location("_gadet_test_cli", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _digest(module: torch.nn.Module) -> list[float]:
    """Per-tensor sums and sums of squares of the parameters (float64)."""
    out = []
    for p in module.parameters():
        d = p.detach().double()
        out += [float(d.sum()), float((d * d).sum())]
    return out


def run_ddp(shards: str, out: str) -> None:
    """The script side: a 2-rank DDP fit; rank r writes ``out/rank<r>.json``."""
    import lightning as L

    from gadet.models.data import ShardDataModule
    from gadet.models.lit import GroundAwareDetector

    class Record(L.Callback):
        def __init__(self) -> None:
            self.steps = 0
            self.losses: list[float] = []

        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
            self.steps += 1
            self.losses.append(float(outputs["loss"]))

    L.seed_everything(0, workers=True)
    transform = {"classes": ["Car"], "anchor_sizes": {"Car": CAR}, "grid": REGION}
    dm = ShardDataModule(
        train_shards=shards, val_shards=shards, transform=transform,
        loader={"batch_size": 1, "num_workers": 0, "epoch_length": STEPS}, augment=None, seed=1,
    )
    model = GroundAwareDetector(transform=transform, **_test_cli_module().TINY_MODEL)
    start = _digest(model)
    record = Record()
    trainer = L.Trainer(
        strategy="ddp", accelerator="cpu", devices=2, max_steps=STEPS, logger=False,
        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
        num_sanity_val_steps=0, limit_val_batches=0, callbacks=[record],
    )
    trainer.fit(model, datamodule=dm)
    rank = trainer.global_rank
    trainer.save_checkpoint(Path(out, "model.ckpt"))  # collective; rank 0 writes
    result = {
        "rank": rank, "world_size": trainer.world_size, "steps": record.steps,
        "global_step": trainer.global_step, "losses": record.losses,
        "start": start, "end": _digest(model),
    }
    Path(out, f"rank{rank}.json").write_text(json.dumps(result))


def test_ddp_fit_two_ranks_step_together(tmp_path):
    cli = _test_cli_module()
    rng = np.random.default_rng(0)
    shards = tmp_path / "shards"
    shards.mkdir()
    cli.write_shard(shards / "train-000000.tar",
                    [(f"{i:06d}", cli.toy_frame(rng)) for i in range(4)])
    out = tmp_path / "out"
    out.mkdir()
    env = {**os.environ, "PYTHONHASHSEED": "0", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, __file__, str(shards / "train-000000.tar"), str(out)], cwd=tmp_path,
        env=env, capture_output=True, text=True, timeout=TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    ranks = [json.loads((out / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["rank"] for r in ranks] == [0, 1] and all(r["world_size"] == 2 for r in ranks)
    assert [r["steps"] for r in ranks] == [STEPS, STEPS]
    assert [r["global_step"] for r in ranks] == [STEPS, STEPS]
    # the all-reduced gradients keep the replicas equal, and the steps moved them
    assert ranks[0]["start"] == ranks[1]["start"]
    assert ranks[0]["end"] == ranks[1]["end"]
    assert ranks[0]["end"] != ranks[0]["start"]
    # each rank saw its own batches
    assert all(np.isfinite(r["losses"]).all() for r in ranks)
    assert ranks[0]["losses"] != ranks[1]["losses"]
    ckpt = torch.load(out / "model.ckpt", weights_only=True)
    assert ckpt["global_step"] == STEPS
    grid = ckpt["hyper_parameters"]["transform"]["grid"]
    assert {k: grid[k] for k in REGION} == REGION


if __name__ == "__main__":
    run_ddp(sys.argv[1], sys.argv[2])
