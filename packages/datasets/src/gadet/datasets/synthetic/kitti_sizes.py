"""Object sizes drawn from KITTI's own labels: a compact table shipped with the package.

The table (``kitti_sizes.npz`` beside this module) is derived from the complete KITTI object
training ``label_2`` (7,481 files) by :func:`derive_size_table` (run by
``bench/derive_kitti_sizes.py``): for each class of :data:`SIZE_CLASSES` it holds the label count,
the median ``(l, w, h)`` over all labels, and up to :data:`MAX_ROWS` label sizes picked with a
fixed seed, in centimetres as KITTI prints them. Drawing a row keeps the joint distribution of
length, width and height (a long car is also a wide one).

Sizes are the label boxes' ``(l, w, h)`` in metres: length along the heading, width across,
height up.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from os import PathLike
from pathlib import Path

import numpy as np

from gadet.datasets.errors import DataFormatError

SIZE_CLASSES = ("Car", "Van", "Truck", "Pedestrian", "Cyclist")
MAX_ROWS = 3000
TABLE_PATH = Path(__file__).with_name("kitti_sizes.npz")
_SUBSAMPLE_SEED = 20130901  # fixed: the shipped rows are reproducible from the labels


@dataclass(frozen=True)
class SizeTable:
    """Per-class label sizes.

    Parameters
    ----------
    names : tuple of str
        The classes, in :data:`SIZE_CLASSES` order.
    counts : ndarray of shape (C,), int64
        Labels of each class in the source.
    medians_m : ndarray of shape (C, 3)
        Median ``(l, w, h)`` of each class over all its labels (m).
    rows_cm : tuple of ndarray of shape (R_c, 3), uint16
        Up to :data:`MAX_ROWS` label sizes ``(l, w, h)`` per class (cm).
    """

    names: tuple[str, ...]
    counts: np.ndarray
    medians_m: np.ndarray
    rows_cm: tuple[np.ndarray, ...]

    def rows_m(self, name: str) -> np.ndarray:
        """The rows of class ``name`` in metres, shape (R, 3)."""
        return self.rows_cm[self._index(name)].astype(np.float64) / 100.0

    def draw(self, name: str, rng: np.random.Generator) -> tuple[float, float, float]:
        """One ``(l, w, h)`` (m) of class ``name``: a row picked uniformly."""
        rows = self.rows_cm[self._index(name)]
        l, w, h = rows[int(rng.integers(len(rows)))].astype(np.float64) / 100.0
        return float(l), float(w), float(h)

    def _index(self, name: str) -> int:
        if name not in self.names:
            raise ValueError(f"no sizes for class {name!r}; expected one of {self.names}")
        return self.names.index(name)


def parse_label_sizes(text: str, *, path: str | PathLike = "<label>") -> list[tuple[str, tuple]]:
    """``(class, (l, w, h))`` of each object line of one KITTI ``label_2`` file.

    Raises
    ------
    DataFormatError
        On a line with fewer than 15 fields or a size that is not a number; it names
        ``path`` and the line.
    """
    out = []
    for k, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) < 15:
            raise DataFormatError(f"expected 15 or 16 fields, got {len(fields)}", path=path,
                                  line=k)
        try:
            h, w, l = (float(v) for v in fields[8:11])
        except ValueError:
            raise DataFormatError(f"h w l must be numbers, got {fields[8:11]}", path=path,
                                  line=k) from None
        out.append((fields[0], (l, w, h)))
    return out


def derive_size_table(labels: Iterable[tuple[str, str]]) -> SizeTable:
    """The size table of ``(path, text)`` label files, taken in the order given.

    Callers pass the files sorted by name so that the subsample is reproducible.
    """
    sizes: dict[str, list] = {name: [] for name in SIZE_CLASSES}
    for path, text in labels:
        for name, lwh in parse_label_sizes(text, path=path):
            if name in sizes:
                sizes[name].append(lwh)
    rng = np.random.default_rng(_SUBSAMPLE_SEED)
    counts, medians, rows = [], [], []
    for name in SIZE_CLASSES:
        cm = np.rint(np.asarray(sizes[name], np.float64).reshape(-1, 3) * 100.0)
        counts.append(len(cm))
        medians.append(np.median(cm, axis=0) / 100.0 if len(cm) else np.full(3, np.nan))
        if len(cm) > MAX_ROWS:
            cm = cm[np.sort(rng.choice(len(cm), MAX_ROWS, replace=False))]
        rows.append(cm.astype(np.uint16))
    return SizeTable(names=SIZE_CLASSES, counts=np.asarray(counts, np.int64),
                     medians_m=np.asarray(medians, np.float64), rows_cm=tuple(rows))


def label_files(folder: str | PathLike) -> list[tuple[str, str]]:
    """``(path, text)`` of every ``*.txt`` in a ``label_2`` folder, sorted by name."""
    return [(str(p), p.read_text()) for p in sorted(Path(folder).glob("*.txt"))]


def save_size_table(table: SizeTable, path: str | PathLike = TABLE_PATH) -> None:
    """Write ``table`` as a compressed ``.npz``."""
    np.savez_compressed(path, names=np.asarray(table.names), counts=table.counts,
                        medians_m=table.medians_m,
                        **{f"rows_{n}": r for n, r in zip(table.names, table.rows_cm,
                                                          strict=True)})


def read_size_table(path: str | PathLike = TABLE_PATH) -> SizeTable:
    """Read a table written by :func:`save_size_table`.

    Raises
    ------
    DataFormatError
        When the file lacks a field or a class's rows are not ``(R, 3)``.
    """
    with np.load(path) as npz:
        try:
            names = tuple(str(n) for n in npz["names"])
            rows = tuple(npz[f"rows_{n}"] for n in names)
            table = SizeTable(names=names, counts=npz["counts"], medians_m=npz["medians_m"],
                              rows_cm=rows)
        except KeyError as exc:
            raise DataFormatError(f"size table lacks {exc}", path=path) from None
    for name, r in zip(names, rows, strict=True):
        if r.ndim != 2 or r.shape[1] != 3 or len(r) == 0:
            raise DataFormatError(f"rows of {name} must be (R, 3), R > 0, got {r.shape}",
                                  path=path)
    return table


@lru_cache(maxsize=1)
def kitti_size_table() -> SizeTable:
    """The shipped table (read once)."""
    return read_size_table(TABLE_PATH)


__all__ = ["MAX_ROWS", "SIZE_CLASSES", "TABLE_PATH", "SizeTable", "derive_size_table",
           "kitti_size_table", "label_files", "parse_label_sizes", "read_size_table",
           "save_size_table"]
