"""Poses from a raw drive's ``oxts/data/<frame>.txt`` (KITTI raw devkit, ``convertOxtsToPose``).

Each oxts line starts ``lat lon alt roll pitch yaw`` (degrees, metres, radians). The IMU pose is a
Mercator projection scaled at the first frame's latitude, rotation ``Rz(yaw) Ry(pitch) Rx(roll)``,
expressed relative to the first frame; the lidar pose is ``T_world_imu @ inv(Tr_imu_to_velo)``.
Only the MCAP ``/tf`` topic uses it (the readers give no poses).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gadet.datasets.errors import DataFormatError

EARTH_RADIUS_M = 6378137.0


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    r = np.eye(3)
    r[i, i] = r[j, j] = c
    r[i, j], r[j, i] = (-s, s) if axis != 1 else (s, -s)
    return r


def read_oxts_poses(
    drive_dir: str | Path, *, T_velo_imu: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """``{frame_id: T_world_lidar (4, 4) float64}`` for every ``oxts/data/*.txt`` of a drive.

    Parameters
    ----------
    drive_dir : path-like
        ``<date>/<date>_drive_<nnnn>_sync``; an empty dict when it has no ``oxts/data``.
    T_velo_imu : ndarray of shape (3, 4) or (4, 4), optional
        ``Tr_imu_to_velo`` from the drive's calib; without it the IMU pose is used as is.
    """
    files = sorted((Path(drive_dir) / "oxts" / "data").glob("*.txt"))
    if not files:
        return {}
    t_imu_velo = np.eye(4)
    if T_velo_imu is not None:
        t = np.eye(4)
        t[:3, :] = np.asarray(T_velo_imu, np.float64)[:3, :]
        t_imu_velo = np.linalg.inv(t)
    poses, scale, origin = {}, None, None
    for path in files:
        words = path.read_text().split()
        try:
            lat, lon, alt, roll, pitch, yaw = (float(w) for w in words[:6])
        except ValueError as err:
            raise DataFormatError(
                f"expected >= 6 numbers per oxts line: {err}", path=path, line=1
            ) from err
        if scale is None:
            scale = math.cos(math.radians(lat))
        pose = np.eye(4)
        pose[:3, :3] = _rot(2, yaw) @ _rot(1, pitch) @ _rot(0, roll)
        pose[:3, 3] = (
            scale * math.radians(lon) * EARTH_RADIUS_M,
            scale * EARTH_RADIUS_M * math.log(math.tan(math.radians(90.0 + lat) / 2)),
            alt,
        )
        if origin is None:
            origin = np.linalg.inv(pose)
        poses[path.stem] = origin @ pose @ t_imu_velo
    return poses
