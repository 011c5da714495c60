"""The loader checks what it reads, through the CLI where users meet it: member CRC-32s against
the set's index, finite points and boxes, the shard spec against the manifest, and
``--data.on_damaged skip``.

The shard set is built by ``gadet.datasets.shards.write_shards`` from toy frames (2 frames per
shard, 3 train shards and 1 val shard, about 40 kB a frame); each test damages its own copy.
"""

from __future__ import annotations

import logging
import shutil
import tarfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from tests.models.test_cli import TINY_MODEL, toy_frame, toy_transform, write_shard

from gadet.datasets.frame import Frame, ObjectMeta
from gadet.datasets.shards import write_shards
from gadet.datasets.shards.build import sample_nbytes
from gadet.datasets.shards.sample import frame_to_sample
from gadet.datasets.shards.verify import ShardIntegrityError, match_manifest
from gadet.models.cli import main
from gadet.models.data import ShardDataModule
from gadet.models.data.stream import spec_names_shards

DATA = {
    "transform": toy_transform(0.4),
    "loader": {"batch_size": 1, "num_workers": 0, "epoch_length": 2},
    "augment": None,
}
TRAINER = {
    "accelerator": "cpu", "devices": 1, "logger": False, "enable_progress_bar": False,
    "enable_model_summary": False, "num_sanity_val_steps": 0, "enable_checkpointing": False,
}


def toy_frames(rng, drive: str, ids) -> list[Frame]:
    frames = []
    for i in ids:
        points, boxes, names = toy_frame(rng)
        frames.append(Frame(points=points, boxes=boxes, names=tuple(names),
                            meta=ObjectMeta.empty(len(names)), source="synthetic", drive=drive,
                            frame_id=f"{i:06d}"))
    return frames


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("set") / "set"
    rng = np.random.default_rng(0)
    train = toy_frames(rng, "toy", range(6))
    mb = 2.5 * sample_nbytes(frame_to_sample(train[0])) / 1e6  # 2 frames per shard
    write_shards(train, root, split="train", shard_size_mb=mb)
    write_shards(toy_frames(rng, "toy", range(10, 12)), root, split="val", shard_size_mb=mb)
    assert sorted(p.name for p in (root / "shards").glob("*.tar")) == [
        "train-000000.tar", "train-000001.tar", "train-000002.tar", "val-000000.tar"]
    return root


@pytest.fixture
def shard_set(pristine, tmp_path) -> Path:
    root = tmp_path / "set"
    shutil.copytree(pristine, root)
    return root


def config(tmp_path: Path, **data) -> Path:
    cfg = {"data": {**DATA, **data}, "model": TINY_MODEL,
           "trainer": {**TRAINER, "default_root_dir": str(tmp_path / "run")}}
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def flip_byte(shard: Path, member: str, at: int = 200) -> None:
    """Flip one byte ``at`` bytes into the payload of ``member`` (past the .npy header)."""
    with tarfile.open(shard) as tar:
        info = tar.getmember(member)
    raw = bytearray(shard.read_bytes())
    raw[info.offset_data + at] ^= 0x10
    shard.write_bytes(bytes(raw))


KEY = "synthetic__toy__000003"  # the second frame of train-000001.tar


def test_flipped_byte_stops_fit_naming_the_shard_and_the_member(shard_set, tmp_path):
    bad = shard_set / "shards" / "train-000001.tar"
    flip_byte(bad, f"{KEY}.points.npy")
    cfg = config(tmp_path, train_shards=str(shard_set / "shards" / "train-*.tar"))
    with pytest.raises(ShardIntegrityError) as err:
        main(["fit", "--config", str(cfg), "--trainer.max_steps=6"])
    text = str(err.value)
    assert f"{bad}: member {KEY}.points.npy: CRC-32 " in text and "the index holds" in text


def test_flipped_byte_in_val_stops_validate(shard_set, tmp_path):
    bad = shard_set / "shards" / "val-000000.tar"
    flip_byte(bad, "synthetic__toy__000011.labels.json", at=3)
    cfg = config(tmp_path, val_shards=str(shard_set / "shards" / "val-*.tar"))
    with pytest.raises(ShardIntegrityError, match="CRC-32") as err:
        main(["validate", "--config", str(cfg)])
    assert str(err.value).startswith(f"{bad}: member synthetic__toy__000011.labels.json: ")


