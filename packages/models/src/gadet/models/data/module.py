"""The Lightning data module over webdataset shards (docs/design.md, "Data flow" and "Scale").

Its ``__init__`` arguments are the data part of the LightningCLI config schema (frozen records,
held in its hyperparameters as plain values); nothing is read in ``__init__``: shard lists are
expanded and the GT database is loaded in :meth:`ShardDataModule.setup`.

What the loader checks (every split): in :meth:`ShardDataModule.setup`, a shard list from a set
with a manifest against that manifest (:func:`gadet.datasets.shards.verify.match_manifest`:
a spec that is a directory or a glob must match every shard the manifest lists for its splits;
a spec that names shards, as a path or a brace list, reads that subset); while reading, every
member against its CRC-32 in the set's index and every frame's points and boxes for non-finite
values (:mod:`gadet.models.data.stream`). A failure raises
:class:`~gadet.datasets.shards.verify.ShardIntegrityError` naming the shard and the member;
``on_damaged="skip"`` skips a damaged sample instead, logs it and counts it
(:attr:`ShardDataModule.damaged_samples`, logged as ``data/damaged_samples``). A shard the
manifest lists but the spec misses is an error either way.
"""

from __future__ import annotations

from typing import Literal

import lightning as L
import torch
from lightning.pytorch.utilities import rank_zero_warn

from gadet.models.data.augment import AugmentSettings
from gadet.models.data.encoder import FrameEncoder
from gadet.models.data.stream import (
    ShardStream,
    StreamSettings,
    expand_shards,
    make_epoch_loader,
    spec_names_shards,
)
from gadet.models.settings import LoaderSettings, from_plain, to_plain
from gadet.models.transform import KITTI_ANCHOR_SIZES, TransformSettings

__all__ = ["KITTI_ANCHOR_SIZES", "ShardDataModule"]


