"""KITTI raw drives: velodyne sweeps with timestamps, ``tracklet_labels.xml``, and the mapping
between the object benchmark's frames and the raw drives.

Layout (one date folder per recording day)::

    <root>/<date>/calib_velo_to_cam.txt, calib_cam_to_cam.txt, calib_imu_to_velo.txt
    <root>/<date>/<date>_drive_<nnnn>_sync/velodyne_points/data/<frame:010d>.bin
    <root>/<date>/<date>_drive_<nnnn>_sync/velodyne_points/timestamps.txt
    <root>/<date>/<date>_drive_<nnnn>_sync/tracklet_labels.xml
    <root>/<date>/<date>_drive_<nnnn>_sync/labels/<frame:010d>.label   (optional, per point)

A tracklet is one object followed over consecutive frames, starting at ``first_frame``: a class,
one size ``h w l`` and one pose per frame. Each pose's ``tx ty tz`` is the bottom centre of the
box in the velodyne (lidar) frame and ``rz`` its yaw, so the box of docs/design.md is
``[tx, ty, tz + h/2, l, w, h, wrap(rz)]``. Poses carry a ``state`` (1 interpolated, 2 labelled),
an ``occlusion`` (-1 unset, 0 visible, 1 partly, 2 fully occluded) and a ``truncation``
(0 in the image, 1 truncated, 2 out of the image, 99 behind it). Tracklets cover the full turn
around the car, so raw frames are 360 degree frames (``fov="360"``), the labels the paper's
360 degree experiments train on (docs/design.md, "Data flow").

The file is boost-serialization XML and is parsed with :mod:`defusedxml`, which refuses entity
declarations (the "billion laughs" expansion bomb) and external references.

Object frame ``i`` of the KITTI object training set comes from the raw line
``train_mapping[train_rand[i] - 1]`` (``train_rand`` is 1-based), see
:func:`read_object_raw_mapping`.
"""

from __future__ import annotations

import calendar
import re
import time
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np
from defusedxml import DefusedXmlException
from defusedxml.ElementTree import DefusedXMLParser

from gadet.datasets.errors import DataFormatError
from gadet.datasets.folder import FrameFolder
from gadet.datasets.frame import Frame, ObjectMeta
from gadet.datasets.kitti.calib import KittiCalib, read_raw_calib
from gadet.datasets.kitti.object import read_velodyne
from gadet.datasets.semantickitti import read_labels
from gadet.geometry.boxes import wrap_angle

# Pose states, occlusion and truncation codes of tracklet_labels.xml (KITTI raw devkit).
STATE_UNSET, STATE_INTERPOLATED, STATE_LABELED = 0, 1, 2
OCCLUSION_UNSET, OCCLUSION_VISIBLE, OCCLUSION_PARTLY, OCCLUSION_FULLY = -1, 0, 1, 2
TRUNCATION_IN_IMAGE, TRUNCATION_TRUNCATED, TRUNCATION_OUT_IMAGE, TRUNCATION_BEHIND_IMAGE = (
    0, 1, 2, 99,
)
_POSE_INT_FIELDS = ("state", "occlusion", "occlusion_kf", "truncation")
_POSE_FLOAT_FIELDS = ("amt_occlusion", "amt_occlusion_kf", "amt_border_l", "amt_border_r",
                      "amt_border_kf")


@dataclass(frozen=True, eq=False)
class Tracklet:
    """One object of ``tracklet_labels.xml`` followed over ``P`` consecutive frames.

    Parameters
    ----------
    track_id : int
        Index of the tracklet in its file.
    object_type : str
        Class as written (``Car``, ``Cyclist``, ``Tram``, ...).
    h, w, l : float
        Box height, width and length in metres.
    first_frame : int
        Raw frame number of the first pose.
    translation : ndarray of shape (P, 3), float64
        ``tx ty tz``: bottom centre in the velodyne frame, metres.
    rotation : ndarray of shape (P, 3), float64
        ``rx ry rz`` in radians; ``rz`` is the yaw.
    state, occlusion, occlusion_kf, truncation : ndarray of shape (P,), int16
        Per-pose codes (module docstring).
    amt_occlusion, amt_occlusion_kf, amt_border_l, amt_border_r, amt_border_kf : ndarray (P,)
        The devkit's remaining per-pose fields, float64.
    finished : bool
        The annotator's ``finished`` flag.
    """

    track_id: int
    object_type: str
    h: float
    w: float
    l: float
    first_frame: int
    translation: np.ndarray
    rotation: np.ndarray
    state: np.ndarray
    occlusion: np.ndarray
    occlusion_kf: np.ndarray
    truncation: np.ndarray
    amt_occlusion: np.ndarray
    amt_occlusion_kf: np.ndarray
    amt_border_l: np.ndarray
    amt_border_r: np.ndarray
    amt_border_kf: np.ndarray
    finished: bool = True

    def __len__(self) -> int:
        return len(self.translation)

    @property
    def frames(self) -> np.ndarray:
        """(P,) int64 raw frame number of each pose."""
        return self.first_frame + np.arange(len(self), dtype=np.int64)

    def boxes(self) -> np.ndarray:
        """(P, 7) float32 lidar-frame centre boxes ``[x, y, z, l, w, h, yaw]``, one per pose."""
        p = len(self)
        centre = self.translation + np.array([0.0, 0.0, self.h / 2])
        size = np.broadcast_to([self.l, self.w, self.h], (p, 3))
        yaw = wrap_angle(self.rotation[:, 2])
        return np.column_stack([centre, size, yaw]).astype(np.float32)


