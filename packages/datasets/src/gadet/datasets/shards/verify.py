"""``--verify``: re-hash every file of a shard set and decode every sample.

Every problem is reported with the file (and, for a shard, the member) it is in; the check never
writes. A flipped byte in a shard shows up twice: the file's sha256 differs from the manifest, and
the damaged member's CRC-32 differs from the one in ``index/frames.parquet``.
"""

from __future__ import annotations

import os
import zlib
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq

from gadet.datasets.shards.manifest import MANIFEST_NAME, load_manifest
from gadet.datasets.shards.mcap_writer import read_mcap_points
from gadet.datasets.shards.sample import sample_to_frame
from gadet.datasets.shards.tar_writer import iter_tar_samples

CHECKED_DIRS = ("shards", "rows", "mcap", "index")


@dataclass(frozen=True)
class VerifyReport:
    """The outcome of :func:`verify_shards`: ``ok`` when ``errors`` is empty."""

    errors: tuple[str, ...]
    n_files: int
    n_samples: int

    @property
    def ok(self) -> bool:
        return not self.errors


def _member_crcs(out: Path, manifest) -> dict[str, int]:
    crcs: dict[str, int] = {}
    for rel, entry in manifest.files.items():
        if entry["kind"] == "rows" and rel.endswith(".frames.parquet") and (out / rel).is_file():
            try:
                col = pq.read_table(out / rel, columns=["member_crc32"])["member_crc32"]
            except Exception:  # noqa: BLE001 - reported when the rows file itself is checked
                continue
            for row in col.to_pylist():
                crcs.update(dict(row))
    return crcs


def _check_shard(out: Path, rel: str, entry: dict, crcs: dict[str, int]) -> tuple[list[str], int]:
    errors, n = [], 0
    keys = []
    try:
        for sample in iter_tar_samples(out / rel):
            keys.append(sample["__key__"])
            for ext, data in sample.items():
                if ext.startswith("__"):
                    continue
                member = f"{sample['__key__']}.{ext}"
                want = crcs.get(member)
                if want is None:
                    errors.append(f"{rel}: member {member}: not in the index")
                elif zlib.crc32(data) != want:
                    errors.append(
                        f"{rel}: member {member}: CRC-32 differs from the index (damaged)"
                    )
            try:
                sample_to_frame(sample)
            except ValueError as err:
                errors.append(f"{rel}: {err}")
            n += 1
    except ValueError as err:
        errors.append(str(err))
        return errors, n
    if n != entry.get("n_samples"):
        errors.append(f"{rel}: {n} samples, manifest says {entry.get('n_samples')}")
    elif keys and (keys[0] != entry.get("first_key") or keys[-1] != entry.get("last_key")):
        errors.append(f"{rel}: first/last keys {keys[0]}/{keys[-1]} differ from the manifest")
    return errors, n


def verify_shards(
    out_dir: str | os.PathLike, *, manifest_name: str = MANIFEST_NAME
) -> VerifyReport:
    """Check a shard set against its manifest.

    Checks: the manifest exists and is complete; every listed file exists with its size and
    sha256; every shard decodes sample by sample (member CRC-32s against the index, then
    :func:`sample_to_frame`) with the listed sample count and keys; every MCAP decodes with one
    point cloud per sample; every parquet file reads; and no file under ``shards/``, ``rows/``,
    ``mcap/`` or ``index/`` is missing from the manifest.
    """
    out = Path(out_dir)
    manifest = load_manifest(out, name=manifest_name)
    if manifest is None:
        return VerifyReport((f"{out}: no {manifest_name}",), 0, 0)
    errors: list[str] = []
    if not manifest.complete:
        errors.append(f"{out / manifest_name}: the build is not complete (rerun it to resume)")
    crcs = _member_crcs(out, manifest)
    n_samples = 0
    for rel in sorted(manifest.files):
        entry = manifest.files[rel]
        problem = manifest.verify_file(out, rel)
        if problem is not None:
            errors.append(problem)
            if not (out / rel).is_file():
                continue
        kind = entry["kind"]
        if kind == "shard":
            errs, n = _check_shard(out, rel, entry, crcs)
            errors.extend(errs)
            n_samples += n
        elif kind == "mcap":
            try:
                clouds = read_mcap_points(out / rel)
                if len(clouds) != entry.get("n_samples"):
                    errors.append(
                        f"{rel}: {len(clouds)} point clouds, manifest says {entry.get('n_samples')}"
                    )
            except ValueError as err:
                errors.append(f"{rel}: {err}")
        else:
            try:
                pq.read_table(out / rel)
            except Exception as err:  # noqa: BLE001 - any parquet failure is a finding
                errors.append(f"{rel}: parquet does not read: {err}")
    for d in CHECKED_DIRS:
        for p in sorted((out / d).rglob("*")) if (out / d).is_dir() else []:
            rel = p.relative_to(out).as_posix()
            if p.is_file() and not p.name.startswith(".") and rel not in manifest.files:
                errors.append(f"{rel}: on disk but missing from the manifest")
    return VerifyReport(tuple(errors), len(manifest.files), n_samples)
