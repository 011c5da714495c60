"""The compiled (numba) ground-surface kernels give the numpy code's result bit for bit."""

import numpy as np
import pytest

from gadet.geometry import _kernels
from gadet.geometry.grid import BevGrid
from gadet.geometry.ground import GroundSurface, _estimate

FRAMES = [f"{i:06d}" for i in range(9)]  # the sample data's 9 KITTI object frames


def both(points, grid=None, window_m=1.9, tolerance_m=0.25, fill_pits=False):
    """(numpy surface, labels), (compiled surface, labels)."""
    kw = {"tolerance_m": tolerance_m, "fill_pits": fill_pits}
    a = _estimate(points, grid, window_m, compiled=False, **kw)
    b = _estimate(points, grid, window_m, compiled=True, **kw)
    return a, b


def assert_same(a, b):
    (sa, la), (sb, lb) = a, b
    assert sa.grid == sb.grid
    np.testing.assert_array_equal(sa.height, sb.height)  # NaN where empty, in both
    np.testing.assert_array_equal(la, lb)


def test_numba_is_installed_for_the_suite():
    # make test installs the fast extra: without it the comparisons below would be vacuous
    assert _kernels.numba_enabled()


def test_disabled_by_environment(monkeypatch):
    monkeypatch.setenv("GADET_NUMBA", "0")
    _kernels.numba_enabled.cache_clear()
    try:
        assert not _kernels.numba_enabled()
    finally:
        monkeypatch.delenv("GADET_NUMBA")
        _kernels.numba_enabled.cache_clear()
    assert _kernels.numba_enabled()


@pytest.mark.parametrize("fill_pits", [False, True])
@pytest.mark.parametrize("frame", FRAMES)
def test_real_kitti_frames(frame, fill_pits, kitti_training):
    points = np.fromfile(kitti_training / "velodyne" / f"{frame}.bin", np.float32).reshape(-1, 4)
    a, b = both(points, fill_pits=fill_pits)
    assert_same(a, b)
    assert a[0].valid.sum() > 10_000 and a[1].mean() > 0.3  # a real surface, not a trivial one


@pytest.mark.parametrize("window_m", [0.2, 0.6, 1.9, 3.0, 6.4])  # r = 0, 1, 4, 7, 16
def test_windows_and_a_coarse_off_centre_grid(window_m):
    rng = np.random.default_rng(int(window_m * 10))
    grid = BevGrid(x_min_m=-7.3, x_max_m=12.1, y_min_m=-3.0, y_max_m=9.4, cell_size_m=0.2)
    pts = rng.uniform([-10, -5, -4, 0], [15, 12, 4, 1], size=(20_000, 4)).astype(np.float32)
    assert_same(*both(pts, grid, window_m=window_m, tolerance_m=0.1))
    assert_same(*both(pts, grid, window_m=window_m, tolerance_m=0.1, fill_pits=True))


@pytest.mark.parametrize("window_m", [0.2, 0.6, 1.9, 3.0, 6.4])  # r = 0, 1, 4, 7, 16
@pytest.mark.parametrize("n_points", [1, 30, 400])
def test_sparse_rows_and_grids_shorter_than_the_window(window_m, n_points):
    # the compiled filter skips rows without points and splits the rows into blocks of 2r + 1:
    # sparse frames have empty rows in every part of a window (its own row, the block's suffix,
    # the next block's prefix), and the 12-row grid is shorter than the 33-row window
    rng = np.random.default_rng(n_points)
    for grid in (
        BevGrid(x_min_m=-4.0, x_max_m=4.0, y_min_m=-2.0, y_max_m=2.0, cell_size_m=0.1),
        BevGrid(x_min_m=0.0, x_max_m=1.2, y_min_m=0.0, y_max_m=5.0, cell_size_m=0.1),
        BevGrid(x_min_m=0.0, x_max_m=5.0, y_min_m=0.0, y_max_m=0.1, cell_size_m=0.1),  # n_y = 1
    ):
        lo = [grid.x_min_m - 0.5, grid.y_min_m - 0.5, -3.5, 0]
        hi = [grid.x_max_m + 0.5, grid.y_max_m + 0.5, 3.5, 1]
        pts = rng.uniform(lo, hi, size=(n_points, 4)).astype(np.float32)
        assert_same(*both(pts, grid, window_m=window_m))
        assert_same(*both(pts, grid, window_m=window_m, fill_pits=True))


