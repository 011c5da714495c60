"""KITTI calib reading and writing (object files and raw date folders)."""

from __future__ import annotations

import numpy as np
import pytest

from gadet.datasets.errors import DataFormatError
from gadet.datasets.kitti.calib import (
    KittiCalib,
    parse_calib_text,
    read_calib,
    read_raw_calib,
    write_calib,
    write_raw_calib,
)


def test_values_by_hand_and_transforms(kitti_training):
    calib = read_calib(kitti_training / "calib" / "000000.txt")
    assert calib.P2[0, 0] == 707.0493 and calib.P2[0, 3] == 45.75831
    assert calib.R0_rect.shape == (3, 3) and calib.Tr_velo_to_cam.shape == (3, 4)
    assert calib.Tr_velo_to_cam[0, 3] == -0.02457729
    assert calib.Tr_imu_to_velo[0, 3] == -0.8086759
    assert calib.extras == {}
    np.testing.assert_allclose(calib.T_cam_lidar @ calib.T_lidar_cam, np.eye(4), atol=1e-12)
    expected = np.eye(4)
    expected[:3, :3] = calib.R0_rect
    tr = np.vstack([calib.Tr_velo_to_cam, [0, 0, 0, 1]])
    np.testing.assert_array_equal(calib.T_cam_lidar, expected @ tr)
    # The lidar's forward axis (x) is the camera's depth axis (z), nearly.
    forward_cam = calib.T_cam_lidar[:3, :3] @ [1.0, 0, 0]
    assert forward_cam[2] > 0.999


def test_with_and_without_trailing_blank_line(tmp_path, kitti_training):
    path0 = kitti_training / "calib" / "000000.txt"
    assert path0.stat().st_size == 1615 and not path0.read_text().endswith("\n\n")
    path1 = kitti_training / "calib" / "000001.txt"
    assert path1.read_text().endswith("\n\n")
    stripped = tmp_path / "stripped.txt"
    stripped.write_text(path1.read_text().rstrip("\n") + "\n")
    assert read_calib(stripped) == read_calib(path1)
    padded = tmp_path / "padded.txt"
    padded.write_text(path0.read_text() + "\n")
    assert read_calib(padded) == read_calib(path0)


def test_round_trip_exact(tmp_path, kitti_training):
    for i in range(9):
        calib = read_calib(kitti_training / "calib" / f"{i:06d}.txt")
        write_calib(tmp_path / "c.txt", calib)
        assert (tmp_path / "c.txt").read_text().endswith("\n\n")
        assert read_calib(tmp_path / "c.txt") == calib
    rng = np.random.default_rng(0)
    noisy = KittiCalib(**{k: rng.normal(size=(3, 4)) for k in ("P0", "P1", "P2", "P3")},
                       R0_rect=rng.normal(size=(3, 3)), Tr_velo_to_cam=rng.normal(size=(3, 4)),
                       extras={"FLaP": rng.normal(size=6)})
    write_calib(tmp_path / "n.txt", noisy)
    assert read_calib(tmp_path / "n.txt") == noisy


def test_all_7481_calibs_parse(kitti_labels_calib):
    files = sorted((kitti_labels_calib / "calib").glob("*.txt"))
    assert len(files) == 7481
    calibs = [read_calib(f) for f in files]
    assert all(c.Tr_imu_to_velo is not None and not c.extras for c in calibs)
    # R0_rect is a rotation in every file.
    r = np.stack([c.R0_rect for c in calibs])
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-5)


def test_odd_identity_calibs_keep_extra_keys(shared_data):
    calib = read_calib(shared_data / "odd" / "simulated_kitti_format" / "calib" / "004100.txt")
    np.testing.assert_array_equal(calib.P2, np.eye(3, 4))
    axes = [[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0]]
    np.testing.assert_array_equal(calib.Tr_velo_to_cam, axes)
    assert calib.Tr_imu_to_velo is None  # written as TR_imu_to_velo: kept as written
    assert set(calib.extras) == {"TR_imu_to_velo", "FLaP"}
    np.testing.assert_array_equal(calib.extras["FLaP"], [-64.0, 7.0, 2.740000009536743, 0, 0, 0])
    argo = read_calib(shared_data / "odd" / "argoverse_in_kitti_format" / "calib" / "000000.txt")
    assert argo.P2[0, 0] == 973.508500621594 and not argo.P0.any()


def test_missing_tr_velo_to_cam_names_the_file(tmp_path, kitti_training):
    text = (kitti_training / "calib" / "000001.txt").read_text()
    path = tmp_path / "no_tr.txt"
    path.write_text("\n".join(l for l in text.splitlines() if not l.startswith("Tr_velo_to_cam")))
    with pytest.raises(DataFormatError, match=r"no_tr\.txt: calib lacks Tr_velo_to_cam"):
        read_calib(path)


def test_wrong_value_count_and_garbage_name_the_line(kitti_training):
    lines = (kitti_training / "calib" / "000001.txt").read_text().splitlines()
    lines[2] = "P2: 1 2 3"
    with pytest.raises(DataFormatError, match=r"<m>:3: expected 12 values for P2"):
        parse_calib_text("\n".join(lines), source="<m>")
    with pytest.raises(DataFormatError, match=r"<m>:2: expected numbers after 'P1'"):
        parse_calib_text("P0: " + "0 " * 12 + "\nP1: a b", source="<m>")
    with pytest.raises(DataFormatError, match=r"<m>:1: expected a 'KEY: values' line"):
        parse_calib_text("just words", source="<m>")


def test_raw_calib_round_trip_and_matches_the_object_layout(tmp_path, kitti_training):
    calib = read_calib(kitti_training / "calib" / "000000.txt")
    extras = {"K_00": np.arange(9.0), "delta_f": np.zeros(2)}
    calib = KittiCalib(calib.P0, calib.P1, calib.P2, calib.P3, calib.R0_rect,
                       calib.Tr_velo_to_cam, calib.Tr_imu_to_velo, extras=extras)
    write_raw_calib(tmp_path / "2011_09_26", calib)
    names = sorted(p.name for p in (tmp_path / "2011_09_26").iterdir())
    assert names == ["calib_cam_to_cam.txt", "calib_imu_to_velo.txt", "calib_velo_to_cam.txt"]
    assert read_raw_calib(tmp_path / "2011_09_26") == calib
    velo = (tmp_path / "2011_09_26" / "calib_velo_to_cam.txt").read_text()
    assert velo.startswith("calib_time:") and "\nR: " in velo and "\nT: " in velo


def test_raw_calib_missing_file_or_key(tmp_path):
    with pytest.raises(DataFormatError, match="calib_velo_to_cam.txt: KITTI raw calib file not"):
        read_raw_calib(tmp_path)
    (tmp_path / "calib_velo_to_cam.txt").write_text("R: 1 0 0 0 1 0 0 0 1\n")
    (tmp_path / "calib_cam_to_cam.txt").write_text("R_rect_00: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(DataFormatError, match="calib_cam_to_cam.txt: calib lacks P_rect_00"):
        read_raw_calib(tmp_path)
