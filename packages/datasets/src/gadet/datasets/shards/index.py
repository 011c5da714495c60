"""The parquet index: ``index/frames.parquet`` (one row per frame) and ``index/objects.parquet``
(one row per object), for pandas / pyarrow queries over a shard set.

Difficulty categories:

- KITTI object difficulty (DESIGN.md, "Evaluation"), where 2D boxes exist: 0 easy (2D box height
  >= 40 px, occlusion <= 0, truncation <= 0.15), 1 moderate (>= 25 px, <= 1, <= 0.3), 2 hard
  (>= 25 px, <= 2, <= 0.5), -1 none (fails all three, DontCare, or no 2D box);
- the paper's 360-degree bins (section 4): distance ``"easy"`` for a BEV range of the box centre
  <= 20 m, ``"hard"`` for 20 < d <= 50 m, null beyond; density ``"easy"`` for >= 685 points in the
  box, ``"moderate"`` for 127..684, ``"hard"`` for <= 126.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from gadet.datasets.frame import Frame
from gadet.datasets.shards.sample import frame_key
from gadet.geometry.boxes import count_points_in_boxes

DISTANCE_EASY_MAX_M = 20.0
DISTANCE_HARD_MAX_M = 50.0
DENSITY_EASY_MIN = 685
DENSITY_HARD_MAX = 126
_KITTI_LEVELS = ((40.0, 0, 0.15), (25.0, 1, 0.30), (25.0, 2, 0.50))

FRAMES_SCHEMA = pa.schema(
    [
        ("key", pa.string()),
        ("split", pa.string()),
        ("source", pa.string()),
        ("drive", pa.string()),
        ("frame_id", pa.string()),
        ("timestamp_s", pa.float64()),
        ("fov", pa.string()),
        ("n_points", pa.int64()),
        ("n_objects", pa.int32()),
        ("object_counts", pa.map_(pa.string(), pa.int32())),
        ("shard", pa.string()),
        ("member_crc32", pa.map_(pa.string(), pa.int64())),
    ]
)

OBJECTS_SCHEMA = pa.schema(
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
        ("distance_m", pa.float32()),
        ("n_points_in_box", pa.int64()),
        ("truncation", pa.float32()),
        ("occlusion", pa.int8()),
        ("bbox_2d_height_px", pa.float32()),
        ("track_id", pa.int32()),
        ("difficulty", pa.int8()),
        ("distance_bin", pa.string()),
        ("density_bin", pa.string()),
    ]
)


def kitti_difficulty(
    bbox_2d: np.ndarray, occlusion: np.ndarray, truncation: np.ndarray, names: Sequence[str]
) -> np.ndarray:
    """KITTI difficulty per object: 0 easy, 1 moderate, 2 hard, -1 none.

    Parameters
    ----------
    bbox_2d : ndarray of shape (M, 4)
        ``[left, top, right, bottom]`` px; rows of -1 mean "no 2D box" (difficulty -1).
    occlusion : ndarray of shape (M,), int
    truncation : ndarray of shape (M,), float
    names : sequence of str, length M
        DontCare objects get -1.
    """
    bbox_2d = np.asarray(bbox_2d, np.float64).reshape(-1, 4)
    height = bbox_2d[:, 3] - bbox_2d[:, 1]
    has_2d = ~np.all(bbox_2d == -1.0, axis=1) & np.isfinite(height)
    out = np.full(len(bbox_2d), -1, np.int8)
    occ = np.asarray(occlusion)
    trunc = np.asarray(truncation)
    # hardest first, so that the easiest level that holds wins
    for level in (2, 1, 0):
        min_h, max_occ, max_trunc = _KITTI_LEVELS[level]
        ok = has_2d & (height >= min_h) & (occ <= max_occ) & (trunc <= max_trunc)
        out[ok] = level
    out[np.asarray([n == "DontCare" for n in names], bool)] = -1
    return out


def distance_bin(distance_m: np.ndarray) -> list[str | None]:
    """The paper's distance bin per object (see the module docstring)."""
    return [
        "easy" if d <= DISTANCE_EASY_MAX_M else "hard" if d <= DISTANCE_HARD_MAX_M else None
        for d in np.asarray(distance_m, np.float64)
    ]


