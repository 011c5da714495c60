"""A 2-process CPU DDP run (gloo) of the data module alone.

The test writes 5 tiny shards of 2 frames, then runs this file as a script in a subprocess (with a
timeout, so a hang fails the test instead of blocking the suite): a Lightning ``Trainer`` with
``strategy="ddp"``, ``accelerator="cpu"``, ``devices=2`` fits, validates and tests a trivial
LightningModule that only records the frame ids it is given. Each rank writes what it saw.

It shows: the val/test (non-resampled) path gives each rank a disjoint set of whole shards
(rank r reads shards r, r + 2, ..., each frame exactly once over both ranks, with 2 DataLoader
workers per rank; 5 shards do not divide among 2 ranks x 2 workers, and evaluation still ends),
and training gives every rank the same number of batches (``epoch_length`` per epoch), so the
gradient all-reduce never waits on a rank that ran out.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

N_SHARDS, PER_SHARD, EPOCH_LENGTH, EPOCHS = 5, 2, 3, 2
TIMEOUT_S = 240


def _test_data_module():
    path = Path(__file__).with_name("test_data.py")
    spec = importlib.util.spec_from_file_location("_gadet_test_data", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_ddp(shards: str, out: str) -> None:
    """The script side: a Lightning DDP run over ``shards``; rank r writes ``out/rank<r>.json``."""
    import lightning as L
    import torch

    from gadet.models.data import ShardDataModule

    class Recorder(L.LightningModule):
        def __init__(self) -> None:
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(1))
            self.seen: dict[str, list[str]] = {"train": [], "validate": [], "test": []}
            self.train_batches = 0

        def training_step(self, batch, batch_idx):
            self.seen["train"].extend(batch.frame_ids)
            self.train_batches += 1
            return (self.w * batch.bev.mean()).sum() + self.w.square().sum()

        def validation_step(self, batch, batch_idx):
            if self.trainer.state.fn == "validate":
                self.seen["validate"].extend(batch.frame_ids)

        def test_step(self, batch, batch_idx):
            self.seen["test"].extend(batch.frame_ids)

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.1)

    grid = {"x_min_m": -10.0, "x_max_m": 10.0, "y_min_m": -10.0, "y_max_m": 10.0,
            "cell_size_m": 0.4}
    dm = ShardDataModule(
        train_shards=shards, val_shards=shards, test_shards=shards, transform={"grid": grid},
        loader={"batch_size": 1, "num_workers": 2, "epoch_length": EPOCH_LENGTH}, augment=None,
        seed=3,
    )
    model = Recorder()
    trainer = L.Trainer(
        strategy="ddp", accelerator="cpu", devices=2, max_epochs=EPOCHS, logger=False,
        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
        num_sanity_val_steps=0,
    )
    trainer.fit(model, datamodule=dm)
    trainer.validate(model, datamodule=dm, verbose=False)
    trainer.test(model, datamodule=dm, verbose=False)
    rank = trainer.global_rank
    result = {"rank": rank, "world_size": trainer.world_size, "train_batches": model.train_batches,
              "global_step": trainer.global_step, **model.seen}
    Path(out, f"rank{rank}.json").write_text(json.dumps(result))


def test_ddp_two_ranks_disjoint_eval_equal_train(tmp_path):
    shards = tmp_path / "shards"
    _test_data_module().write_shards(shards, n_shards=N_SHARDS, per_shard=PER_SHARD)
    out = tmp_path / "out"
    out.mkdir()
    env = {**os.environ, "PYTHONHASHSEED": "0", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, __file__, str(shards), str(out)], cwd=tmp_path, env=env,
        capture_output=True, text=True, timeout=TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    ranks = [json.loads((out / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["rank"] for r in ranks] == [0, 1] and all(r["world_size"] == 2 for r in ranks)

    # Training: the same number of batches on every rank, epoch_length per epoch.
    assert [r["train_batches"] for r in ranks] == [EPOCH_LENGTH * EPOCHS] * 2
    assert [r["global_step"] for r in ranks] == [EPOCH_LENGTH * EPOCHS] * 2

    # Evaluation: whole shards, disjoint between ranks, every frame exactly once.
    every = {f"synthetic/d0/{k:06d}" for k in range(N_SHARDS * PER_SHARD)}
    for split in ("validate", "test"):
        seen = [r[split] for r in ranks]
        assert len(seen[0]) + len(seen[1]) == len(every)
        assert set(seen[0]) | set(seen[1]) == every and not set(seen[0]) & set(seen[1])
        for r, ids in enumerate(seen):
            shards_seen = {int(f.rsplit("/", 1)[1]) // PER_SHARD for f in ids}
            assert shards_seen == set(range(r, N_SHARDS, 2))


if __name__ == "__main__":
    run_ddp(sys.argv[1], sys.argv[2])