class _LineTarget:
    """An ElementTree builder that remembers the source line of every element."""

    def __init__(self) -> None:
        self._builder = ET.TreeBuilder()
        self.lines: dict[int, int] = {}
        self.expat = None

    def start(self, tag, attrs):
        elem = self._builder.start(tag, attrs)
        self.lines[id(elem)] = self.expat.CurrentLineNumber
        return elem

    def end(self, tag):
        return self._builder.end(tag)

    def data(self, data):
        self._builder.data(data)

    def close(self):
        return self._builder.close()


def _parse_xml(path: Path) -> tuple[ET.Element, dict[int, int]]:
    target = _LineTarget()
    parser = DefusedXMLParser(target=target)
    target.expat = parser.parser
    try:
        parser.feed(path.read_bytes())
        root = parser.close()
    except DefusedXmlException as e:
        raise DataFormatError(
            f"refused unsafe XML ({type(e).__name__}: {e})",
            path=path, line=target.expat.CurrentLineNumber,
        ) from None
    except SyntaxError as e:  # ElementTree's ParseError
        line = getattr(e, "position", (None,))[0]
        raise DataFormatError(f"malformed XML: {e}", path=path, line=line) from None
    return root, target.lines


class _TrackletParser:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.root, self.lines = _parse_xml(path)

    def error(self, message: str, elem: ET.Element) -> DataFormatError:
        return DataFormatError(message, path=self.path, line=self.lines.get(id(elem)))

    def child(self, parent: ET.Element, tag: str) -> ET.Element:
        elem = parent.find(tag)
        if elem is None:
            raise self.error(f"<{parent.tag}> lacks <{tag}>", parent)
        return elem

    def number(self, parent: ET.Element, tag: str, kind=float):
        elem = self.child(parent, tag)
        text = (elem.text or "").strip()
        try:
            value = kind(text)
        except ValueError:
            raise self.error(
                f"expected {'an integer' if kind is int else 'a number'} in <{tag}>, got {text!r}",
                elem,
            ) from None
        if kind is float and not np.isfinite(value):
            raise self.error(f"expected a finite number in <{tag}>, got {text!r}", elem)
        return value

    def counted_items(self, parent: ET.Element) -> list[ET.Element]:
        count = self.number(parent, "count", int)
        items = parent.findall("item")
        if len(items) != count:
            raise self.error(
                f"<{parent.tag}> says <count>{count}</count> but holds {len(items)} items",
                self.child(parent, "count"),
            )
        return items

    def tracklet(self, track_id: int, item: ET.Element) -> Tracklet:
        poses = self.counted_items(self.child(item, "poses"))
        pose_values = {
            **{k: [self.number(p, k) for p in poses] for k in ("tx", "ty", "tz", "rx", "ry", "rz")},
            **{k: [self.number(p, k, int) for p in poses] for k in _POSE_INT_FIELDS},
            **{k: [self.number(p, k) for p in poses] for k in _POSE_FLOAT_FIELDS},
        }
        finished = item.find("finished")
        dims = {k: self.number(item, k) for k in ("h", "w", "l")}
        if not all(v > 0 for v in dims.values()):
            raise self.error(
                "expected a box with sizes > 0, got "
                + ", ".join(f"{k} {v}" for k, v in dims.items()),
                self.child(item, min(dims, key=dims.get)),
            )
        return Tracklet(
            track_id=track_id,
            object_type=(self.child(item, "objectType").text or "").strip(),
            **dims,
            first_frame=self.number(item, "first_frame", int),
            translation=np.array([pose_values[k] for k in ("tx", "ty", "tz")]).T.reshape(-1, 3),
            rotation=np.array([pose_values[k] for k in ("rx", "ry", "rz")]).T.reshape(-1, 3),
            **{k: np.array(pose_values[k], np.int16) for k in _POSE_INT_FIELDS},
            **{k: np.array(pose_values[k], np.float64) for k in _POSE_FLOAT_FIELDS},
            finished=finished is None or (finished.text or "").strip() == "1",
        )

    def parse(self) -> list[Tracklet]:
        root = self.root
        tracklets = root if root.tag == "tracklets" else root.find("tracklets")
        if tracklets is None:
            raise self.error(f"expected <tracklets>, got <{root.tag}>", root)
        return [self.tracklet(i, item) for i, item in enumerate(self.counted_items(tracklets))]