def density_bin(n_points: np.ndarray) -> list[str]:
    """The paper's density bin per object (see the module docstring)."""
    return [
        "easy" if n >= DENSITY_EASY_MIN else "hard" if n <= DENSITY_HARD_MAX else "moderate"
        for n in np.asarray(n_points)
    ]


@dataclass(frozen=True)
class FrameRows:
    """The index rows of one frame: a frames row (dict) and the objects rows (column dict)."""

    frame: dict
    objects: dict


def frame_rows(
    frame: Frame,
    *,
    split: str,
    shard: str,
    n_points_in_box: np.ndarray | None = None,
    member_crc32: dict[str, int] | None = None,
) -> FrameRows:
    """Index rows for one frame.

    Parameters
    ----------
    frame : Frame
    split, shard : str
        The split name and the shard file (relative to the output folder) holding the frame.
    n_points_in_box : ndarray of shape (M,), optional
        Precomputed counts (the GT database computes them too); counted here when omitted.
    member_crc32 : dict, optional
        CRC-32 of each shard member's bytes, so that ``--verify`` can name a damaged member.
    """
    key = frame_key(frame)
    boxes = np.asarray(frame.boxes, np.float32).reshape(-1, 7)
    m = len(boxes)
    if n_points_in_box is None:
        n_points_in_box = count_points_in_boxes(frame.points, boxes)
    counts: dict[str, int] = {}
    for name in frame.names:
        counts[name] = counts.get(name, 0) + 1
    frame_row = {
        "key": key,
        "split": split,
        "source": frame.source,
        "drive": frame.drive,
        "frame_id": frame.frame_id,
        "timestamp_s": float(frame.timestamp_s),
        "fov": frame.fov,
        "n_points": len(frame.points),
        "n_objects": m,
        "object_counts": sorted(counts.items()),
        "shard": shard,
        "member_crc32": sorted((member_crc32 or {}).items()),
    }
    meta = frame.meta
    distance = np.hypot(boxes[:, 0], boxes[:, 1]).astype(np.float32)
    bbox = np.asarray(meta.bbox_2d, np.float32).reshape(-1, 4)
    height = np.where(np.all(bbox == -1.0, axis=1), np.nan, bbox[:, 3] - bbox[:, 1])
    objects = {
        "key": [key] * m,
        "split": [split] * m,
        "object_index": np.arange(m, dtype=np.int32),
        "class": list(frame.names),
        **{c: boxes[:, i] for i, c in enumerate(("x", "y", "z", "l", "w", "h", "yaw"))},
        "distance_m": distance,
        "n_points_in_box": np.asarray(n_points_in_box, np.int64),
        "truncation": np.asarray(meta.truncation, np.float32),
        "occlusion": np.asarray(meta.occlusion, np.int8),
        "bbox_2d_height_px": height.astype(np.float32),
        "track_id": np.asarray(meta.track_id, np.int32),
        "difficulty": kitti_difficulty(bbox, meta.occlusion, meta.truncation, frame.names),
        "distance_bin": distance_bin(distance),
        "density_bin": density_bin(n_points_in_box),
    }
    return FrameRows(frame=frame_row, objects=objects)


def frames_table(rows: Sequence[dict]) -> pa.Table:
    """The frames table from frame rows (in the order given)."""
    cols = {f.name: [r[f.name] for r in rows] for f in FRAMES_SCHEMA}
    return pa.table(cols, schema=FRAMES_SCHEMA)


def objects_table(columns: Sequence[dict]) -> pa.Table:
    """The objects table from per-frame column dicts (concatenated in the order given)."""
    cols = {}
    for f in OBJECTS_SCHEMA:
        parts = [c[f.name] for c in columns]
        if parts and isinstance(parts[0], np.ndarray):
            cols[f.name] = pa.array(np.concatenate(parts), type=f.type)
        else:
            cols[f.name] = pa.array([v for p in parts for v in p], type=f.type)
    return pa.table(cols, schema=OBJECTS_SCHEMA)
