"""Deterministic webdataset tar shards: the same samples always give the same bytes.

Every member has mtime 0, uid/gid 0, empty owner names and mode 0644; samples are written in the
order given (the build sorts them by key) and each sample's members in sorted name order, so that
webdataset's grouping by key sees each sample as one consecutive run of members.
"""

from __future__ import annotations

import io
import os
import tarfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

from gadet.datasets.shards.atomic import FileDigest, atomic_writer


def _tarinfo(name: str, size: int) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.size = size
    info.mtime = 0
    info.mode = 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    info.type = tarfile.REGTYPE
    return info


def add_sample(tar: tarfile.TarFile, sample: Mapping) -> int:
    """Append a sample's members (``<key>.<ext>``, sorted) to an open tar; return payload bytes."""
    key = sample["__key__"]
    total = 0
    for ext in sorted(k for k in sample if not k.startswith("__")):
        data = sample[ext]
        if isinstance(data, str):
            data = data.encode()
        tar.addfile(_tarinfo(f"{key}.{ext}", len(data)), io.BytesIO(data))
        total += len(data)
    return total


def write_tar(path: str | os.PathLike, samples: Iterable[Mapping]) -> FileDigest:
    """Write samples into one tar at ``path`` atomically and deterministically.

    Parameters
    ----------
    path : path-like
        The shard file (``<out>/shards/<split>-<nnnnnn>.tar``).
    samples : iterable of dict
        webdataset samples: ``__key__`` and ``ext -> bytes``.

    Returns
    -------
    FileDigest
        sha256 and size of the written file.
    """
    with atomic_writer(path) as f:
        with tarfile.open(fileobj=f, mode="w", format=tarfile.GNU_FORMAT) as tar:
            for sample in samples:
                add_sample(tar, sample)
    return f.digest()


def iter_tar_samples(path: str | os.PathLike) -> Iterator[dict]:
    """Read a shard back as webdataset-style raw samples (``__key__``, ``__url__``, ext -> bytes).

    Used by ``--verify``; training reads shards through webdataset itself. A damaged tar raises
    ``ValueError`` naming the shard and the last member read.
    """
    path = Path(path)
    current: dict | None = None
    last = "<start of file>"
    try:
        with tarfile.open(path, mode="r:") as tar:
            for info in tar:
                if not info.isfile():
                    continue
                base = info.name.rsplit("/", 1)[-1]
                key, dot, ext = base.partition(".")
                if not dot:
                    raise ValueError(f"shard {path}: member {info.name!r} has no extension")
                data = tar.extractfile(info).read()
                if len(data) != info.size:
                    raise ValueError(f"shard {path}: member {info.name!r} is truncated")
                last = info.name
                if current is None or current["__key__"] != key:
                    if current is not None:
                        yield current
                    current = {"__key__": key, "__url__": str(path)}
                current[ext] = data
            end = tar.offset
        with open(path, "rb") as f:
            f.seek(end)
            marker = f.read(1024)
        if len(marker) < 1024 or any(marker):
            raise ValueError(
                f"shard {path}: truncated or corrupt after member {last!r} "
                "(no end-of-archive marker)"
            )
    except (tarfile.TarError, EOFError, OSError) as err:
        raise ValueError(f"shard {path}: corrupt tar after member {last!r}: {err}") from err
    if current is not None:
        yield current