def read_tracklets(path: str | PathLike) -> list[Tracklet]:
    """Read a KITTI raw ``tracklet_labels.xml``.

    Parameters
    ----------
    path : str or PathLike

    Returns
    -------
    list of Tracklet
        In file order (``track_id`` = position).

    Raises
    ------
    DataFormatError
        On malformed or unsafe XML (entity declarations, external references), a ``<count>``
        that differs from the number of items that follow, a missing, non-numeric or non-finite
        field, or a size ``h``, ``w`` or ``l`` <= 0; with the file and line.
    """
    return _TrackletParser(Path(path)).parse()


@dataclass(frozen=True)
class TrackletLabels:
    """The tracklet boxes present at one raw frame (``M`` of them).

    Parameters
    ----------
    boxes : ndarray of shape (M, 7), float32
        Lidar-frame centre boxes.
    names : tuple of str
    meta : ObjectMeta
        Occlusion mapped to KITTI's 0..3 (unset -> 3), truncation 0 (tracklets give a code, not a
        fraction: see ``truncation_code``), track_id = tracklet index.
    state, truncation_code : ndarray of shape (M,), int16
        The poses' codes as written.
    """

    boxes: np.ndarray
    names: tuple[str, ...]
    meta: ObjectMeta
    state: np.ndarray
    truncation_code: np.ndarray


def _frame_index(tracklets: Sequence[Tracklet]) -> dict[int, list[tuple[int, int]]]:
    index: dict[int, list[tuple[int, int]]] = {}
    for ti, t in enumerate(tracklets):
        for pi, frame in enumerate(t.frames.tolist()):
            index.setdefault(frame, []).append((ti, pi))
    return index


def _labels_from(tracklets: Sequence[Tracklet], entries: list[tuple[int, int]]) -> TrackletLabels:
    m = len(entries)
    boxes = np.zeros((m, 7), np.float32)
    occlusion = np.full(m, 3, np.int8)
    state = np.zeros(m, np.int16)
    trunc = np.zeros(m, np.int16)
    track_id = np.zeros(m, np.int32)
    for k, (ti, pi) in enumerate(entries):
        t = tracklets[ti]
        x, y, z = t.translation[pi]
        boxes[k] = [x, y, z + t.h / 2, t.l, t.w, t.h, wrap_angle(t.rotation[pi, 2])]
        occ = int(t.occlusion[pi])
        occlusion[k] = occ if occ in (0, 1, 2) else 3
        state[k], trunc[k], track_id[k] = t.state[pi], t.truncation[pi], t.track_id
    meta = ObjectMeta.empty(m)
    meta = ObjectMeta(truncation=meta.truncation, occlusion=occlusion, alpha_rad=meta.alpha_rad,
                      bbox_2d=meta.bbox_2d, score=meta.score, track_id=track_id)
    names = tuple(tracklets[ti].object_type for ti, _ in entries)
    return TrackletLabels(boxes, names, meta, state, trunc)


def tracklet_labels_at(tracklets: Sequence[Tracklet], frame: int) -> TrackletLabels:
    """The boxes of every tracklet that has a pose at raw frame ``frame``, in tracklet order."""
    entries = [
        (ti, frame - t.first_frame)
        for ti, t in enumerate(tracklets)
        if t.first_frame <= frame < t.first_frame + len(t)
    ]
    return _labels_from(tracklets, entries)


# ----------------------------------------------------------------------------- object <-> raw


@dataclass(frozen=True)
class RawFrameRef:
    """Where one KITTI object training frame comes from in the raw data.

    Parameters
    ----------
    object_id : str
        The object frame id (``000045``).
    date : str
        ``2011_09_26``.
    drive : str
        The drive folder name, ``2011_09_26_drive_0001_sync``.
    frame : int
        The raw frame number within the drive.
    """

    object_id: str
    date: str
    drive: str
    frame: int

    @property
    def drive_number(self) -> str:
        """The four-digit drive number (``0001``)."""
        return _DRIVE_RE.fullmatch(self.drive).group(2)


