"""Gaps between cars parked in a row, from KITTI's own labels: a quantile table shipped with the
package.

Real kerbside parking is tight: in the 7,481 KITTI object training frames a quarter of the cars
in a row stand less than 1.6 m from the next one, bumper to bumper. The table
(``kitti_gaps.npz`` beside this module) is derived from the complete ``label_2`` by
:func:`derive_gap_table` (run by ``bench/derive_kitti_sizes.py``):

- two labels (``Car`` or ``Van``) of one frame stand in a row when their headings agree within
  :data:`ROW_HEADING_DEG` (either way round: cars park facing both ways) and the second one's
  centre lies ahead of the first along its heading, at most :data:`ROW_OFFSET_M` to its side;
- a car's gap is the bumper-to-bumper distance to the nearest car ahead of it in its row,
  ``along - (l_1 + l_2) / 2`` in the ground plane, kept when below :data:`MAX_GAP_M` (beyond,
  the two are not neighbours in a row but cars on the same road) and not negative (two boxes
  that overlap: label noise, 8 of 7,338);
- the table holds the 0th to 100th percentiles of those gaps (metres) and their count.

:meth:`GapTable.draw` samples a gap by the inverse of that distribution.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from os import PathLike
from pathlib import Path

import numpy as np

from gadet.datasets.errors import DataFormatError
from gadet.datasets.kitti.labels import parse_label_lines

GAP_TABLE_PATH = Path(__file__).with_name("kitti_gaps.npz")
ROW_CLASSES = ("Car", "Van")
ROW_HEADING_DEG = 10.0
ROW_OFFSET_M = 0.8
MAX_GAP_M = 10.0


@dataclass(frozen=True)
class GapTable:
    """Percentiles of the gaps between neighbours in a row.

    Parameters
    ----------
    quantiles_m : ndarray of shape (101,)
        The 0th, 1st, ..., 100th percentile, metres, non-decreasing.
    count : int
        The gaps they were taken from.
    """

    quantiles_m: np.ndarray
    count: int

    def __post_init__(self) -> None:
        q = np.asarray(self.quantiles_m, np.float64)
        if q.shape != (101,) or not np.all(np.diff(q) >= 0):
            raise ValueError(f"quantiles_m must be 101 non-decreasing values, got shape {q.shape}")

    def draw(self, rng: np.random.Generator) -> float:
        """One gap (m): the table's distribution, linear between percentiles."""
        return float(np.interp(rng.uniform(0.0, 100.0), np.arange(101), self.quantiles_m))


def row_gaps(lwh_xz_ry: np.ndarray) -> np.ndarray:
    """The gap from each labelled vehicle of one frame to its nearest row neighbour ahead.

    Parameters
    ----------
    lwh_xz_ry : ndarray of shape (M, 4)
        Per label: length ``l`` (m), the camera-frame ground position ``x``, ``z`` (m) and the
        heading ``ry`` (rad), as in ``label_2``.

    Returns
    -------
    ndarray of shape (K,)
        One gap per vehicle that has a neighbour ahead in its row within :data:`MAX_GAP_M`
        (``K <= M``); negative where the two boxes overlap.
    """
    a = np.asarray(lwh_xz_ry, np.float64).reshape(-1, 4)
    l, x, z, ry = a.T
    u = np.stack([np.cos(ry), -np.sin(ry)], axis=1)  # heading in the camera's x-z plane
    d = np.stack([x[None, :] - x[:, None], z[None, :] - z[:, None]], axis=2)  # (M, M, 2) i -> j
    along = np.einsum("ijk,ik->ij", d, u)
    across = np.abs(d[..., 0] * u[:, None, 1] - d[..., 1] * u[:, None, 0])
    turn = np.abs((ry[None, :] - ry[:, None] + np.pi) % (2 * np.pi) - np.pi)
    aligned = np.minimum(turn, np.pi - turn) <= np.radians(ROW_HEADING_DEG)
    gap = along - (l[:, None] + l[None, :]) / 2
    ok = aligned & (along > 0) & (across <= ROW_OFFSET_M)
    gap = np.where(ok, gap, np.inf).min(axis=1, initial=np.inf)
    return gap[gap < MAX_GAP_M]


def parse_row_labels(text: str, *, path: str | PathLike = "<label>") -> np.ndarray:
    """``(l, x, z, ry)`` of the ``Car`` and ``Van`` lines of one ``label_2`` file, shape (M, 4).

    Raises
    ------
    DataFormatError
        As :func:`gadet.datasets.kitti.labels.parse_label_lines` (a line of the wrong column
        count or a field that is not a number), naming ``path`` and the line.
    """
    rows = [(o.dimensions[2], o.location[0], o.location[2], o.rotation_y)
            for o in parse_label_lines(text, source=path) if o.type in ROW_CLASSES]
    return np.asarray(rows, np.float64).reshape(-1, 4)


def derive_gap_table(labels: Iterable[tuple[str, str]]) -> GapTable:
    """The gap table of ``(path, text)`` label files."""
    gaps = [row_gaps(parse_row_labels(text, path=path)) for path, text in labels]
    every = np.concatenate(gaps) if gaps else np.zeros(0)
    every = every[every >= 0]
    if len(every) == 0:
        raise ValueError("derive_gap_table: no two vehicles stand in a row in these labels")
    return GapTable(quantiles_m=np.percentile(every, np.arange(101)), count=len(every))


def save_gap_table(table: GapTable, path: str | PathLike = GAP_TABLE_PATH) -> None:
    """Write ``table`` as a compressed ``.npz``."""
    np.savez_compressed(path, quantiles_m=table.quantiles_m, count=np.int64(table.count))


def read_gap_table(path: str | PathLike = GAP_TABLE_PATH) -> GapTable:
    """Read a table written by :func:`save_gap_table`.

    Raises
    ------
    DataFormatError
        When the file lacks a field or its percentiles are not 101 non-decreasing values.
    """
    with np.load(path) as npz:
        try:
            q, n = npz["quantiles_m"], int(npz["count"])
        except KeyError as exc:
            raise DataFormatError(f"gap table lacks {exc}", path=path) from None
    try:
        return GapTable(quantiles_m=q, count=n)
    except ValueError as exc:
        raise DataFormatError(str(exc), path=path) from None


@lru_cache(maxsize=1)
def kitti_gap_table() -> GapTable:
    """The shipped table (read once)."""
    return read_gap_table(GAP_TABLE_PATH)


__all__ = ["GAP_TABLE_PATH", "GapTable", "MAX_GAP_M", "ROW_CLASSES", "ROW_HEADING_DEG",
           "ROW_OFFSET_M", "derive_gap_table", "kitti_gap_table", "parse_row_labels",
           "read_gap_table", "row_gaps", "save_gap_table"]
