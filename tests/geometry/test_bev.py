import numpy as np
import pytest

from gadet.geometry.bev import bev_features
from gadet.geometry.grid import BevGrid
from gadet.geometry.ground import estimate_ground_surface
from gadet.geometry.plane import PlaneGround

GRID = BevGrid(x_min_m=0, x_max_m=4, y_min_m=-2, y_max_m=2, z_min_m=-3, z_max_m=3, cell_size_m=0.1)


def test_hand_worked_cell():
    ground = PlaneGround.horizontal(-1.7)
    # one cell (x 1.0-1.1, y 0.0-0.1): heights 0.45 and 0.55 above ground -> slice 1 (0.3-0.8 m)
    # holds (0.55 - 0.3) / 0.5 = 0.5; 2.2 m -> slice 4 holds (2.2 - 1.8) / 0.5 = 0.8
    pts = np.array(
        [
            [1.05, 0.05, -1.25, 0],
            [1.05, 0.05, -1.15, 0],
            [1.05, 0.05, 0.5, 0],
            [1.05, 0.05, 0.7, 0],  # 2.4 m above ground: above the slices, not counted
            [1.05, 0.05, -2.0, 0],  # 0.3 m below ground: not counted
        ],
        dtype=np.float32,
    )
    f = bev_features(pts, GRID, ground)
    assert f.shape == (6, 40, 40) and f.dtype == np.float32
    cell = f[:, 10, 20]
    np.testing.assert_allclose(cell[:5], [0, 0.5, 0, 0, 0.8], atol=1e-5)
    assert cell[5] == pytest.approx(np.log(4) / np.log(16))  # 3 points in the slice range
    assert np.count_nonzero(f) == 3  # nothing anywhere else


def test_density_saturates_at_15_points():
    pts = np.tile(np.array([[2.0, 1.0, -1.0, 0]], np.float32), (15, 1))
    f = bev_features(pts, GRID, PlaneGround.horizontal(-1.7))
    assert f[5].max() == pytest.approx(1.0)
    f = bev_features(pts[:7], GRID, PlaneGround.horizontal(-1.7))
    assert f[5].max() == pytest.approx(np.log(8) / np.log(16))


def test_heights_are_measured_from_the_ground():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform([0, -2], [4, 2], (3000, 2)), rng.uniform(-2, 1, 3000), np.zeros(3000)]
    pts = pts.astype(np.float32)
    a = bev_features(pts, GRID, PlaneGround.horizontal(-1.7))
    lifted = pts.copy()
    lifted[:, 2] += 0.5
    b = bev_features(lifted, GRID, PlaneGround.horizontal(-1.2))
    np.testing.assert_allclose(a, b, atol=1e-5)
    assert a.min() >= 0 and a.max() <= 1


def test_empty_and_outside_points():
    f = bev_features(np.zeros((0, 4), np.float32), GRID, PlaneGround.horizontal(-1.7))
    assert f.shape == (6, 40, 40) and not f.any()
    far = np.array([[10, 0, -1.0, 0], [1, 5, -1, 0]], np.float32)
    assert not bev_features(far, GRID, PlaneGround.horizontal(-1.7)).any()
    with pytest.raises(ValueError, match="n_slices"):
        bev_features(far, GRID, PlaneGround.horizontal(-1.7), n_slices=0)


def test_real_frame_with_the_surface(kitti_training):
    pts = np.fromfile(kitti_training / "velodyne/000001.bin", np.float32)
    pts = pts.reshape(-1, 4)
    grid = BevGrid()
    f = bev_features(pts, grid, estimate_ground_surface(pts, grid))
    assert f.shape == (6, 1000, 600)
    assert f.min() >= 0 and f.max() <= 1
    # the road lies in the lowest slice (-0.2 to 0.3 m above the surface): most occupied cells
    # of a street scene hold road points, and cars fill the slices above
    occupied = f[5] > 0
    assert (f[0][occupied] > 0).mean() > 0.7
    assert (f[2][occupied] > 0).mean() > 0.05