def test_cell_edges_negative_zero_and_the_band_edges():
    grid = BevGrid(x_min_m=0.0, x_max_m=4.0, y_min_m=0.0, y_max_m=2.0, cell_size_m=0.1)
    edge = np.array(
        [
            [-0.0, 1.0, 0.0, 0],  # -0.0 at the region's edge: outside in both paths
            [0.0, 1.0, 0.0, 0],
            [4.0, 1.0, 0.0, 0],  # the far edge is outside
            [3.9999998, 1.9999999, 2.9999998, 0],
            [1.0, 1.0, -3.0, 0],  # the band's bottom is inside, its top outside
            [1.0, 1.0, 3.0, 0],
            [0.1, 0.2, -1.0, 0],  # exactly on cell edges
            [0.3, 0.7, -1.5, 0],
        ],
        dtype=np.float32,
    )
    a, b = both(edge, grid, window_m=0.3)
    assert_same(a, b)
    assert not a[1][0] and not a[1][2] and not a[1][5] and a[1][4]
    # -0.0 on each axis, at a band that starts at 0 too; +0.0 beside it is inside
    grid = BevGrid(x_min_m=0.0, x_max_m=4.0, y_min_m=0.0, y_max_m=2.0, z_min_m=0.0, z_max_m=3.0)
    signed = np.array(
        [[1.0, -0.0, 1.0, 0], [1.0, 0.0, 1.0, 0], [1.0, 1.0, -0.0, 0], [1.0, 1.0, 0.0, 0]],
        dtype=np.float32,
    )
    a, b = both(signed, grid, window_m=0.3, tolerance_m=1.5)
    assert_same(a, b)
    assert a[1].tolist() == [False, True, False, True]


def test_empty_all_outside_float64_and_strided_input():
    grid = BevGrid(x_min_m=-5, x_max_m=5, y_min_m=-4, y_max_m=4)
    rng = np.random.default_rng(7)
    pts = rng.uniform([-6, -5, -3.5, 0], [6, 5, 3.5, 1], size=(5000, 4))
    assert_same(*both(np.zeros((0, 4), np.float32), grid))
    assert_same(*both(pts + [100, 0, 0, 0], grid))  # every point outside: all invalid
    assert_same(*both(pts, grid))  # float64, converted
    wide = np.zeros((5000, 8), np.float32)
    wide[:, 2:6] = pts
    assert_same(*both(wide[:, 2:6], grid))  # a strided (non-contiguous) view


def test_surfaces_held_are_never_overwritten_and_dropped_ones_are_reused():
    # the compiled path writes a new surface into a buffer that no earlier surface holds any
    # more (fresh memory is page-faulted in): surfaces, views and exports still held keep
    # their heights through later calls, and a dropped surface's buffer comes back
    grid = BevGrid(x_min_m=-5, x_max_m=5, y_min_m=-4, y_max_m=4)
    rng = np.random.default_rng(11)
    clouds = [rng.uniform([-5, -4, -2, 0], [5, 4, 2, 1], size=(3000, 4)).astype(np.float32)
              for _ in range(6)]
    held = [_estimate(clouds[0], grid, 1.9, tolerance_m=None, compiled=True)[0]]
    view = _estimate(clouds[1], grid, 1.9, tolerance_m=None, compiled=True)[0].height[2:, 1:]
    export = memoryview(_estimate(clouds[2], grid, 1.9, tolerance_m=None, compiled=True)[0]
                        .height)
    want = [held[0].height.copy(), view.copy(), np.asarray(export).copy()]
    for p in clouds[3:]:
        held.append(_estimate(p, grid, 1.9, tolerance_m=None, compiled=True)[0])
    np.testing.assert_array_equal(held[0].height, want[0])
    np.testing.assert_array_equal(view, want[1])
    np.testing.assert_array_equal(np.asarray(export), want[2])
    for s, p in zip(held[1:], clouds[3:], strict=True):  # each a surface of its own points
        np.testing.assert_array_equal(
            s.height, _estimate(p, grid, 1.9, tolerance_m=None, compiled=False)[0].height)

    address = held[-1].height.__array_interface__["data"][0]
    del held, view, export, s
    again = [_estimate(p, grid, 1.9, tolerance_m=None, compiled=True)[0] for p in clouds[:2]]
    assert address in [a.height.__array_interface__["data"][0] for a in again]


