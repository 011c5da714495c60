"""The KITTI object dataset: velodyne scans, ground planes, image sizes, split files, the camera
field-of-view crop, and :class:`KittiObjectDataset`, which gives :class:`~gadet.datasets.Frame`.

Layout (one split folder, ``training`` or ``testing``)::

    <root>/training/velodyne/<id>.bin      float32 little-endian x y z intensity, N x 4
    <root>/training/label_2/<id>.txt       see gadet.datasets.kitti.labels
    <root>/training/calib/<id>.txt         see gadet.datasets.kitti.calib
    <root>/training/image_2/<id>.png       only its header is read (the image size)
    <root>/training/planes/<id>.txt        AVOD/3DOP ground plane, rectified camera frame
    <root>/ImageSets/{train,val}.txt       split files: one id per line

KITTI object labels cover only the camera's field of view, so frames come cropped to it
(``fov="camera"``), as AVOD does (docs/design.md, "Data flow"): a point is kept when it
projects with ``P2 · R0_rect · Tr_velo_to_cam`` to depth > 0 and pixel ``0 <= u < W``,
``0 <= v < H``. This reproduces the commonly distributed ``velodyne_reduced`` files exactly,
point order included.
"""

from __future__ import annotations

import os
import struct
import warnings
from collections.abc import Sequence
from os import PathLike
from pathlib import Path

import numpy as np

from gadet.datasets.errors import DataFormatError, FrameNotFoundError
from gadet.datasets.folder import FrameFolder
from gadet.datasets.frame import Frame, ObjectMeta
from gadet.datasets.kitti.calib import KittiCalib, read_calib
from gadet.datasets.kitti.convert import boxes_camera_to_lidar, project_to_image
from gadet.datasets.kitti.labels import (
    KittiObject,
    is_dontcare,
    objects_to_arrays,
    read_label,
)

POINT_BYTES = 16  # 4 x float32
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def read_velodyne(path: str | PathLike, *, drop_nonfinite: bool = False) -> np.ndarray:
    """Read a KITTI velodyne ``.bin`` scan.

    Parameters
    ----------
    path : str or PathLike
    drop_nonfinite : bool
        Drop points with a NaN or infinite value (with a warning that counts them) instead of
        raising.

    Returns
    -------
    ndarray of shape (N, 4), float32
        ``[x, y, z, intensity]`` in the lidar frame, metres; a view of the file's bytes (no copy)
        unless points were dropped.

    Raises
    ------
    DataFormatError
        When the file size is not a multiple of 16 bytes, or (without ``drop_nonfinite``) a value
        is NaN or infinite.
    """
    path = Path(path)
    size = os.stat(path).st_size
    if size % POINT_BYTES:
        raise DataFormatError(
            f"expected a multiple of {POINT_BYTES} bytes (float32 x y z intensity per point), "
            f"got {size} bytes",
            path=path,
        )
    points = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    # One reduction is cheaper than an element-wise mask; NaN or inf anywhere makes it non-finite.
    if not np.isfinite(np.add.reduce(points, axis=None)):
        finite = np.isfinite(points).all(axis=1)
        n_bad = int(np.count_nonzero(~finite))
        if n_bad:
            if not drop_nonfinite:
                first = int(np.flatnonzero(~finite)[0])
                raise DataFormatError(
                    f"expected finite coordinates, got NaN or inf in {n_bad} points "
                    f"(first: point {first}: {points[first].tolist()})",
                    path=path,
                )
            warnings.warn(f"{path}: dropped {n_bad} points with NaN or inf", stacklevel=2)
            points = points[finite]
    return points


def write_velodyne(path: str | PathLike, points: np.ndarray) -> None:
    """Write points as a KITTI velodyne ``.bin`` (float32 little-endian, N x 4).

    Parameters
    ----------
    path : str or PathLike
    points : ndarray of shape (N, 4)
        ``[x, y, z, intensity]``; cast to float32.
    """
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 4:
        raise ValueError(f"write_velodyne: expected (N, 4) points, got shape {p.shape}")
    np.ascontiguousarray(p, dtype="<f4").tofile(path)