def test_skip_mode_predicts_every_other_frame_and_counts_the_damaged_one(shard_set, tmp_path,
                                                                         caplog):
    bad = shard_set / "shards" / "train-000001.tar"
    flip_byte(bad, f"{KEY}.boxes.npy", at=130)
    out = tmp_path / "pred"
    cfg = config(tmp_path, predict_shards=str(shard_set / "shards" / "train-*.tar"))
    args = ["predict", "--config", str(cfg), f"--prediction_writer.output_dir={out}"]
    with caplog.at_level(logging.WARNING, logger="gadet.models.data.stream"):
        cli = main([*args, "--data.on_damaged", "skip"])
    written = sorted(p.stem for p in (out / "synthetic" / "toy" / "label_2").glob("*.txt"))
    assert written == ["000000", "000001", "000002", "000004", "000005"]  # 000003 skipped
    assert cli.datamodule.damaged_samples == 1
    assert float(cli.trainer.callback_metrics["data/damaged_samples"]) == 1.0
    logged = [r.getMessage() for r in caplog.records if "on_damaged=skip" in r.getMessage()]
    assert len(logged) == 1 and f"{bad}: member {KEY}.boxes.npy: CRC-32" in logged[0]
    with pytest.raises(ShardIntegrityError, match="boxes.npy: CRC-32"):  # the default stops
        main(args)


def test_non_finite_points_stop_predict(tmp_path):
    rng = np.random.default_rng(1)
    frames = [(f"{i:06d}", toy_frame(rng)) for i in range(3)]
    frames[1][1][0][17, 2] = np.nan
    frames[2][1][1][0, 3] = np.inf  # a box length
    shard = tmp_path / "hand" / "val-000000.tar"  # written by hand: no manifest, no index
    shard.parent.mkdir()
    write_shard(shard, frames)
    cfg = config(tmp_path, predict_shards=str(shard))
    args = ["predict", "--config", str(cfg), f"--prediction_writer.output_dir={tmp_path / 'p'}"]
    with pytest.raises(ShardIntegrityError) as err:
        main(args)
    assert str(err.value).startswith(
        f"{shard}: member synthetic__toy__000001.points.npy: 1 of ") and "row 17" in str(err.value)
    cli = main([*args, "--data.on_damaged=skip"])
    assert cli.datamodule.damaged_samples == 2  # the NaN point and the infinite box


def test_shard_missing_on_disk_is_an_error_naming_it(shard_set, tmp_path):
    gone = shard_set / "shards" / "train-000001.tar"
    gone.unlink()
    cfg = config(tmp_path, train_shards=str(shard_set / "shards" / "train-*.tar"))
    with pytest.raises(ShardIntegrityError) as err:
        main(["fit", "--config", str(cfg), "--trainer.max_steps=1", "--data.on_damaged=skip"])
    assert str(err.value).startswith(
        f"{gone}: listed in {shard_set / 'manifest.json'} for split 'train' but missing on disk")


def test_spec_that_no_longer_matches_a_listed_shard(shard_set, tmp_path):
    (shard_set / "shards" / "train-000002.tar").rename(shard_set / "shards" / "train-2.tar.old")
    spec = str(shard_set / "shards" / "train-00000?.tar")
    with pytest.raises(ShardIntegrityError, match="train-000002.tar: listed in .* but missing"):
        main(["fit", "--config", str(config(tmp_path, train_shards=spec)), "--trainer.max_steps=1"])
    # a glob that leaves a shard out on purpose is still "the split": say how to read a subset
    (shard_set / "shards" / "train-2.tar.old").rename(shard_set / "shards" / "train-000002.tar")
    dm = ShardDataModule(val_shards=str(shard_set / "shards" / "train-00000[01].tar"),
                         **DATA)
    with pytest.raises(ShardIntegrityError) as err:
        dm.setup("validate")
    text = str(err.value)
    assert text.startswith(f"{shard_set / 'shards' / 'train-000002.tar'}: listed in ")
    assert "not matched by the shard spec" in text and "brace list" in text


