"""The coarse ground's slope limit: the surface reaches the ground past the coarse window."""

from __future__ import annotations

import numpy as np
import pytest

from gadet.geometry.coarse_ground import (
    DEFAULT_COARSE_SLOPE,
    DEFAULT_COARSE_WINDOW_M,
    coarse_setting,
    slope_limit,
    slope_steps,
)
from gadet.geometry.grid import BevGrid
from gadet.geometry.ground import _estimate, estimate_ground_surface, segment_ground

E = np.int16(np.iinfo(np.int16).max)  # an empty block
GRID = BevGrid(x_min_m=0.0, x_max_m=20.0, y_min_m=-10.0, y_max_m=10.0)
GROUND_Z = -1.7


def _chamfer_brute_force(codes: np.ndarray, step: int, diagonal: int) -> np.ndarray:
    """min over every block of its code plus the 3 x 3 chamfer cost to it, block by block."""
    b_x, b_y = codes.shape
    out = np.full(codes.shape, np.iinfo(np.int64).max, np.int64)
    for i in range(b_x):
        for j in range(b_y):
            for k in range(b_x):
                for m in range(b_y):
                    if codes[k, m] == E:
                        continue
                    lo, hi = sorted((abs(i - k), abs(j - m)))
                    out[i, j] = min(out[i, j], int(codes[k, m]) + diagonal * lo + step * (hi - lo))
    return np.minimum(out, int(E)).astype(np.int16)


def test_slope_limit_by_hand():
    # one block at 0 in a 3 x 4 grid: 10 per straight block, 14 per diagonal one
    codes = np.full((3, 4), E, np.int16)
    codes[1, 0] = 0
    np.testing.assert_array_equal(slope_limit(codes, 10, 14),
                                  [[10, 14, 24, 34], [0, 10, 20, 30], [10, 14, 24, 34]])
    # a block that is already lower than the cone keeps its code
    codes[1, 3] = 5
    np.testing.assert_array_equal(slope_limit(codes, 10, 14)[1], [0, 10, 15, 5])


def test_slope_limit_is_the_cheapest_path_and_never_raises():
    rng = np.random.default_rng(3)
    for shape in ((1, 1), (1, 7), (6, 1), (5, 8), (9, 6)):
        codes = rng.integers(0, 3000, shape).astype(np.int16)
        codes[rng.random(shape) < 0.6] = E
        out = slope_limit(codes, 300, 424)
        np.testing.assert_array_equal(out, _chamfer_brute_force(codes, 300, 424))
        assert (out <= codes).all()
    assert (slope_limit(np.full((4, 5), E), 300, 424) == E).all()  # nothing to start from


def test_slope_steps_in_height_codes():
    # 0.15 rise per metre over a 0.4 m block at 0.2 mm codes: 0.06 m = 300 codes, 424 diagonal
    assert slope_steps(0.15, 0.4, 6.0 / 30000) == (300, 424)
    assert DEFAULT_COARSE_SLOPE == 0.15


def test_compiled_slope_limit_is_the_numpy_definition():
    pytest.importorskip("numba")
    from gadet.geometry._kernels import coarse_ground as kc

    rng = np.random.default_rng(4)
    for shape in ((1, 1), (1, 9), (7, 1), (2, 2), (37, 23)):
        codes = rng.integers(-2000, 30000, shape).astype(np.int16)
        codes[rng.random(shape) < 0.5] = E
        a = np.where(codes == E, np.int32(1 << 30), codes.astype(np.int32)).reshape(-1)
        kc.slope_limit(a, shape[0], shape[1], 300, 424)
        np.testing.assert_array_equal(np.minimum(a, int(E)).astype(np.int16).reshape(shape),
                                      slope_limit(codes, 300, 424))


def _ground(slope: float = 0.0) -> np.ndarray:
    """One point per cell centre of GRID on the plane z = GROUND_Z + slope * x."""
    xs = np.arange(GRID.x_min_m + 0.05, GRID.x_max_m, 0.1)
    ys = np.arange(GRID.y_min_m + 0.05, GRID.y_max_m, 0.1)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), (GROUND_Z + slope * x).ravel()], 1).astype(np.float32)