def read_planes(path: str | PathLike) -> np.ndarray:
    """Read an AVOD/3DOP ``planes/<id>.txt`` ground plane.

    The file holds ``# Matrix``, ``WIDTH 4``, ``HEIGHT 1`` and then ``a b c d``: the plane
    ``a x + b y + c z + d = 0`` in the rectified camera frame (y down, so ``b`` is near -1).

    Returns
    -------
    ndarray of shape (4,), float64
        ``[a, b, c, d]`` as written.
    """
    path = Path(path)
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        words = line.split()
        if not words or words[0].startswith("#") or words[0] in ("WIDTH", "HEIGHT"):
            continue
        try:
            values = [float(w) for w in words]
        except ValueError:
            raise DataFormatError(
                f"expected 4 numbers a b c d, got {line.strip()!r}", path=path, line=lineno
            ) from None
        if len(values) != 4 or not np.isfinite(values).all():
            raise DataFormatError(
                f"expected 4 finite numbers a b c d, got {line.strip()!r}", path=path, line=lineno
            )
        rows.append(values)
    if len(rows) != 1:
        raise DataFormatError(f"expected one plane line, got {len(rows)}", path=path)
    return np.array(rows[0])


def plane_camera_to_lidar(plane_cam: np.ndarray, calib: KittiCalib) -> np.ndarray:
    """Express a rectified-camera-frame plane ``[a, b, c, d]`` in the lidar frame.

    Returns
    -------
    ndarray of shape (4,), float64
        ``[a, b, c, d]`` with ``a x + b y + c z + d = 0`` in the lidar frame, the normal scaled to
        unit length and pointing up (+z).
    """
    # A plane is a covector: it maps through the transpose of the point transform.
    plane = np.asarray(plane_cam, np.float64) @ calib.T_cam_lidar
    plane = plane / np.linalg.norm(plane[:3])
    return plane if plane[2] >= 0 else -plane


def read_image_size(png_path: str | PathLike) -> tuple[int, int]:
    """The ``(width, height)`` of a PNG image, read from its header without decoding it."""
    png_path = Path(png_path)
    with open(png_path, "rb") as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise DataFormatError("expected a PNG file (signature and IHDR chunk)", path=png_path)
    width, height = struct.unpack(">II", head[16:24])
    if width == 0 or height == 0:
        raise DataFormatError(f"PNG header gives an empty image {width} x {height}", path=png_path)
    return int(width), int(height)


def read_split(path: str | PathLike) -> list[str]:
    """Read a split file (``ImageSets/train.txt``): one frame id per line, blank lines skipped."""
    path = Path(path)
    ids = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        words = line.split()
        if not words:
            continue
        if len(words) != 1 or os.sep in words[0] or "/" in words[0]:
            raise DataFormatError(
                f"expected one frame id per line, got {line.strip()!r}", path=path, line=lineno
            )
        ids.append(words[0])
    return ids