def test_a_spec_that_names_shards_reads_that_subset(shard_set):
    s = shard_set / "shards"
    for spec in (s / "train-000001.tar", s / "train-{000000..000001}.tar"):
        assert spec_names_shards(str(spec))
        dm = ShardDataModule(val_shards=str(spec), **DATA)
        dm.setup("validate")
        ids = [f for b in dm.val_dataloader() for f in b.frame_ids]
        assert ids == [f"synthetic/toy/{k:06d}" for k in range(2 if "{" not in str(spec) else 0,
                                                                  4)]
    assert not spec_names_shards(str(s)) and not spec_names_shards(str(s / "train-*.tar"))


def test_the_directory_spec_needs_every_split_it_touches(shard_set):
    (shard_set / "shards" / "val-000000.tar").unlink()
    (shard_set / "shards" / "train-000000.tar").rename(shard_set / "shards" / "val-000000.tar")
    with pytest.raises(ShardIntegrityError, match="train-000000.tar: listed in .*missing on disk"):
        match_manifest(sorted(str(p) for p in (shard_set / "shards").glob("*.tar")),
                       whole_splits=True)


def test_a_tar_the_manifest_does_not_list_is_refused(shard_set):
    extra = shard_set / "shards" / "train-000009.tar"
    shutil.copy(shard_set / "shards" / "train-000000.tar", extra)
    with pytest.raises(ShardIntegrityError, match="does not list shards/train-000009.tar"):
        match_manifest([str(extra)], whole_splits=False)


def test_a_damaged_index_is_named(shard_set):
    index = shard_set / "index" / "frames.parquet"
    index.write_bytes(index.read_bytes()[:-1] + b"x")
    with pytest.raises(ShardIntegrityError, match="index/frames.parquet: sha256"):
        match_manifest([str(shard_set / "shards" / "val-000000.tar")], whole_splits=False)


def test_member_crcs_come_from_the_index(shard_set):
    import zlib

    from gadet.datasets.shards.tar_writer import iter_tar_samples

    shard = str(shard_set / "shards" / "train-000001.tar")
    crcs = match_manifest([shard], whole_splits=False)[shard]
    samples = list(iter_tar_samples(shard))
    assert sorted(crcs) == [s["__key__"] for s in samples] == [
        "synthetic__toy__000002", "synthetic__toy__000003"]
    for s in samples:
        assert crcs[s["__key__"]] == {
            ext: zlib.crc32(v) for ext, v in s.items() if not ext.startswith("__")}


def test_a_shard_cut_to_fewer_samples_is_named(shard_set):
    """A tar rewritten whole, with one sample less: every header is sound, the index knows."""
    from gadet.datasets.shards.tar_writer import iter_tar_samples, write_tar

    shard = shard_set / "shards" / "train-000001.tar"
    write_tar(shard, list(iter_tar_samples(shard))[:1])
    dm = ShardDataModule(val_shards=str(shard), **DATA)
    dm.setup("validate")
    with pytest.raises(ShardIntegrityError, match="1 samples, the index lists 2") as err:
        list(dm.val_dataloader())
    assert str(err.value).startswith(f"{shard}: ")


def test_intact_set_reads_every_frame_with_checks(shard_set):
    dm = ShardDataModule(val_shards=str(shard_set / "shards"), **DATA)
    dm.setup("validate")
    assert set(dm._member_crcs["val"]) == {str(p) for p in (shard_set / "shards").glob("*.tar")}
    ids = [f for b in dm.val_dataloader() for f in b.frame_ids]
    assert ids == [f"synthetic/toy/{k:06d}" for k in (*range(6), 10, 11)]
    assert dm.damaged_samples == 0


def test_the_stream_crc_is_zlibs_crc32():
    """ISA-L's CRC-32 when installed, zlib's otherwise: the same polynomial (the standard check
    value of CRC-32/ISO-HDLC over b"123456789" is 0xCBF43926), as the build's zlib wrote it."""
    import zlib

    from gadet.models.data.stream import crc32

    assert crc32(b"123456789") == zlib.crc32(b"123456789") == 0xCBF43926
    data = np.random.default_rng(3).bytes(100_003)
    assert crc32(data) == zlib.crc32(data)