@pytest.mark.parametrize("compiled", [False, True])
def test_non_finite_is_refused_by_both(compiled):
    pts = np.random.default_rng(3).uniform(-5, 5, size=(300, 4)).astype(np.float32)
    pts[41, 0] = np.nan
    with pytest.raises(ValueError, match="row 41"):
        _estimate(pts, BevGrid(), 1.9, tolerance_m=0.25, compiled=compiled)
    pts[41, 0] = 0
    pts[7, 2] = -np.inf  # outside the band too, but still refused
    with pytest.raises(ValueError, match="row 7"):
        _estimate(pts, BevGrid(), 1.9, tolerance_m=None, compiled=compiled)


# --- GroundSurface.height_at / is_ground: the compiled look-ups against the numpy code ---


def assert_same_lookups(surface, points, tolerance_m=0.2):
    """Both paths of is_ground (points (N, >=3)) and height_at (their first two columns)."""
    assert surface._compiles(points)  # the case under test really is compiled
    a = surface._is_ground(points, tolerance_m, compiled=False)
    b = surface._is_ground(points, tolerance_m, compiled=True)
    assert a.dtype == b.dtype == bool and a.shape == b.shape == (len(points),)
    np.testing.assert_array_equal(a, b)
    ha = surface._height_at(points[:, :2], compiled=False)
    hb = surface._height_at(points[:, :2], compiled=True)
    assert ha.dtype == hb.dtype == np.float32
    np.testing.assert_array_equal(ha.view(np.uint32), hb.view(np.uint32))  # NaN bits too
    return a, ha


@pytest.mark.parametrize("frame", FRAMES)
def test_lookups_on_real_kitti_frames(frame, kitti_training):
    # GT sampling's use: is_ground on the full (N, 4) float32 sweep, height_at on float64
    # positions around the points (valid cells, empty cells and the region's outside)
    points = np.fromfile(kitti_training / "velodyne" / f"{frame}.bin", np.float32).reshape(-1, 4)
    grid = BevGrid(cell_size_m=0.2)
    surface = _estimate(points, grid, 1.9, tolerance_m=None, compiled=False)[0]
    labels, _ = assert_same_lookups(surface, points)
    assert 0.3 < labels.mean() < 0.8
    rng = np.random.default_rng(len(points))
    xy = points[rng.integers(0, len(points), 20_000), :2] + rng.normal(0, 1.0, (20_000, 2))
    _, h = assert_same_lookups(surface, np.c_[xy, np.zeros(len(xy))])  # float64
    assert 0.2 < np.isnan(h).mean() < 0.8