def camera_fov_mask(
    points: np.ndarray, calib: KittiCalib, image_size: tuple[int, int]
) -> np.ndarray:
    """(N,) bool: the points that project into the left colour image, in front of the camera."""
    width, height = image_size
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"points: expected an (N, >=3) array, got shape {p.shape}")
    # A float32 pass first. Its rounding error, for points near the image (lateral and vertical
    # offsets below the depth), stays under 4e-4 * (1 + depth) units of u * depth and v * depth;
    # with a tolerance 50 times that, it proves most points in or out. The exact float64
    # projection of project_to_image decides the rest (near an edge, or barely in front), so the
    # mask is the same, bit for bit, as projecting every point (test_kitti_object.py checks it).
    m = np.asarray(calib.P2_from_lidar, np.float64).astype(np.float32)
    coef = np.zeros((p.shape[1], 3), np.float32)  # (C, 3): zero for intensity and beyond
    coef[:3] = m[[2, 0, 1], :3].T
    contiguous = p.dtype == np.float32 and p.flags.c_contiguous
    if contiguous and p.shape[1] > 3 and not np.isfinite(p[:, 3:]).all():
        contiguous = False  # a NaN intensity must not hide its point: 0 * NaN is NaN
    # (3, N), rows contiguous: depth, u * depth, v * depth
    q = coef.T @ p.T if contiguous else coef[:3].T @ p[:, :3].astype(np.float32).T
    q += m[[2, 0, 1], 3][:, None]
    depth, u_num, v_num = q
    abs_depth = np.abs(depth)
    with np.errstate(invalid="ignore"):
        maybe = depth > -0.01  # a pixel plus one unit around the image: a superset
        maybe &= u_num >= -abs_depth - 1
        maybe &= u_num <= (width + 1) * abs_depth + 1
        maybe &= v_num >= -abs_depth - 1
        maybe &= v_num <= (height + 1) * abs_depth + 1
        tol = 0.02 * (1 + abs_depth)
        sure = depth > 0.05  # inside by more than the tolerance: a subset
        sure &= u_num >= tol
        sure &= u_num <= width * depth - tol
        sure &= v_num >= tol
        sure &= v_num <= height * depth - tol
    idx = np.flatnonzero(maybe & ~sure)
    uv, depth_c = project_to_image(p[idx], calib)
    u, v = uv[:, 0], uv[:, 1]
    with np.errstate(invalid="ignore"):
        keep = (depth_c > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    sure[idx[keep]] = True
    return sure


def crop_to_camera_fov(
    points: np.ndarray, calib: KittiCalib, image_size: tuple[int, int]
) -> np.ndarray:
    """The points inside the camera's field of view, in their original order.

    Parameters
    ----------
    points : ndarray of shape (N, 4)
        Lidar-frame points.
    calib : KittiCalib
    image_size : (width, height)
        Of ``image_2/<id>.png``, pixels (:func:`read_image_size`).

    Returns
    -------
    ndarray of shape (N', 4)
        Same dtype; exactly KITTI's ``velodyne_reduced`` for the official frames.
    """
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 4:
        raise ValueError(f"crop_to_camera_fov: expected (N, 4) points, got shape {p.shape}")
    return p[camera_fov_mask(p, calib, image_size)]


def objects_to_meta(objects: Sequence[KittiObject]) -> ObjectMeta:
    """The :class:`ObjectMeta` of KITTI label objects (score nan where there is none)."""
    a = objects_to_arrays(list(objects))
    return ObjectMeta(
        truncation=a["truncated"].astype(np.float32),
        occlusion=a["occluded"].astype(np.int8),
        alpha_rad=a["alpha"].astype(np.float32),
        bbox_2d=a["bbox"].astype(np.float32),
        score=a["score"].astype(np.float32),
        track_id=np.full(len(objects), -1, np.int32),
    )


class KittiObjectDataset(FrameFolder):
    """Frames of one KITTI object split folder, in the lidar frame.

    Parameters
    ----------
    root : str or PathLike
        The folder holding ``velodyne/`` (and ``label_2/``, ``calib/``, ``image_2/``,
        ``planes/``), or its parent holding ``<split>/``.
    split : str, optional
        The split folder under ``root`` (``"training"`` or ``"testing"``); ``None`` (default)
        takes ``root`` itself when it holds ``velodyne/``, else ``root/training``.
    ids : path or sequence of str, optional
        A split file (``ImageSets/val.txt``) or the frame ids to use; default: every
        ``velodyne/*.bin``, sorted.
    crop_fov : bool
        Crop the points to the camera's field of view (default), as the labels cover only it.
    image_size : (width, height), optional
        Used for the crop where ``image_2/<id>.png`` is missing; default: read from the PNG.
    drop_nonfinite : bool
        Passed to :func:`read_velodyne`.

    Frames are ``Frame(source="kitti-object", drive="", frame_id="000045", fov="camera")`` with
    the boxes of every label row but ``DontCare`` converted to the lidar frame (names as
    written), KITTI's fields in ``meta`` (score nan for ground truth), the ``DontCare`` rows' image
    boxes in ``dontcare_2d`` (K, 4), the calib attached, and ``extras`` holding ``image_size``
    (W, H), ``image_path`` (a :class:`~pathlib.Path` to ``image_2/<id>.png``, where it exists)
    and, where a planes file exists, ``plane_cam`` (4,) and ``plane_lidar`` (4,). Every label
    row, DontCare included, is in ``extras["kitti_objects"]``.

    The frames listed are those with a scan, and, where ``label_2/`` exists, those with a label
    file (without ``ids``). Reading a frame (``dataset[i]``, not opening the dataset) refuses
    impossible input with a :class:`DataFormatError` that names the file (and line), so that a
    build can skip that one frame:

    - a label file for a frame without a scan;
    - a label box (DontCare aside) with a size <= 0 or a non-finite field (file and line);
    - an empty scan (0 bytes) whose label file lists objects (DontCare rows are not objects);
    - a missing calib file, a missing label file where ``label_2/`` exists, a scan whose size is
      not a multiple of 16 bytes or that holds NaN or inf.

    An empty scan whose label file lists no object (or that has no label file in a split without
    ``label_2/``) is a valid empty frame: ``(0, 4)`` points, ``(0, 7)`` boxes. A sweep can be
    empty (a covered sensor, a dropped packet) and every stage handles ``(0, 4)``.
    """

    frames_noun = "dataset"

    def __init__(
        self,
        root: str | PathLike,
        *,
        split: str | None = None,
        ids: str | PathLike | Sequence[str] | None = None,
        crop_fov: bool = True,
        image_size: tuple[int, int] | None = None,
        drop_nonfinite: bool = False,
    ) -> None:
        root = Path(root)
        if split is None:
            folder = root if (root / "velodyne").is_dir() else root / "training"
        else:
            folder = root / split
        if not (folder / "velodyne").is_dir():
            raise DataFormatError(
                "expected a KITTI object split folder with velodyne/", path=folder
            )
        self.folder = folder
        self.crop_fov = crop_fov
        self.image_size = image_size
        self.drop_nonfinite = drop_nonfinite
        self.has_labels = (folder / "label_2").is_dir()
        if ids is None:
            stems = {p.stem for p in (folder / "velodyne").glob("*.bin")}
            if self.has_labels:  # a label without its scan is listed, to be refused when read
                stems |= {p.stem for p in (folder / "label_2").glob("*.txt")}
            frame_ids = sorted(stems)
        elif isinstance(ids, (str, PathLike)):
            frame_ids = read_split(ids)
        else:
            frame_ids = [str(i) for i in ids]
        self._set_frame_ids(frame_ids)

    def path(self, kind: str, frame_id: str) -> Path:
        """The file of ``kind`` (velodyne, label_2, calib, image_2, planes) for ``frame_id``."""
        ext = {"velodyne": ".bin", "image_2": ".png"}.get(kind, ".txt")
        return self.folder / kind / f"{frame_id}{ext}"

    def read_objects(self, key: int | str) -> list[KittiObject]:
        """The label rows of a frame, DontCare included (empty where the split has no
        ``label_2/``); boxes with a size <= 0 are refused (DontCare aside)."""
        fid = self._frame_id(key)
        if not self.has_labels:
            return []
        path = self.path("label_2", fid)
        if not path.is_file():
            raise DataFormatError("label file missing (label_2/ exists)", path=path)
        return read_label(path, check_sizes=True)

    def read_calib(self, key: int | str) -> KittiCalib:
        """The calibration of a frame."""
        path = self.path("calib", self._frame_id(key))
        if not path.is_file():
            raise DataFormatError("calib file missing", path=path)
        return read_calib(path)

    def __getitem__(self, key: int | str) -> Frame:
        fid = self._frame_id(key)
        velo_path = self.path("velodyne", fid)
        label_path = self.path("label_2", fid)
        if not velo_path.is_file():
            if self.has_labels and label_path.is_file():
                raise DataFormatError(
                    f"label file for a frame without a scan ({velo_path} is missing)",
                    path=label_path,
                )
            raise FrameNotFoundError("velodyne scan missing", path=velo_path)
        points = read_velodyne(velo_path, drop_nonfinite=self.drop_nonfinite)
        calib = self.read_calib(fid)
        rows = self.read_objects(fid)
        objects = [o for o in rows if not is_dontcare(o.type)]
        dontcare = [o.bbox for o in rows if is_dontcare(o.type)]
        if objects and os.stat(velo_path).st_size == 0:
            raise DataFormatError(
                f"empty scan (0 bytes), but {label_path} lists {len(objects)} objects",
                path=velo_path,
            )
        png = self.path("image_2", fid)
        has_image = png.is_file()
        image_size = read_image_size(png) if has_image else self.image_size
        if self.crop_fov:
            if image_size is None:
                raise DataFormatError(
                    "image missing: cannot crop to the camera's field of view; pass "
                    "image_size=(1242, 375) or crop_fov=False",
                    path=png,
                )
            points = crop_to_camera_fov(points, calib, image_size)
        extras: dict = {"image_size": image_size, "kitti_objects": rows}
        if has_image:
            extras["image_path"] = png
        planes = self.path("planes", fid)
        if planes.is_file():
            plane_cam = read_planes(planes)
            extras["plane_cam"] = plane_cam
            extras["plane_lidar"] = plane_camera_to_lidar(plane_cam, calib)
        return Frame(
            points=points,
            boxes=boxes_camera_to_lidar(objects, calib),
            names=tuple(o.type for o in objects),
            meta=objects_to_meta(objects),
            source="kitti-object",
            drive="",
            frame_id=fid,
            fov="camera",  # the labels cover only the camera view, cropped or not
            calib=calib,
            extras=extras,
            dontcare_2d=np.array(dontcare, np.float32).reshape(-1, 4),
        )


__all__ = [
    "KittiObjectDataset",
    "camera_fov_mask",
    "crop_to_camera_fov",
    "objects_to_meta",
    "plane_camera_to_lidar",
    "read_image_size",
    "read_planes",
    "read_split",
    "read_velodyne",
    "write_velodyne",
]
