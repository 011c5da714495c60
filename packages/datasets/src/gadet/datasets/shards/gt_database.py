"""The GT database (``<out>/gt_database.parquet``): every labelled object's points in its own box
frame, the input of GT sampling (gadet.geometry.augment; the paper's augmentation, section 3.5).

Box frame: translate by -centre, then rotate by -yaw, so that the box is axis-aligned at the
origin (``|x| <= l/2``, ``|y| <= w/2``, ``|z| <= h/2``). Intensity is kept. One row per object that
is not DontCare; ``points`` is the little-endian float32 (n, 4) array as raw bytes.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from gadet.datasets.frame import Frame
from gadet.datasets.shards.sample import frame_key
from gadet.geometry.boxes import points_in_boxes

GT_SCHEMA = pa.schema(
    [
        ("key", pa.string()),
        ("split", pa.string()),
        ("object_index", pa.int32()),
        ("class", pa.string()),
        ("x", pa.float32()),
        ("y", pa.float32()),
        ("z", pa.float32()),
        ("l", pa.float32()),
        ("w", pa.float32()),
        ("h", pa.float32()),
        ("yaw", pa.float32()),
        ("n_points", pa.int64()),
        ("points", pa.binary()),
    ]
)
IGNORED_CLASSES = ("DontCare",)


def to_box_frame(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Points (n, 4) in the lidar frame -> the box frame of ``box`` (7,): -centre, then -yaw."""
    out = np.array(points, np.float32, copy=True)
    d = points[:, :2].astype(np.float64) - box[:2]
    c, s = np.cos(box[6]), np.sin(box[6])
    out[:, 0] = c * d[:, 0] + s * d[:, 1]
    out[:, 1] = -s * d[:, 0] + c * d[:, 1]
    out[:, 2] = points[:, 2] - box[2]
    return out


@dataclass(frozen=True)
class GtRows:
    """One frame's GT database rows (columns) and every box's point count (M,) incl. DontCare."""

    columns: dict
    n_points_in_box: np.ndarray


def points_in_each_box(points: np.ndarray, boxes: np.ndarray) -> list[np.ndarray]:
    """The indices (ascending) of the points inside each box: ``gadet.geometry.boxes.
    points_in_boxes`` membership, without its (N, M) matrix.

    Each box is tested only against the points with ``|x - x_box| <= r`` and ``|y - y_box| <= r``
    (``r``: half the BEV diagonal, plus a margin; the x-band found by binary search in the points
    sorted by x); no other point can be inside. ``points_in_boxes`` is elementwise, so testing a
    subset gives the same answers for the points tested.

    Returns
    -------
    list of M int64 arrays
    """
    p = np.asarray(points)
    b = np.asarray(boxes).reshape(-1, 7)
    n, m = len(p), len(b)
    if n == 0 or m == 0 or n * m < 50_000 or not np.isfinite(b).all():
        # small cases, and the original's checks and errors
        inside = points_in_boxes(p, b)
        return [np.flatnonzero(inside[:, j]) for j in range(m)]
    x = p[:, 0].astype(np.float64)
    order = np.argsort(x)  # any order: each band is sorted back below
    xs = x[order]
    bb = b.astype(np.float64)
    radius = 0.5 * np.hypot(bb[:, 3], bb[:, 4]) * (1 + 1e-6) + 1e-6
    lo = np.searchsorted(xs, bb[:, 0] - radius, side="left")
    hi = np.searchsorted(xs, bb[:, 0] + radius, side="right")
    out = []
    for j in range(m):
        idx = order[lo[j] : hi[j]]
        # the same bound in y: a 360-degree sweep puts many points in a box's x-band
        idx = np.sort(idx[np.abs(p[idx, 1].astype(np.float64) - bb[j, 1]) <= radius[j]])
        out.append(idx[points_in_boxes(p[idx], b[j : j + 1])[:, 0]] if len(idx) else idx)
    return out