_DRIVE_RE = re.compile(r"(\d{4}_\d{2}_\d{2})_drive_(\d{4})_sync")


def read_object_raw_mapping(devkit_dir: str | PathLike) -> list[RawFrameRef]:
    """Read the object devkit's ``train_mapping.txt`` and ``train_rand.txt``.

    Parameters
    ----------
    devkit_dir : str or PathLike
        The folder holding both files (the devkit's ``mapping/``).

    Returns
    -------
    list of RawFrameRef
        Entry ``i`` is object training frame ``i``: raw line ``train_mapping[train_rand[i] - 1]``.
    """
    devkit_dir = Path(devkit_dir)
    mapping_path = devkit_dir / "train_mapping.txt"
    rand_path = devkit_dir / "train_rand.txt"
    rows = []
    for lineno, line in enumerate(mapping_path.read_text().splitlines(), start=1):
        words = line.split()
        if not words:
            continue
        if len(words) != 3 or not _DRIVE_RE.fullmatch(words[1]) or not words[2].isdigit():
            raise DataFormatError(
                f"expected 'date drive frame', got {line.strip()!r}", path=mapping_path, line=lineno
            )
        if not words[1].startswith(words[0]):
            raise DataFormatError(
                f"drive {words[1]} is not of date {words[0]}", path=mapping_path, line=lineno
            )
        rows.append((words[0], words[1], int(words[2])))
    text = rand_path.read_text()
    try:
        rand = [int(v) for v in text.replace("\n", ",").split(",") if v.strip()]
    except ValueError:
        raise DataFormatError("expected comma-separated integers", path=rand_path) from None
    if sorted(rand) != list(range(1, len(rows) + 1)):
        raise DataFormatError(
            f"expected a permutation of 1..{len(rows)} (the lines of {mapping_path.name}), "
            f"got {len(rand)} values in [{min(rand, default=0)}, {max(rand, default=0)}]",
            path=rand_path,
        )
    return [RawFrameRef(f"{i:06d}", *rows[r - 1]) for i, r in enumerate(rand)]


# ----------------------------------------------------------------------------- drives


def parse_timestamp(text: str) -> float:
    """``2011-09-26 13:02:25.964389445`` -> seconds since the Unix epoch (read as UTC)."""
    stamp, _, fraction = text.strip().partition(".")
    seconds = calendar.timegm(time.strptime(stamp, "%Y-%m-%d %H:%M:%S"))
    if fraction and not fraction.isdigit():
        raise ValueError(f"bad fraction of a second {fraction!r}")
    return seconds + (float("0." + fraction) if fraction else 0.0)


def read_timestamps(path: str | PathLike) -> np.ndarray:
    """Read a raw ``timestamps.txt``: one ``YYYY-MM-DD HH:MM:SS.fffffffff`` per line.

    Returns
    -------
    ndarray of shape (F,), float64
        Seconds since the Unix epoch.
    """
    path = Path(path)
    out = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            out.append(parse_timestamp(line))
        except ValueError:
            raise DataFormatError(
                f"expected 'YYYY-MM-DD HH:MM:SS.fraction', got {line.strip()!r}",
                path=path, line=lineno,
            ) from None
    return np.array(out, np.float64)


def drive_folder_name(date: str, drive: str | int) -> str:
    """``("2011_09_26", "0001")`` -> ``2011_09_26_drive_0001_sync`` (full names pass through)."""
    drive = str(drive)
    if _DRIVE_RE.fullmatch(drive):
        return drive
    if not drive.isdigit():
        raise ValueError(f"expected a drive number like '0001', got {drive!r}")
    return f"{date}_drive_{int(drive):04d}_sync"