def test_a_truncated_tar_skips_the_rest_of_the_shard_and_counts_what_is_lost(shard_set):
    shard = shard_set / "shards" / "train-000001.tar"
    with tarfile.open(shard) as tar:
        cut = tar.getmember(f"{KEY}.labels.json").offset_data + 10  # inside its 2nd sample
    shard.write_bytes(shard.read_bytes()[:cut])
    dm = ShardDataModule(val_shards=str(shard_set / "shards" / "train-*.tar"),
                         on_damaged="skip", **DATA)
    dm.setup("validate")
    ids = [f for b in dm.val_dataloader() for f in b.frame_ids]
    assert ids == [f"synthetic/toy/{k:06d}" for k in (0, 1, 2, 4, 5)]
    assert dm.damaged_samples == 1  # the index lists 2 samples, 1 was read whole


def test_skip_mode_stops_when_nothing_but_damage_comes(shard_set, tmp_path, monkeypatch):
    from gadet.models.data import stream

    monkeypatch.setattr(stream, "MAX_DAMAGED_IN_A_ROW", 5)
    for shard in sorted((shard_set / "shards").glob("train-*.tar")):
        with tarfile.open(shard) as tar:
            keys = sorted({m.name.split(".")[0] for m in tar.getmembers()})
        for key in keys:
            flip_byte(shard, f"{key}.meta.json", at=5)
    cfg = config(tmp_path, train_shards=str(shard_set / "shards" / "train-*.tar"))
    with pytest.raises(ShardIntegrityError, match="5 damaged samples in a row and no good one"):
        main(["fit", "--config", str(cfg), "--trainer.max_steps=1", "--data.on_damaged=skip"])


@pytest.mark.slow
def test_train_py_exits_non_zero_naming_the_shard_and_the_member(shard_set, tmp_path,
                                                                 repo_root):
    import subprocess
    import sys

    bad = shard_set / "shards" / "train-000001.tar"
    flip_byte(bad, f"{KEY}.points.npy")
    cfg = config(tmp_path, train_shards=str(shard_set / "shards" / "train-*.tar"))
    run = subprocess.run(
        [sys.executable, str(repo_root / "pipelines" / "train.py"), "fit", "--config", str(cfg),
         "--trainer.max_steps=2"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert run.returncode == 1
    assert f"ShardIntegrityError: {bad}: member {KEY}.points.npy: CRC-32 " in run.stderr


def test_check_finite_on_raw_samples():
    from gadet.datasets.shards.sample import encode_npy
    from gadet.models.data.stream import check_finite

    empty = {"__key__": "k", "points.npy": encode_npy(np.zeros((0, 4), np.float32)),
             "boxes.npy": encode_npy(np.zeros((0, 7), np.float32))}
    assert check_finite(empty, url="s.tar") is None
    boxes = np.ones((3, 7), np.float32)
    boxes[2, 6] = -np.inf
    bad = {**empty, "boxes.npy": encode_npy(boxes)}
    assert str(check_finite(bad, url="s.tar")) == (
        "s.tar: member k.boxes.npy: 1 of 3 boxes are not finite (NaN or inf), the first at "
        "row 2: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, -inf]")
    assert check_finite({**empty, "points.npy": b"not npy"}, url="s.tar") is None  # decode's job


def test_worker_processes_raise_the_same_error_and_share_the_count(shard_set):
    """DataLoader workers: the error comes back as a ShardIntegrityError naming the shard and
    the member, and the samples the workers skip add up in the main process."""
    bad = shard_set / "shards" / "train-000001.tar"
    flip_byte(bad, f"{KEY}.points.npy")
    spec = str(shard_set / "shards" / "train-*.tar")
    dm = ShardDataModule(val_shards=spec, **{**DATA, "loader": {"batch_size": 1, "num_workers": 1}})
    dm.setup("validate")
    with pytest.raises(ShardIntegrityError) as err:
        list(dm.val_dataloader())
    assert f"{bad}: member {KEY}.points.npy: CRC-32 " in str(err.value)
    dm = ShardDataModule(val_shards=spec, on_damaged="skip",
                         **{**DATA, "loader": {"batch_size": 1, "num_workers": 2}})
    dm.setup("validate")
    ids = sorted(f for b in dm.val_dataloader() for f in b.frame_ids)
    assert ids == [f"synthetic/toy/{k:06d}" for k in (0, 1, 2, 4, 5)]
    assert dm.damaged_samples == 1