def _wide_roof(half_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The ground with a square roof 1.7 m above it, of half-width ``half_m``, at (10, 0)."""
    p = _ground()
    roof = (np.abs(p[:, 0] - 10.0) < half_m) & (np.abs(p[:, 1]) < half_m)
    p[roof, 2] = GROUND_Z + 1.7
    return p, roof


def test_the_slope_limit_reaches_the_ground_past_the_coarse_window():
    # a 6 m roof: at its centre the coarse window (+-1.8 m) sees only roof, so the coarse ground
    # alone leaves the surface on the roof; the slope-limited coarse ground starts from the
    # ground blocks 1.2 m nearer than the roof's edge (their window reaches past it) and rises
    # 0.15 per metre: the cap is about 0.3 + 0.15 * 1.2 m above the ground
    p, roof = _wide_roof(3.0)
    centre = np.array([[10.0, 0.0]])
    before = estimate_ground_surface(p, GRID, window_m=1.7, fill_pits=True, max_rise_m=0.3,
                                     coarse_slope=None)
    assert before.height_at(centre)[0] == pytest.approx(GROUND_Z + 1.7, abs=1e-3)
    surface, labels = segment_ground(p, GRID, window_m=1.7, fill_pits=True, max_rise_m=0.3)
    assert GROUND_Z + 0.3 < surface.height_at(centre)[0] < GROUND_Z + 0.6
    assert not labels[roof].any()
    assert labels[~roof].all()


@pytest.mark.parametrize("grade", [0.05, 0.10, 0.14])
def test_road_grades_below_the_slope_are_left_as_they_are(grade):
    # the synthetic hilly world's roads climb at up to 10 % (4 % banking across)
    p = _ground(slope=grade)
    a = estimate_ground_surface(p, GRID, window_m=1.7, fill_pits=True, max_rise_m=0.3,
                                coarse_slope=None)
    b = estimate_ground_surface(p, GRID, window_m=1.7, fill_pits=True, max_rise_m=0.3)
    np.testing.assert_array_equal(a.height, b.height)


def test_a_negative_slope_is_refused():
    with pytest.raises(ValueError, match="coarse_slope must be >= 0 and finite, got -0.1"):
        estimate_ground_surface(_ground(), GRID, max_rise_m=0.3, coarse_slope=-0.1)


@pytest.mark.parametrize("slope", [None, 0.05, 0.15])
def test_compiled_surface_with_the_slope_is_the_numpy_definition(slope):
    pytest.importorskip("numba")
    rng = np.random.default_rng(5)
    p, _ = _wide_roof(3.0)
    p[:, 2] += rng.normal(0, 0.02, len(p)).astype(np.float32)
    p = p[rng.random(len(p)) < 0.7]  # empty cells and blocks
    coarse = coarse_setting(0.3, DEFAULT_COARSE_WINDOW_M, 0.1, slope)
    for grid in (GRID, BevGrid(x_min_m=0.0, x_max_m=19.9, y_min_m=-10.0, y_max_m=9.7)):
        a = _estimate(p, grid, 1.7, tolerance_m=0.25, fill_pits=True, coarse=coarse,
                      compiled=False)
        b = _estimate(p, grid, 1.7, tolerance_m=0.25, fill_pits=True, coarse=coarse,
                      compiled=True)
        np.testing.assert_array_equal(a[0].height, b[0].height)
        np.testing.assert_array_equal(a[1], b[1])


def test_on_a_real_long_truck_the_slope_only_lowers_the_surface(shared_data):
    # kitti_object_extra 000016: a 16.8 m truck at 28 m, whose far half no window's ground
    # reaches; the slope-limited cap lowers the surface there and nowhere raises it
    from gadet.datasets.evaluation.ground import leak_mask
    from gadet.datasets.kitti.object import KittiObjectDataset

    frame = KittiObjectDataset(shared_data / "kitti_object_extra", crop_fov=False)["000016"]
    p = np.ascontiguousarray(frame.points[:, :3], np.float32)
    setting = {"window_m": 1.7, "fill_pits": True, "max_rise_m": 0.3}
    before, labels_before = segment_ground(p, coarse_slope=None, **setting)
    after, labels_after = segment_ground(p, **setting)
    valid = before.valid
    np.testing.assert_array_equal(after.valid, valid)
    assert (after.height[valid] <= before.height[valid]).all()
    assert (after.height[valid] < before.height[valid]).any()
    assert not (labels_after & ~labels_before).any()  # lower surface: no new ground points
    truck = frame.boxes[[frame.names.index("Truck")]]
    high = leak_mask(p, truck)
    assert (labels_after & high).sum() < (labels_before & high).sum()