class KittiRawDrive(FrameFolder):
    """The frames of one KITTI raw drive, full 360 degree sweeps labelled from the tracklets.

    Parameters
    ----------
    root : str or PathLike
        The folder holding the date folders (``<root>/2011_09_26/...``).
    date : str
        ``2011_09_26``.
    drive : str or int
        ``"0001"``, ``1`` or the folder name ``2011_09_26_drive_0001_sync``.
    drop_nonfinite : bool
        Passed to :func:`~gadet.datasets.kitti.object.read_velodyne`.

    ``drive[i]`` (position ``i`` in :attr:`frame_ids`, or the 10-digit frame id) is a
    ``Frame(source="kitti-raw", drive="2011_09_26_drive_0001_sync", frame_id="0000000021",
    fov="360")`` with the timestamp in seconds, the date's calib, the tracklet boxes at that frame
    (``extras["tracklet_state"]``, ``extras["tracklet_truncation"]`` hold their pose codes) and the
    per-point labels of ``labels/<frame>.label`` where that file exists, and
    ``extras["image_path"]`` (a :class:`~pathlib.Path` to ``image_02/data/<frame>.png``) where
    that image exists. A drive without ``tracklet_labels.xml`` gives frames with no boxes.

    Reading a frame refuses an empty scan (0 bytes) at which tracklets have boxes, naming the
    scan; an empty scan without boxes is a valid empty frame, ``(0, 4)`` points.
    """

    frames_noun = "drive"

    @property
    def frames_dir(self) -> Path:
        """The drive's folder, which the errors name."""
        return self.drive_dir

    def __init__(
        self, root: str | PathLike, date: str, drive: str | int, *, drop_nonfinite: bool = False
    ) -> None:
        self.root = Path(root)
        self.date = date
        self.drive = drive_folder_name(date, drive)
        self.date_dir = self.root / date
        self.drive_dir = self.date_dir / self.drive
        velo = self.drive_dir / "velodyne_points"
        if not (velo / "data").is_dir():
            raise DataFormatError("expected a KITTI raw drive with velodyne_points/data/",
                                  path=self.drive_dir)
        self.drop_nonfinite = drop_nonfinite
        self._set_frame_ids(sorted(p.stem for p in (velo / "data").glob("*.bin")))
        bad = [f for f in self.frame_ids if not f.isdigit()]
        if bad:
            raise DataFormatError(
                f"expected numeric frame names, got {bad[0]!r}", path=velo / "data"
            )
        stamps_path = velo / "timestamps.txt"
        if not stamps_path.is_file():
            raise DataFormatError("timestamps file missing", path=stamps_path)
        self.timestamps_s = read_timestamps(stamps_path)
        last = max((int(f) for f in self.frame_ids), default=-1)
        if last >= len(self.timestamps_s):
            raise DataFormatError(
                f"{len(self.timestamps_s)} timestamps, but frames run to {last}", path=stamps_path
            )
        self.calib: KittiCalib = read_raw_calib(self.date_dir)
        xml = self.drive_dir / "tracklet_labels.xml"
        self.tracklets: list[Tracklet] = read_tracklets(xml) if xml.is_file() else []
        self._by_frame = _frame_index(self.tracklets)

    def labels_at(self, frame: int) -> TrackletLabels:
        """The tracklet boxes at raw frame number ``frame``."""
        return _labels_from(self.tracklets, self._by_frame.get(int(frame), []))

    def __getitem__(self, key: int | str) -> Frame:
        fid = self._frame_id(key)
        number = int(fid)
        velo_path = self.drive_dir / "velodyne_points" / "data" / f"{fid}.bin"
        points = read_velodyne(velo_path, drop_nonfinite=self.drop_nonfinite)
        point_labels = None
        label_path = self.drive_dir / "labels" / f"{fid}.label"
        if label_path.is_file():
            point_labels = read_labels(label_path)
            if len(point_labels) != len(points):
                raise DataFormatError(
                    f"{len(point_labels)} point labels for {len(points)} points", path=label_path
                )
        labels = self.labels_at(number)
        if len(labels.boxes) and velo_path.stat().st_size == 0:
            raise DataFormatError(
                f"empty scan (0 bytes), but {self.drive_dir / 'tracklet_labels.xml'} has "
                f"{len(labels.boxes)} boxes at frame {number}",
                path=velo_path,
            )
        extras = {"tracklet_state": labels.state, "tracklet_truncation": labels.truncation_code}
        image = self.drive_dir / "image_02" / "data" / f"{fid}.png"
        if image.is_file():
            extras["image_path"] = image
        return Frame(
            points=points,
            boxes=labels.boxes,
            names=labels.names,
            meta=labels.meta,
            source="kitti-raw",
            drive=self.drive,
            frame_id=fid,
            timestamp_s=float(self.timestamps_s[number]),
            fov="360",
            calib=self.calib,
            point_labels=point_labels,
            extras=extras,
        )


__all__ = [
    "KittiRawDrive",
    "RawFrameRef",
    "Tracklet",
    "TrackletLabels",
    "drive_folder_name",
    "parse_timestamp",
    "read_object_raw_mapping",
    "read_timestamps",
    "read_tracklets",
    "tracklet_labels_at",
]
