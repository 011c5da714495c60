"""Atomic, hashed file writes: every output goes to a temporary name and is renamed into place.

A reader therefore sees either the previous complete file or the new complete file, never a
partial one; a crash (or a full disk) leaves only a ``.tmp-*`` file, which the next build removes.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

TMP_MARK = ".tmp-"
_CHUNK = 1 << 22


@dataclass(frozen=True)
class FileDigest:
    """The identity of one written file: its sha256 (hex) and its size in bytes."""

    sha256: str
    size: int


class HashingWriter:
    """A write-only file wrapper that hashes and counts what goes through it."""

    def __init__(self, raw) -> None:
        self._raw = raw
        self._hash = hashlib.sha256()
        self._size = 0

    def write(self, data) -> int:
        n = self._raw.write(data)
        self._hash.update(data)
        self._size += len(data)
        return n

    def tell(self) -> int:
        return self._size

    def flush(self) -> None:
        self._raw.flush()

    def digest(self) -> FileDigest:
        return FileDigest(self._hash.hexdigest(), self._size)


def tmp_path_for(path: Path) -> Path:
    """The temporary sibling that ``path`` is written to before the rename."""
    return path.with_name(f".{path.name}{TMP_MARK}{os.getpid()}")


@contextmanager
def atomic_writer(path: str | os.PathLike) -> Iterator[HashingWriter]:
    """Write ``path`` atomically; the yielded writer's ``.digest()`` is valid after the block.

    On any exception (``OSError(ENOSPC)`` included) the temporary file is removed and the
    previous content of ``path``, if any, stays as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path_for(path)
    try:
        with open(tmp, "wb") as raw:
            writer = HashingWriter(raw)
            yield writer
            raw.flush()
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> FileDigest:
    """Write ``data`` to ``path`` atomically and return its digest."""
    with atomic_writer(path) as f:
        f.write(data)
    return f.digest()


def hash_file(path: str | os.PathLike) -> FileDigest:
    """sha256 and size of a file on disk."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
            size += len(chunk)
    return FileDigest(h.hexdigest(), size)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_tmp(root: str | os.PathLike) -> list[Path]:
    """Delete the ``.tmp-<pid>`` leftovers of interrupted builds under ``root``; return them.

    Files of a process that is still running on this machine (another ``--part`` writing into
    the same folder) are left alone.
    """
    removed = []
    for p in sorted(Path(root).rglob(f".*{TMP_MARK}*")):
        pid = p.name.rsplit(TMP_MARK, 1)[-1]
        if p.is_file() and not (pid.isdigit() and _pid_alive(int(pid))):
            p.unlink()
            removed.append(p)
    return removed