class ShardDataModule(L.LightningDataModule):
    """Batches of encoded frames from webdataset shards, for fit / validate / test / predict.

    Its settings come as records, each a group of the CLI (``--data.loader.batch_size 1``): the
    input's (shared with the model, which the CLI links to it), the loader's and the
    augmentation's; each may also come as its plain form (a mapping of its fields).

    Parameters
    ----------
    train_shards, val_shards, test_shards, predict_shards : str or None
        Each a shard directory (every ``*.tar``), a glob, or a brace-expandable webdataset URL.
        Training resamples shards with replacement; the other splits read each shard once.
    transform : TransformSettings
        The encoding: grid, classes, anchor sizes, ground model, anchors and height slices.
    loader : LoaderSettings
        Batch size, workers, epoch length, shuffle buffer, freed-memory policy.
    augment : AugmentSettings or None
        How training frames are augmented (GT sampling when ``gt_database`` is set, flip,
        rotation, scale); None for no augmentation.
    gt_database : str or None
        The GT database parquet written by ``pipelines/build_shards.py``.
    gt_database_split : str or None
        Paste only objects of this split of the GT database (never val objects into training);
        ``None`` for all.
    on_damaged : {"stop", "skip"}
        What a damaged sample does (a member whose CRC-32 differs from the set's index, a
        sample that does not decode, non-finite points or boxes, a damaged tar): stop the run
        with a :class:`~gadet.datasets.shards.verify.ShardIntegrityError` naming the shard and
        the member (default), or, for long runs, skip it, log a warning and count it
        (:attr:`damaged_samples`; ``data/damaged_samples`` in the loggers).
    seed : int
        Root of every rng (shards, shuffle, augmentation, RANSAC).
    """

    def __init__(
        self,
        train_shards: str | None = None,
        val_shards: str | None = None,
        test_shards: str | None = None,
        predict_shards: str | None = None,
        *,
        # frozen records: one shared default instance is safe
        transform: TransformSettings = TransformSettings(),  # noqa: B008
        loader: LoaderSettings = LoaderSettings(),  # noqa: B008
        augment: AugmentSettings | None = AugmentSettings(),  # noqa: B008
        gt_database: str | None = None,
        gt_database_split: str | None = "train",
        on_damaged: Literal["stop", "skip"] = "stop",
        seed: int = 0,
    ) -> None:
        super().__init__()
        try:
            transform = from_plain(TransformSettings, transform)
            loader = from_plain(LoaderSettings, loader)
            augment = None if augment is None else from_plain(AugmentSettings, augment)
        except (TypeError, ValueError) as err:
            raise ValueError(f"ShardDataModule: {err}") from None
        if on_damaged not in ("stop", "skip"):
            raise ValueError(f"ShardDataModule: on_damaged must be 'stop' or 'skip', got "
                             f"{on_damaged!r}")
        self.save_hyperparameters()
        # hparams hold only plain types (checkpoints load with weights_only=True)
        for key in list(self.hparams):
            self.hparams[key] = to_plain(self.hparams[key])
        self.train_shards = train_shards
        self.val_shards = val_shards
        self.test_shards = test_shards
        self.predict_shards = predict_shards
        self.transform_settings = transform
        self.loader_settings = loader
        self.augment_settings = augment
        self.grid = transform.grid
        self.classes = list(transform.classes)
        self.encoder = FrameEncoder(transform, seed=seed)
        self.seed = seed
        self.gt_database_path = gt_database
        self.gt_database_split = gt_database_split
        self.on_damaged = on_damaged
        self._urls: dict[str, list[str]] = {}
        self._member_crcs: dict[str, dict] = {}
        self._streams: list[ShardStream] = []
        self._damaged_logged = 0
        self._gt_database = None
        self._epochs_started = 0

    @property
    def damaged_samples(self) -> int:
        """Damaged samples skipped so far by every loader of this module (``on_damaged="skip"``;
        always 0 with ``"stop"``)."""
        return sum(s.damaged.count for s in self._streams)

    # -- Lightning hooks ------------------------------------------------------------------------

    def setup(self, stage: str | None = None) -> None:
        """Expand the shard lists this stage needs and load the GT database for training."""
        wanted = {
            "fit": ("train", "val"), "validate": ("val",), "test": ("test",),
            "predict": ("predict",), None: ("train", "val", "test", "predict"),
        }.get(stage, ())
        specs = {"train": self.train_shards, "val": self.val_shards, "test": self.test_shards,
                 "predict": self.predict_shards}
        for split in wanted:
            if specs[split] is not None and split not in self._urls:
                from gadet.datasets.shards.verify import match_manifest

                spec = specs[split]
                urls = expand_shards(spec)
                self._member_crcs[split] = match_manifest(
                    urls, whole_splits=not spec_names_shards(spec), spec=spec)
                self._urls[split] = urls
        if stage == "fit" and "train" not in self._urls:
            raise ValueError("ShardDataModule: fit needs train_shards, got None")
        if (
            "train" in wanted and self.augment_settings is not None
            and self.gt_database_path is not None and self._gt_database is None
        ):
            from gadet.datasets.shards import read_gt_database

            db = read_gt_database(self.gt_database_path, split=self.gt_database_split)
            if len(db) == 0:
                raise ValueError(
                    f"ShardDataModule: GT database {self.gt_database_path} holds no object of "
                    f"split {self.gt_database_split!r} (set gt_database_split)"
                )
            self._gt_database = db

    def train_dataloader(self):
        return self._loader("train")

    def val_dataloader(self):
        # No val_shards: an empty list, which Lightning takes as "skip validation" (a fit on
        # training shards alone is legitimate; test and predict without shards stay errors).
        if self.val_shards is None:
            return []
        return self._loader("val")

    def test_dataloader(self):
        return self._loader("test")

    def predict_dataloader(self):
        return self._loader("predict")

    def on_before_batch_transfer(self, batch, dataloader_idx: int):
        """Log ``data/damaged_samples`` whenever the count of skipped samples grows."""
        n = self.damaged_samples
        trainer = getattr(self, "trainer", None)
        if n != self._damaged_logged and trainer is not None:
            self._damaged_logged = n
            trainer.callback_metrics["data/damaged_samples"] = torch.tensor(float(n))
            for lg in trainer.loggers:
                lg.log_metrics({"data/damaged_samples": float(n)}, step=trainer.global_step)
        return batch

    def teardown(self, stage: str) -> None:
        """Say how many damaged samples the run skipped, if any."""
        if self.damaged_samples:
            rank_zero_warn(f"ShardDataModule: skipped {self.damaged_samples} damaged samples "
                           "(on_damaged=skip; each one is in the log above)")

    # -- helpers --------------------------------------------------------------------------------

    def _rank_world(self) -> tuple[int, int]:
        trainer = getattr(self, "trainer", None)
        if trainer is not None:
            return int(trainer.global_rank), int(trainer.world_size)
        import torch.distributed as dist

        if dist.is_available() and dist.is_initialized():
            return dist.get_rank(), dist.get_world_size()
        return 0, 1

    def _current_epoch(self) -> int:
        trainer = getattr(self, "trainer", None)
        if trainer is not None:
            return int(trainer.current_epoch)
        epoch = self._epochs_started
        self._epochs_started += 1
        return epoch

    def stream(self, split: str) -> ShardStream:
        """The :class:`ShardStream` of ``split`` (``train``, ``val``, ``test``, ``predict``)."""
        if split not in self._urls:
            self.setup({"train": "fit", "val": "validate"}.get(split, split))
        if split not in self._urls:
            raise ValueError(f"ShardDataModule: no {split}_shards configured")
        rank, world = self._rank_world()
        train = split == "train"
        loader = self.loader_settings
        settings = StreamSettings(
            batch_size=loader.batch_size, resampled=train,
            batches_per_epoch=loader.epoch_length if train else None,
            shuffle_buffer=loader.shuffle_buffer, seed=self.seed, rank=rank, world_size=world,
            retain_freed_memory=loader.retain_freed_memory, on_damaged=self.on_damaged,
        )
        stream = ShardStream(
            self._urls[split], encoder=self.encoder, settings=settings,
            augment=self.augment_settings if train else None,
            gt_database=self._gt_database if train else None,
            member_crcs=self._member_crcs.get(split),
        )
        self._streams.append(stream)
        return stream

    def _loader(self, split: str):
        return make_epoch_loader(self.stream(split), num_workers=self.loader_settings.num_workers,
                                 epoch_fn=self._current_epoch)