def test_lookups_on_edges_non_finite_signed_zero_dtypes_and_views():
    rng = np.random.default_rng(11)
    for grid in (
        BevGrid(x_min_m=-7.3, x_max_m=12.1, y_min_m=-3.0, y_max_m=9.4, cell_size_m=0.2),
        BevGrid(x_min_m=0.0, x_max_m=4.0, y_min_m=0.0, y_max_m=2.0, z_min_m=0.0, z_max_m=3.0),
    ):
        n_x, n_y = grid.shape
        height = rng.uniform(-1, 1, (n_x, n_y)).astype(np.float32)
        height[rng.random((n_x, n_y)) < 0.3] = np.nan  # invalid cells
        surface = GroundSurface(grid, height)
        n = 4000
        lo = [grid.x_min_m - 1, grid.y_min_m - 1, grid.z_min_m - 0.5]
        hi = [grid.x_max_m + 1, grid.y_max_m + 1, grid.z_max_m + 0.5]
        pts = rng.uniform(lo, hi, (n, 3))
        # exact cell edges and the region's and band's edges, and the floats beside them
        k = rng.integers(-1, n_x + 2, n // 4)
        edge = grid.x_min_m + k * grid.cell_size_m
        pts[: n // 4, 0] = edge
        pts[n // 4 : n // 2, 0] = np.nextafter(edge.astype(np.float32), np.float32(-np.inf))
        pts[n // 2 : n // 2 + 50, 1] = grid.y_max_m
        pts[n // 2 + 50 : n // 2 + 100, 1] = grid.y_min_m
        pts[n // 2 + 100 : n // 2 + 150, 2] = grid.z_min_m
        pts[n // 2 + 150 : n // 2 + 200, 2] = grid.z_max_m
        # z exactly at h + tolerance (in float32) at the centres of the first 60 cells
        m, rows = np.arange(60), slice(n // 2 + 200, n // 2 + 260)
        pts[rows, 0] = grid.x_min_m + (m // n_y + 0.5) * grid.cell_size_m
        pts[rows, 1] = grid.y_min_m + (m % n_y + 0.5) * grid.cell_size_m
        pts[rows, 2] = height.reshape(-1)[:60] + np.float32(0.2)
        # float64 just below an edge that rounds onto it in float32
        pts[n // 2 + 260 : n // 2 + 300, 1] = grid.y_min_m + 3 * grid.cell_size_m - 1e-9
        special = [np.nan, np.inf, -np.inf, -0.0, 0.0]
        for axis in range(3):
            rows = rng.choice(n, 100, replace=False)
            pts[rows, axis] = rng.choice(special, 100)
        for p in (pts, pts.astype(np.float32)):
            assert_same_lookups(surface, p)
            wide = np.zeros((n, 6), p.dtype)
            wide[:, :3] = p
            wide[:, 3] = 1
            assert_same_lookups(surface, wide[:, :4])  # (N, 4), a strided view
            assert_same_lookups(surface, wide[::-2, :4])  # negative strides
            assert_same_lookups(surface, np.asfortranarray(p))
            assert_same_lookups(surface, p[:0])  # empty
        # -0.0 at a region (or band) that starts at +0.0 is outside, +0.0 inside
        if grid.x_min_m == 0.0:
            signed = np.array([[-0.0, 1.0, 1.0], [0.0, 1.0, 1.0], [1.0, -0.0, 1.0],
                               [1.0, 0.0, 1.0], [1.0, 1.0, -0.0], [1.0, 1.0, 0.0]], np.float32)
            height[:] = 2.0
            labels, h = assert_same_lookups(GroundSurface(grid, height), signed)
            assert labels.tolist() == [False, True, False, True, False, True]
            assert np.isnan(h).tolist() == [True, False, True, False, False, False]


def test_lookups_fall_back_to_numpy_for_other_dtypes():
    grid = BevGrid(x_min_m=-5, x_max_m=5, y_min_m=-4, y_max_m=4)
    height = np.zeros(grid.shape, np.float32)
    surface = GroundSurface(grid, height)
    pts = np.array([[1, 2, 0], [7, 0, 0], [-1, -1, 1]])
    for p in (pts, pts.astype(np.float16), pts.astype(">f4")):
        assert not surface._compiles(p)
        assert surface.is_ground(p, tolerance_m=0.2).tolist() == [True, False, False]
        assert np.isnan(surface.height_at(p)).tolist() == [False, True, False]
    assert not GroundSurface(grid, height.astype(np.float64))._compiles(pts.astype(np.float32))
