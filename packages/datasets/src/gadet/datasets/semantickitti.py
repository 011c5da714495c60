"""SemanticKITTI / KITTI odometry scans with per-point labels, for the ground-segmentation
evaluation (paper, section 4; docs/design.md, "Evaluation").

Layout::

    <root>/sequences/<NN>/velodyne/<frame:06d>.bin   float32 x y z intensity, N x 4 (as KITTI)
    <root>/sequences/<NN>/labels/<frame:06d>.label   uint32 per point, where labelled
    <root>/sequences/<NN>/times.txt                  seconds per scan (optional)

A label's lower 16 bits are the semantic class, its upper 16 bits the instance id. The ground
classes are road 40, parking 44, sidewalk 48, other-ground 49, lane-marking 60 and terrain 72;
vegetation (70) is counted apart, as in Patchwork++'s protocol.
"""

from __future__ import annotations

import os
from os import PathLike
from pathlib import Path

import numpy as np

from gadet.datasets.errors import DataFormatError
from gadet.datasets.folder import FrameFolder
from gadet.datasets.frame import Frame, ObjectMeta
from gadet.datasets.kitti.object import read_velodyne

GROUND_CLASSES = (40, 44, 48, 49, 60, 72)
VEGETATION_CLASS = 70
LABEL_BYTES = 4


def read_scan(path: str | PathLike, *, drop_nonfinite: bool = False) -> np.ndarray:
    """Read a scan ``.bin``: (N, 4) float32 ``[x, y, z, intensity]`` (same format as KITTI)."""
    return read_velodyne(path, drop_nonfinite=drop_nonfinite)


def read_labels(path: str | PathLike) -> np.ndarray:
    """Read a ``.label`` file.

    Returns
    -------
    ndarray of shape (N,), uint32
        Lower 16 bits semantic class, upper 16 bits instance id.
    """
    path = Path(path)
    size = os.stat(path).st_size
    if size % LABEL_BYTES:
        raise DataFormatError(
            f"expected a multiple of {LABEL_BYTES} bytes (uint32 per point), got {size} bytes",
            path=path,
        )
    return np.fromfile(path, dtype="<u4")


def semantic_class(labels: np.ndarray) -> np.ndarray:
    """(N,) uint16 semantic class (lower 16 bits) of SemanticKITTI labels."""
    return (np.asarray(labels, np.uint32) & 0xFFFF).astype(np.uint16)


def instance_id(labels: np.ndarray) -> np.ndarray:
    """(N,) uint16 instance id (upper 16 bits) of SemanticKITTI labels."""
    return (np.asarray(labels, np.uint32) >> 16).astype(np.uint16)


def is_ground_label(labels: np.ndarray) -> np.ndarray:
    """(N,) bool: the points whose semantic class is one of :data:`GROUND_CLASSES`."""
    return np.isin(semantic_class(labels), GROUND_CLASSES)


def _sequence_name(sequence: str | int) -> str:
    text = str(sequence)
    if not text.isdigit():
        raise ValueError(f"expected a sequence number like '00', got {sequence!r}")
    return f"{int(text):02d}"


class SemanticKittiSequence(FrameFolder):
    """The scans of one SemanticKITTI sequence.

    Parameters
    ----------
    root : str or PathLike
        The dataset folder holding ``sequences/`` (or ``sequences/`` itself).
    sequence : str or int
        ``"00"`` or ``0``.
    drop_nonfinite : bool
        Passed to :func:`read_scan`.

    ``seq[i]`` (position ``i`` in :attr:`frame_ids`, or a frame id ``"000001"``) is a
    ``Frame(source="semantickitti", drive="00", frame_id="000001", fov="360")`` without boxes,
    with ``point_labels`` where ``labels/<id>.label`` exists (``None`` otherwise) and the time
    from ``times.txt`` where that file exists.
    """

    frames_noun = "sequence"

    def __init__(
        self, root: str | PathLike, sequence: str | int, *, drop_nonfinite: bool = False
    ) -> None:
        root = Path(root)
        sequences = root if root.name == "sequences" else root / "sequences"
        self.sequence = _sequence_name(sequence)
        self.folder = sequences / self.sequence
        velodyne = self.folder / "velodyne"
        if not velodyne.is_dir():
            raise DataFormatError("expected a SemanticKITTI sequence with velodyne/",
                                  path=self.folder)
        self.drop_nonfinite = drop_nonfinite
        self._set_frame_ids(sorted(p.stem for p in velodyne.glob("*.bin")))
        self.times_s: np.ndarray | None = None
        times = self.folder / "times.txt"
        if times.is_file():
            self.times_s = _read_times(times)

    def label_path(self, frame_id: str) -> Path:
        return self.folder / "labels" / f"{frame_id}.label"

    def __getitem__(self, key: int | str) -> Frame:
        fid = self._frame_id(key)
        points = read_scan(self.folder / "velodyne" / f"{fid}.bin",
                           drop_nonfinite=self.drop_nonfinite)
        point_labels = None
        label_path = self.label_path(fid)
        if label_path.is_file():
            if self.drop_nonfinite:
                raise ValueError("drop_nonfinite cannot be used with per-point labels")
            point_labels = read_labels(label_path)
            if len(point_labels) != len(points):
                raise DataFormatError(
                    f"{len(point_labels)} point labels for {len(points)} points", path=label_path
                )
        timestamp = float("nan")
        if self.times_s is not None and fid.isdigit() and int(fid) < len(self.times_s):
            timestamp = float(self.times_s[int(fid)])
        return Frame(
            points=points,
            boxes=np.zeros((0, 7), np.float32),
            names=(),
            meta=ObjectMeta.empty(0),
            source="semantickitti",
            drive=self.sequence,
            frame_id=fid,
            timestamp_s=timestamp,
            fov="360",
            point_labels=point_labels,
        )


def _read_times(path: Path) -> np.ndarray:
    out = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            out.append(float(line))
        except ValueError:
            raise DataFormatError(
                f"expected seconds, got {line.strip()!r}", path=path, line=lineno
            ) from None
    return np.array(out, np.float64)


__all__ = [
    "GROUND_CLASSES",
    "VEGETATION_CLASS",
    "SemanticKittiSequence",
    "instance_id",
    "is_ground_label",
    "read_labels",
    "read_scan",
    "semantic_class",
]