def _reference_bev(points, grid, ground, slice_min_m=-0.2, slice_max_m=2.3, n_slices=5):
    """The first bev_features, kept as the reference: a second binning in height_at,
    maximum.at in float64 fractions, the density from log1p over the whole grid."""
    from gadet.geometry.ground import point_cells

    p = np.asarray(points, np.float32)
    n_x, n_y = grid.shape
    n_cells = n_x * n_y
    out = np.zeros((n_slices + 1, n_x, n_y), dtype=np.float32)
    i, j, _, outside = point_cells(p, grid)
    inside = ~outside
    if not inside.any():
        return out
    p, i, j = p[inside], i[inside], j[inside]
    lin = i.astype(np.int64) * n_y + j
    h_ground = np.asarray(ground.height_at(p[:, :2]), dtype=np.float32)
    missing = np.isnan(h_ground)
    if missing.any():
        filled = np.asarray(ground.height_grid(grid), dtype=np.float32).reshape(-1)
        h_ground = np.where(missing, filled[lin], h_ground)
    thickness = (slice_max_m - slice_min_m) / n_slices
    rel = (p[:, 2] - h_ground - np.float32(slice_min_m)) / np.float32(thickness)
    in_range = (rel >= 0) & (rel < n_slices)
    rel, lin = rel[in_range], lin[in_range]
    k = np.floor(rel).astype(np.int64)
    np.maximum.at(out[:n_slices].reshape(-1), k * n_cells + lin, (rel - k).astype(np.float32))
    counts = np.bincount(lin, minlength=n_cells).astype(np.float32)
    out[n_slices] = np.minimum(1.0, np.log1p(counts) / np.log(16.0)).reshape(n_x, n_y)
    return out


@pytest.mark.parametrize("compiled", ["0", "1"])
def test_matches_the_direct_computation_bit_for_bit(compiled, monkeypatch, kitti_training):
    """The one-binning path (the surface read in each point's own cell, the density table) and
    the compiled pass equal the direct computation, on a real frame with the filled surface,
    the unfilled one (some heights fall back to the filled grid) and a plane."""
    from gadet.geometry import _kernels
    from gadet.geometry.bev import bev_features_and_counts
    from gadet.geometry.ground import GroundSurface

    if compiled == "1":
        pytest.importorskip("numba")
    monkeypatch.setenv("GADET_NUMBA", compiled)
    _kernels.numba_enabled.cache_clear()
    try:
        _check_against_reference(bev_features_and_counts, GroundSurface, kitti_training)
    finally:
        _kernels.numba_enabled.cache_clear()


def _check_against_reference(bev_features_and_counts, GroundSurface, kitti_training):
    from gadet.geometry.anchors import point_count_integral

    pts = np.fromfile(kitti_training / "velodyne/000001.bin", np.float32)
    pts = pts.reshape(-1, 4)
    grid = BevGrid(cell_size_m=0.2)
    surface = estimate_ground_surface(pts, grid)
    holes = GroundSurface(grid, np.where(np.arange(grid.shape[1]) % 7 == 0, np.nan,
                                         surface.height).astype(np.float32))
    filled = GroundSurface(grid, surface.fill(np.inf).height)
    dense = np.repeat(pts[:50], 40, axis=0)  # cells with far more than 16 points
    edge = np.array([[-50.0, -30.0, -3.0, 0], [50.0, 0, 0, 0], [-0.0, 0, 2.99, 0]], np.float32)
    for cloud in (pts, np.vstack([pts, dense, edge]), pts[::3, :3], np.zeros((0, 4), np.float32)):
        for ground in (filled, surface, holes, PlaneGround.horizontal(-1.7)):
            f, counts = bev_features_and_counts(cloud, grid, ground)
            np.testing.assert_array_equal(f, _reference_bev(cloud, grid, ground))
            assert counts.shape == grid.shape and counts.dtype == np.int64
            table = point_count_integral(cloud, grid)  # the counts are the binned points'
            np.testing.assert_array_equal(np.cumsum(np.cumsum(counts, 0), 1), table[1:, 1:])
