"""KITTI calibration: the object dataset's ``calib/*.txt`` and the raw drives' ``calib_*.txt``.

An object calib file holds ``KEY: v1 v2 ...`` lines: ``P0`` to ``P3`` (3 x 4 projections of the
rectified cameras), ``R0_rect`` (3 x 3 rectifying rotation), ``Tr_velo_to_cam`` (3 x 4, lidar to
the unrectified camera 0) and usually ``Tr_imu_to_velo`` (3 x 4). Other keys (``FLaP``,
``TR_imu_to_velo`` written in another case, ...) are kept in :attr:`KittiCalib.extras` as written.
Files with and without the official trailing blank line are both accepted.

A raw drive's date folder holds the same transforms split over three files:
``calib_velo_to_cam.txt`` (``R``, ``T``), ``calib_cam_to_cam.txt`` (``R_rect_00``,
``P_rect_00`` ... ``P_rect_03`` and the unrectified intrinsics) and ``calib_imu_to_velo.txt``
(``R``, ``T``). :func:`read_raw_calib` assembles them into the same :class:`KittiCalib`, exactly as
the object dataset's calib files were made from them.

The transform that takes lidar points to the rectified camera frame is
``T_cam_lidar = R0_rect · Tr_velo_to_cam`` (both padded to 4 x 4).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

from gadet.datasets.errors import DataFormatError

_SHAPES = {
    "P0": (3, 4), "P1": (3, 4), "P2": (3, 4), "P3": (3, 4),
    "R0_rect": (3, 3), "Tr_velo_to_cam": (3, 4), "Tr_imu_to_velo": (3, 4),
}
_REQUIRED = ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam")
# The KITTI tracking benchmark writes the same matrices under shorter names.
_ALIASES = {"R_rect": "R0_rect", "Tr_velo_cam": "Tr_velo_to_cam", "Tr_imu_velo": "Tr_imu_to_velo"}


def _to_4x4(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[: m.shape[0], : m.shape[1]] = m
    return out


@dataclass(frozen=True, eq=False)
class KittiCalib:
    """The calibration of one KITTI frame or drive (all float64).

    Parameters
    ----------
    P0, P1, P2, P3 : ndarray of shape (3, 4)
        Projection matrices of the rectified cameras (P2 = left colour camera), pixels.
    R0_rect : ndarray of shape (3, 3)
        Rectifying rotation of camera 0.
    Tr_velo_to_cam : ndarray of shape (3, 4)
        Rigid transform from the lidar to camera 0 (unrectified), metres.
    Tr_imu_to_velo : ndarray of shape (3, 4) or None
        Rigid transform from the IMU/GPS to the lidar, where the file has it.
    extras : dict of str to ndarray of shape (k,)
        Every other numeric key, flat, as written.
    """

    P0: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    P3: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray
    Tr_imu_to_velo: np.ndarray | None = None
    extras: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, shape in _SHAPES.items():
            value = getattr(self, name)
            if value is None and name == "Tr_imu_to_velo":
                continue
            arr = np.asarray(value, dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(f"KittiCalib.{name}: expected shape {shape}, got {arr.shape}")
            object.__setattr__(self, name, arr)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, KittiCalib):
            return NotImplemented
        for name in _SHAPES:
            a, b = getattr(self, name), getattr(other, name)
            if (a is None) != (b is None) or (a is not None and not np.array_equal(a, b)):
                return False
        return self.extras.keys() == other.extras.keys() and all(
            np.array_equal(self.extras[k], other.extras[k]) for k in self.extras
        )

    __hash__ = None

    @property
    def T_cam_lidar(self) -> np.ndarray:
        """(4, 4) lidar -> rectified camera: R0_rect · Tr_velo_to_cam."""
        return _to_4x4(self.R0_rect) @ _to_4x4(self.Tr_velo_to_cam)

    @property
    def T_lidar_cam(self) -> np.ndarray:
        """(4, 4) transform from the rectified camera frame to the lidar frame."""
        return np.linalg.inv(self.T_cam_lidar)

    @property
    def P2_from_lidar(self) -> np.ndarray:
        """(3, 4) lidar -> left colour image pixels: P2 · R0_rect · Tr_velo_to_cam."""
        return self.P2 @ self.T_cam_lidar

    def as_dict(self) -> dict[str, list]:
        """Every matrix as nested lists (``None`` kept), for JSON; extras under their own keys."""
        out = {k: None if getattr(self, k) is None else getattr(self, k).tolist() for k in _SHAPES}
        out.update({k: np.asarray(v).tolist() for k, v in self.extras.items()})
        return out

    @staticmethod
    def from_dict(values: dict) -> KittiCalib:
        """Inverse of :meth:`as_dict` (flat or nested lists both accepted)."""
        known = {}
        for k, shape in _SHAPES.items():
            v = values.get(k)
            known[k] = None if v is None else np.asarray(v, np.float64).reshape(shape)
        missing = [k for k in _REQUIRED if known[k] is None]
        if missing:
            raise ValueError(f"KittiCalib.from_dict: missing {missing}")
        extras = {
            k: np.asarray(v, np.float64).ravel() for k, v in values.items() if k not in _SHAPES
        }
        return KittiCalib(**known, extras=extras)


def _parse_key_values(
    text: str, *, source: str, numeric_only: bool = True
) -> dict[str, tuple[np.ndarray, int]]:
    """``KEY: numbers`` lines -> {key: (values, line)}; non-numeric lines raise or are skipped."""
    out: dict[str, tuple[np.ndarray, int]] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if not sep or not key or any(c.isspace() for c in key):
            raise DataFormatError(
                f"expected a 'KEY: values' line, got {line.strip()!r}", path=source, line=lineno
            )
        try:
            values = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError:
            if numeric_only:
                raise DataFormatError(
                    f"expected numbers after {key!r}, got {rest.strip()!r}",
                    path=source, line=lineno,
                ) from None
            continue  # raw calibs hold a calib_time: date string
        if not np.isfinite(values).all():
            raise DataFormatError(
                f"expected finite numbers after {key!r}, got {rest.strip()!r}",
                path=source, line=lineno,
            )
        if key in out:
            raise DataFormatError(f"key {key!r} appears twice", path=source, line=lineno)
        out[key] = (values, lineno)
    return out


def _matrix(entries, key: str, shape: tuple[int, int], *, source: str) -> np.ndarray:
    values, lineno = entries[key]
    if values.size != shape[0] * shape[1]:
        raise DataFormatError(
            f"expected {shape[0] * shape[1]} values for {key} ({shape[0]} x {shape[1]}), "
            f"got {values.size}",
            path=source, line=lineno,
        )
    return values.reshape(shape)


def parse_calib_text(text: str, *, source: str | PathLike = "<string>") -> KittiCalib:
    """Parse the text of a KITTI object ``calib`` file.

    Raises
    ------
    DataFormatError
        When a required key (``P0``..``P3``, ``R0_rect``, ``Tr_velo_to_cam``) is missing, a
        matrix has the wrong number of values, or a value is not a finite number.
    """
    source = str(source)
    entries = _parse_key_values(text, source=source)
    for alias, name in _ALIASES.items():
        if alias in entries and name not in entries:
            entries[name] = entries.pop(alias)
    missing = [k for k in _REQUIRED if k not in entries]
    if missing:
        raise DataFormatError(
            f"calib lacks {', '.join(missing)} (has {', '.join(entries) or 'nothing'})",
            path=source,
        )
    known = {
        k: _matrix(entries, k, shape, source=source)
        for k, shape in _SHAPES.items()
        if k in entries
    }
    extras = {k: v for k, (v, _) in entries.items() if k not in _SHAPES}
    return KittiCalib(**known, extras=extras)


def read_calib(path: str | PathLike) -> KittiCalib:
    """Read a KITTI object ``calib/<id>.txt`` file.

    Parameters
    ----------
    path : str or PathLike

    Returns
    -------
    KittiCalib
        With unknown numeric keys in ``extras``.
    """
    path = Path(path)
    return parse_calib_text(path.read_text(), source=path)


def _values_text(values: np.ndarray) -> str:
    return " ".join(repr(float(v)) for v in np.asarray(values, np.float64).ravel())


def write_calib(path: str | PathLike, calib: KittiCalib) -> None:
    """Write ``calib`` as a KITTI object calib file, with the official trailing blank line.

    Values are written as the shortest text that reads back to the same float, so
    :func:`read_calib` gives back an equal :class:`KittiCalib`.
    """
    if not isinstance(calib, KittiCalib):
        raise ValueError(f"write_calib: expected a KittiCalib, got {type(calib)}")
    lines = [
        f"{k}: {_values_text(getattr(calib, k))}"
        for k in _SHAPES
        if getattr(calib, k) is not None
    ]
    lines += [f"{k}: {_values_text(v)}" for k, v in calib.extras.items()]
    Path(path).write_text("\n".join(lines) + "\n\n")


# ----------------------------------------------------------------------------- raw drives

RAW_CALIB_FILES = ("calib_velo_to_cam.txt", "calib_cam_to_cam.txt", "calib_imu_to_velo.txt")


def _rigid(entries, *, source: str) -> np.ndarray:
    for key in ("R", "T"):
        if key not in entries:
            raise DataFormatError(f"calib lacks {key} (has {', '.join(entries)})", path=source)
    rotation = _matrix(entries, "R", (3, 3), source=source)
    translation = _matrix(entries, "T", (3, 1), source=source)
    return np.hstack([rotation, translation])


def read_raw_calib(date_dir: str | PathLike) -> KittiCalib:
    """Read the calibration of a KITTI raw date folder (``<root>/2011_09_26``).

    ``Tr_velo_to_cam`` comes from ``calib_velo_to_cam.txt`` (R, T), ``R0_rect`` and ``P0``..``P3``
    from ``calib_cam_to_cam.txt`` (``R_rect_00``, ``P_rect_00``..``P_rect_03``) and
    ``Tr_imu_to_velo`` from ``calib_imu_to_velo.txt`` when that file exists. The remaining numeric
    keys of ``calib_cam_to_cam.txt`` (``K_00``, ``D_00``, ``S_rect_02``, ...) and
    ``calib_velo_to_cam.txt`` (``delta_f``, ``delta_c``) go to ``extras``; ``calib_time`` lines
    are skipped.
    """
    date_dir = Path(date_dir)
    velo_path = date_dir / "calib_velo_to_cam.txt"
    cam_path = date_dir / "calib_cam_to_cam.txt"
    imu_path = date_dir / "calib_imu_to_velo.txt"
    for p in (velo_path, cam_path):
        if not p.is_file():
            raise DataFormatError("KITTI raw calib file not found", path=p)
    velo = _parse_key_values(velo_path.read_text(), source=str(velo_path), numeric_only=False)
    cam = _parse_key_values(cam_path.read_text(), source=str(cam_path), numeric_only=False)
    needed = ["R_rect_00"] + [f"P_rect_0{i}" for i in range(4)]
    missing = [k for k in needed if k not in cam]
    if missing:
        raise DataFormatError(f"calib lacks {', '.join(missing)}", path=cam_path)
    extras = {k: v for k, (v, _) in cam.items() if k not in needed}
    extras.update({k: v for k, (v, _) in velo.items() if k not in ("R", "T")})
    tr_imu = None
    if imu_path.is_file():
        imu = _parse_key_values(imu_path.read_text(), source=str(imu_path), numeric_only=False)
        tr_imu = _rigid(imu, source=str(imu_path))
    return KittiCalib(
        **{f"P{i}": _matrix(cam, f"P_rect_0{i}", (3, 4), source=str(cam_path)) for i in range(4)},
        R0_rect=_matrix(cam, "R_rect_00", (3, 3), source=str(cam_path)),
        Tr_velo_to_cam=_rigid(velo, source=str(velo_path)),
        Tr_imu_to_velo=tr_imu,
        extras=extras,
    )


def write_raw_calib(
    date_dir: str | PathLike, calib: KittiCalib, *, calib_time: str = "01-Jan-2030 00:00:00"
) -> None:
    """Write ``calib`` as the three ``calib_*.txt`` files of a KITTI raw date folder.

    The inverse of :func:`read_raw_calib`: extras named like cam-to-cam keys (``K_00``,
    ``S_rect_02``, ...) go to ``calib_cam_to_cam.txt``, ``delta_f`` / ``delta_c`` to
    ``calib_velo_to_cam.txt``. ``calib_imu_to_velo.txt`` is written when ``Tr_imu_to_velo`` is set.
    """
    if not isinstance(calib, KittiCalib):
        raise ValueError(f"write_raw_calib: expected a KittiCalib, got {type(calib)}")
    date_dir = Path(date_dir)
    date_dir.mkdir(parents=True, exist_ok=True)
    velo_extras = {k: v for k, v in calib.extras.items() if k in ("delta_f", "delta_c")}
    cam_extras = {k: v for k, v in calib.extras.items() if k not in velo_extras}

    def rigid_lines(m: np.ndarray) -> list[str]:
        return [f"R: {_values_text(m[:, :3])}", f"T: {_values_text(m[:, 3])}"]

    head = [f"calib_time: {calib_time}"]
    velo = head + rigid_lines(calib.Tr_velo_to_cam)
    velo += [f"{k}: {_values_text(v)}" for k, v in velo_extras.items()]
    (date_dir / "calib_velo_to_cam.txt").write_text("\n".join(velo) + "\n")
    cam = head + [f"{k}: {_values_text(v)}" for k, v in cam_extras.items()]
    cam.append(f"R_rect_00: {_values_text(calib.R0_rect)}")
    cam += [f"P_rect_0{i}: {_values_text(getattr(calib, f'P{i}'))}" for i in range(4)]
    (date_dir / "calib_cam_to_cam.txt").write_text("\n".join(cam) + "\n")
    if calib.Tr_imu_to_velo is not None:
        imu = head + rigid_lines(calib.Tr_imu_to_velo)
        (date_dir / "calib_imu_to_velo.txt").write_text("\n".join(imu) + "\n")


__all__ = [
    "KittiCalib",
    "parse_calib_text",
    "read_calib",
    "read_raw_calib",
    "write_calib",
    "write_raw_calib",
]
