"""Fixtures shared by the whole suite: where the repo and the real sample data lie."""

from __future__ import annotations

import tarfile
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = (REPO_ROOT.parent / "shared" / "data").resolve()
KITTI_OBJECT = SHARED_DATA / "kitti_object"
KITTI_TRAINING = KITTI_OBJECT / "training"
KITTI_RAW = SHARED_DATA / "kitti_raw"
LABELS_CALIB_TARBALL = SHARED_DATA / "kitti_object_training_labels_calib.tar.gz"


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real sample data (read-only; see its README.md)."""
    if not SHARED_DATA.is_dir():
        pytest.fail(f"the shared sample data is missing: {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def kitti_training(shared_data) -> Path:
    """``kitti_object/training``: the 9 real frames with velodyne, velodyne_reduced, labels, ..."""
    return KITTI_TRAINING


@pytest.fixture(scope="session")
def kitti_raw(shared_data) -> Path:
    """``kitti_raw``: the tracklets of 2011_09_26_drive_0001 and the devkit mapping files."""
    return KITTI_RAW


@pytest.fixture(scope="session")
def kitti_labels_calib(tmp_path_factory, shared_data) -> Path:
    """The complete KITTI object training label_2 and calib (7,481 each), extracted once.

    Returns the ``training`` folder that holds ``label_2/`` and ``calib/``.
    """
    out = tmp_path_factory.mktemp("kitti_labels_calib")
    with tarfile.open(LABELS_CALIB_TARBALL) as tar:
        tar.extractall(out, filter="data")
    training = next(out.rglob("training"))
    return training


@pytest.fixture(params=["0", "1"], ids=["numpy", "numba"])
def numba_path(request, monkeypatch):
    """Runs a test on the numpy code (``GADET_NUMBA=0``) and on the compiled kernels (``1``,
    numba being installed by ``make test``); yields the flag."""
    from gadet.geometry import _jit

    if request.param == "1":
        pytest.importorskip("numba")
    monkeypatch.setenv("GADET_NUMBA", request.param)
    _jit.numba_enabled.cache_clear()
    yield request.param
    _jit.numba_enabled.cache_clear()