def points_in_boxes_banded(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """The (N, M) bool of ``gadet.geometry.boxes.points_in_boxes``, from
    :func:`points_in_each_box`."""
    p = np.asarray(points)
    per_box = points_in_each_box(p, boxes)
    out = np.zeros((len(p), len(per_box)), dtype=bool)
    for j, idx in enumerate(per_box):
        out[idx, j] = True
    return out


def gt_rows(frame: Frame, *, split: str) -> GtRows:
    """GT database rows for one frame (one per object that is not DontCare)."""
    boxes = np.asarray(frame.boxes, np.float32).reshape(-1, 7)
    inside = points_in_each_box(frame.points, boxes)  # M index arrays
    counts = np.array([len(idx) for idx in inside], np.int64)
    keep = [i for i, n in enumerate(frame.names) if n not in IGNORED_CLASSES]
    key = frame_key(frame)
    blobs = []
    for i in keep:
        pts = to_box_frame(frame.points[inside[i]], boxes[i].astype(np.float64))
        blobs.append(pts.astype("<f4").tobytes())
    kb = boxes[keep] if keep else np.zeros((0, 7), np.float32)
    columns = {
        "key": [key] * len(keep),
        "split": [split] * len(keep),
        "object_index": np.asarray(keep, np.int32),
        "class": [frame.names[i] for i in keep],
        **{c: kb[:, j] for j, c in enumerate(("x", "y", "z", "l", "w", "h", "yaw"))},
        "n_points": counts[keep] if keep else np.zeros(0, np.int64),
        "points": blobs,
    }
    return GtRows(columns=columns, n_points_in_box=counts)


def gt_table(columns: Sequence[dict]) -> pa.Table:
    """The GT database table from per-frame column dicts."""
    cols = {}
    for f in GT_SCHEMA:
        parts = [c[f.name] for c in columns]
        if parts and isinstance(parts[0], np.ndarray):
            cols[f.name] = pa.array(np.concatenate(parts), type=f.type)
        else:
            cols[f.name] = pa.array([v for p in parts for v in p], type=f.type)
    return pa.table(cols, schema=GT_SCHEMA)


@dataclass(frozen=True)
class GtDatabase:
    """The GT database in memory; all fields have length D.

    Parameters
    ----------
    points : tuple of ndarray of shape (n_i, 4), float32
        Each object's points in its box frame.
    boxes : ndarray of shape (D, 7), float32
        The boxes in their source frame's lidar frame.
    names : tuple of str
    frame_keys : tuple of str
        The sample key of the frame each object came from.
    n_points : ndarray of shape (D,), int64
    splits : tuple of str
        The split each object's frame was built into.
    """

    points: tuple[np.ndarray, ...]
    boxes: np.ndarray
    names: tuple[str, ...]
    frame_keys: tuple[str, ...]
    n_points: np.ndarray
    splits: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.names)

    def select(self, mask: np.ndarray) -> GtDatabase:
        """The entries where ``mask`` (bool (D,) or indices) holds."""
        idx = np.flatnonzero(mask) if np.asarray(mask).dtype == bool else np.asarray(mask)
        return GtDatabase(
            points=tuple(self.points[i] for i in idx),
            boxes=self.boxes[idx],
            names=tuple(self.names[i] for i in idx),
            frame_keys=tuple(self.frame_keys[i] for i in idx),
            n_points=self.n_points[idx],
            splits=tuple(self.splits[i] for i in idx),
        )


def read_gt_database(path: str | os.PathLike, *, split: str | None = None) -> GtDatabase:
    """Read ``gt_database.parquet``.

    Parameters
    ----------
    path : path-like
    split : str, optional
        Keep only the objects of this split (a shard folder may hold train and val; pasting val
        objects into training frames would leak them).
    """
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as err:
        raise ValueError(f"{path}: not a readable GT database parquet file: {err}") from err
    missing = set(GT_SCHEMA.names) - set(table.column_names)
    if missing:
        raise ValueError(f"{path}: GT database lacks columns {sorted(missing)}")
    if split is not None:
        table = table.filter(pc.equal(table["split"], split))
    boxes = (
        np.stack([table[c].to_numpy() for c in ("x", "y", "z", "l", "w", "h", "yaw")], axis=1)
        .astype(np.float32)
        .reshape(-1, 7)
    )
    n_points = table["n_points"].to_numpy().astype(np.int64)
    blobs = table["points"].to_pylist()
    points = []
    for i, (blob, n) in enumerate(zip(blobs, n_points, strict=True)):
        pts = np.frombuffer(blob, dtype="<f4")
        if pts.size != 4 * n:
            raise ValueError(
                f"{path}: row {i}: {pts.size} floats for {n} points (expected {4 * n})"
            )
        points.append(pts.reshape(n, 4))
    return GtDatabase(
        points=tuple(points),
        boxes=boxes,
        names=tuple(table["class"].to_pylist()),
        frame_keys=tuple(table["key"].to_pylist()),
        n_points=n_points,
        splits=tuple(table["split"].to_pylist()),
    )
