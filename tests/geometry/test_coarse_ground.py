"""The coarse ground: the surface does not ride on objects wider than its window."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gadet.geometry.coarse_ground import (
    COARSE_BLOCK_CELLS,
    DEFAULT_COARSE_FAR_RANGE_M,
    DEFAULT_COARSE_SLOPE,
    DEFAULT_COARSE_WINDOW_M,
    close_pits,
    coarse_setting,
    coarse_window_blocks,
    far_blocks,
)
from gadet.geometry.grid import BevGrid
from gadet.geometry.ground import _estimate, estimate_ground_surface, segment_ground

GRID = BevGrid(x_min_m=0.0, x_max_m=20.0, y_min_m=-10.0, y_max_m=10.0)
GROUND_Z = -1.7


def _ground(step_m: float = 0.1, slope: float = 0.0) -> np.ndarray:
    """One point per cell centre of GRID on the plane z = GROUND_Z + slope * x."""
    xs = np.arange(GRID.x_min_m + step_m / 2, GRID.x_max_m, step_m)
    ys = np.arange(GRID.y_min_m + step_m / 2, GRID.y_max_m, step_m)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    z = GROUND_Z + slope * x
    return np.stack([x.ravel(), y.ravel(), z.ravel()], 1).astype(np.float32)


def _with_object(points: np.ndarray, half_m: float, top_z: float) -> np.ndarray:
    """The ground with a square object of half-width ``half_m`` at (10, 0): inside its footprint
    the points lie on its top (a roof seen from above), as a lidar's max-z map sees it."""
    p = points.copy()
    inside = (np.abs(p[:, 0] - 10.0) < half_m) & (np.abs(p[:, 1]) < half_m)
    p[inside, 2] = top_z
    return p


def _height(surface, x: float, y: float) -> float:
    return float(surface.height_at(np.array([[x, y]]))[0])


def test_the_paper_surface_rides_on_an_object_wider_than_its_window():
    # a 3 m wide roof 1.7 m above the ground: the 1.7 m window at its centre sees only roof
    p = _with_object(_ground(), half_m=1.5, top_z=0.0)
    paper = estimate_ground_surface(p, GRID, window_m=1.7, fill_pits=True)
    assert _height(paper, 10.0, 0.0) == pytest.approx(0.0, abs=1e-3)


def test_the_coarse_ground_lowers_it_to_the_ground_beside_the_object():
    p = _with_object(_ground(), half_m=1.5, top_z=0.0)
    surface, labels = segment_ground(p, GRID, window_m=1.7, fill_pits=True, max_rise_m=0.3)
    # the coarse window (9 blocks of 0.4 m) reaches past the roof's 1.5 m half-width
    assert _height(surface, 10.0, 0.0) == pytest.approx(GROUND_Z, abs=1e-3)
    roof = (np.abs(p[:, 0] - 10.0) < 1.5) & (np.abs(p[:, 1]) < 1.5)
    assert not labels[roof].any()  # 1.7 m above the surface, far over the 0.25 m tolerance
    assert labels[~roof].all()  # the ground around it stays ground


def test_a_gentle_slope_and_a_kerb_are_left_as_they_are():
    # 5 %: within the coarse reach (<= 1.9 m) the ground rises < 0.1 m, under the 0.3 m rise
    slope = _ground(slope=0.05)
    kerb = _ground()
    kerb[kerb[:, 1] > 2.0, 2] += 0.15
    for p in (slope, kerb):
        a = estimate_ground_surface(p, GRID, window_m=1.7, fill_pits=True)
        b = estimate_ground_surface(p, GRID, window_m=1.7, fill_pits=True, max_rise_m=0.3)
        np.testing.assert_array_equal(a.height, b.height)


FAR_GRID = BevGrid(x_min_m=0.0, x_max_m=50.0, y_min_m=-10.0, y_max_m=10.0)


def _low_wide_object(x_m: float) -> np.ndarray:
    """FAR_GRID's ground (a point per cell) with a 4.8 m square object at (x_m, 0) whose top is
    0.5 m up: below the slope cap, and wider than the 3.6 m coarse window reaches from its
    middle, as the lowest row of a van or a truck's side is where the rings lie far apart."""
    xs = np.arange(0.05, 50.0, 0.1)
    ys = np.arange(-9.95, 10.0, 0.1)
    x, y = (a.ravel() for a in np.meshgrid(xs, ys, indexing="ij"))
    z = np.full(x.shape, GROUND_Z)
    z[(np.abs(x - x_m) < 2.4) & (np.abs(y) < 2.4)] = GROUND_Z + 0.5
    return np.stack([x, y, z], 1).astype(np.float32)


def test_far_out_a_wider_coarse_window_reaches_the_ground():
    for x_m, far in ((40.0, True), (20.0, False)):  # block centres beyond 32 m, or within it
        p = _low_wide_object(x_m)
        top = p[:, 2] > GROUND_Z + 0.25
        middle = top & (np.abs(p[:, 0] - x_m) < 0.3) & (np.abs(p[:, 1]) < 0.3)
        wide, wide_labels = segment_ground(p, FAR_GRID, window_m=1.7, fill_pits=True,
                                           max_rise_m=0.3)
        one, one_labels = segment_ground(p, FAR_GRID, window_m=1.7, fill_pits=True,
                                         max_rise_m=0.3, coarse_far_window_m=None)
        # one window: the surface rides on the top (the slope's cap, 0.3 m plus 0.15 m a metre
        # from the coarse ground's reach, holds it 0.42 m up) and calls the top's middle ground
        assert _height(one, x_m, 0.0) == pytest.approx(GROUND_Z + 0.42, abs=0.02)
        assert one_labels[middle].all()
        if far:  # the 6.0 m window reaches past the 2.4 m half-width: the top is lowered
            assert _height(wide, x_m, 0.0) == pytest.approx(GROUND_Z, abs=1e-3)
            assert not wide_labels[top].any() and wide_labels[~top].all()
        else:
            np.testing.assert_array_equal(wide.height, one.height)
    blocks = far_blocks(FAR_GRID, COARSE_BLOCK_CELLS, DEFAULT_COARSE_FAR_RANGE_M)
    assert blocks.shape == (125, 50) and not blocks.flags.writeable
    # the block of x in [31.6, 32.0), y in [0, 0.4) has its centre 31.80 m away: near; the
    # next one along x (32.0 to 32.4 m) 32.20 m: far
    assert not blocks[79, 25] and blocks[80, 25]


def test_off_by_default_the_paper_method():
    p = _with_object(_ground(), half_m=1.5, top_z=0.0)
    a = estimate_ground_surface(p, GRID)
    b = estimate_ground_surface(p, GRID, max_rise_m=None)
    np.testing.assert_array_equal(a.height, b.height)


def test_coarse_window_blocks():
    assert coarse_window_blocks(3.6, 0.1) == 9  # 9 blocks of 0.4 m
    assert coarse_window_blocks(3.2, 0.1) == 9  # 8 rounded up to the next odd count
    assert coarse_window_blocks(0.4, 0.1) == 1
    assert COARSE_BLOCK_CELLS == 4


@pytest.mark.parametrize("kw, message", [
    ({"max_rise_m": -0.1}, "max_rise_m must be >= 0 and finite, got -0.1"),
    ({"max_rise_m": float("nan")}, "max_rise_m must be >= 0 and finite, got nan"),
    ({"max_rise_m": 0.3, "coarse_window_m": 0.2},
     "coarse_window_m must be at least one block (0.4 m) and finite, got 0.2"),
    ({"max_rise_m": 0.3, "coarse_far_window_m": 0.2},
     "coarse_far_window_m must be at least one block (0.4 m) and finite, got 0.2"),
    ({"max_rise_m": 0.3, "coarse_far_range_m": -1.0},
     "coarse_far_range_m must be >= 0 and finite, got -1.0"),
])
def test_bad_settings_are_refused(kw, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        estimate_ground_surface(_ground(), GRID, **kw)


def _parity(p: np.ndarray, grid=None) -> None:
    pytest.importorskip("numba")
    # one window, and a wider one beyond 5 m (so that the small grids hold far blocks)
    for coarse, pits in itertools.product(
            (coarse_setting(0.3, DEFAULT_COARSE_WINDOW_M, 0.1),
             coarse_setting(0.3, DEFAULT_COARSE_WINDOW_M, 0.1, DEFAULT_COARSE_SLOPE, 6.0, 5.0)),
            (True, False)):
        a = _estimate(p, grid, 1.7, tolerance_m=0.25, fill_pits=pits, coarse=coarse,
                      compiled=False)
        b = _estimate(p, grid, 1.7, tolerance_m=0.25, fill_pits=pits, coarse=coarse,
                      compiled=True)
        np.testing.assert_array_equal(a[0].height, b[0].height)  # NaN where empty, in both
        np.testing.assert_array_equal(a[1], b[1])


def test_compiled_coarse_ground_is_the_numpy_definition():
    rng = np.random.default_rng(0)
    p = _with_object(_ground(), half_m=1.5, top_z=0.0)
    p[:, 2] += rng.normal(0, 0.02, len(p)).astype(np.float32)
    _parity(p, GRID)
    # an odd grid: blocks at the edge are partial
    _parity(p, BevGrid(x_min_m=0.0, x_max_m=19.9, y_min_m=-10.0, y_max_m=9.7))


@pytest.mark.parametrize("n_points", [1, 40, 3000])
def test_compiled_coarse_ground_on_grids_of_a_few_cells(n_points):
    # the compiled pit closing streams over the rows and takes the blocks' lowest tops as it
    # goes: grids of one or two rows or columns, shorter than a block, and sparse frames
    rng = np.random.default_rng(n_points)
    for x_max, y_max in ((0.1, 3.0), (0.2, 0.1), (0.3, 0.2), (2.1, 0.5), (1.3, 4.7)):
        grid = BevGrid(x_min_m=0.0, x_max_m=x_max, y_min_m=0.0, y_max_m=y_max)
        lo = [-0.2, -0.2, -3.5, 0]
        hi = [x_max + 0.2, y_max + 0.2, 3.5, 1]
        _parity(rng.uniform(lo, hi, size=(n_points, 4)).astype(np.float32), grid)


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (5, 1), (2, 3), (9, 14), (64, 37)])
def test_compiled_closing_and_lowest_tops_are_the_numpy_steps(shape):
    # the streaming closing of the padded flat map, and the blocks' lowest tops it takes on the
    # way (or lowest_tops alone), against close_pits and step 1 of coarse_ground_codes
    kc = pytest.importorskip("gadet.geometry._kernels.coarse_ground")
    n_x, n_y = shape
    r, block = 2, COARSE_BLOCK_CELLS
    rng = np.random.default_rng(n_x * 100 + n_y)
    h = rng.integers(0, 3000, size=shape).astype(np.int16)
    h[rng.random(shape) < 0.4] = np.iinfo(np.int16).min  # empty cells
    want = h.copy()
    close_pits(want, *(np.empty_like(h) for _ in range(3)))
    b_x, b_y = -(-n_x // block), -(-n_y // block)
    shifted = np.full((b_x * block, b_y * block), np.iinfo(np.int16).max, np.int16)
    with np.errstate(over="ignore"):  # empty wraps to INT16_MAX, as the surface shifts codes
        shifted[:n_x, :n_y] = want - np.int16(1)
    want_blocks = shifted.reshape(b_x, block, b_y, block).min(axis=(1, 3)).reshape(-1)

    padded = np.full((n_x + 2 * r) * (n_y + 2 * r) + 1, np.iinfo(np.int16).min, np.int16)
    view = padded[:-1].reshape(n_x + 2 * r, n_y + 2 * r)[r : r + n_x, r : r + n_y]
    view[...] = h
    blocks = np.full(b_x * b_y, 12345, np.int16)  # a block left unwritten keeps 12345
    kc.close_pits(padded, n_x, n_y, r, np.empty((8, n_y), np.int16), block, blocks)
    np.testing.assert_array_equal(view, want)
    np.testing.assert_array_equal(blocks, want_blocks)
    blocks[:] = 12345
    kc.lowest_tops(padded, n_x, n_y, r, block, np.empty(n_y, np.int16), blocks)
    np.testing.assert_array_equal(blocks, want_blocks)


def _kitti_frame(root, frame_id):
    from gadet.datasets.kitti.object import KittiObjectDataset

    return KittiObjectDataset(root, crop_fov=False)[frame_id]


def test_on_a_real_truck_the_surface_stays_near_the_ground(shared_data):
    # kitti_object_extra 000016: a 16.8 x 2.6 x 4.0 m truck at 28 m
    frame = _kitti_frame(shared_data / "kitti_object_extra", "000016")
    truck = frame.boxes[list(frame.names).index("Truck")].astype(np.float64)
    bottom = truck[2] - truck[5] / 2
    u, v = np.meshgrid(np.linspace(-0.5, 0.5, 41) * truck[3], np.linspace(-0.5, 0.5, 11) * truck[4],
                       indexing="ij")
    c, s = np.cos(truck[6]), np.sin(truck[6])
    xy = np.stack([truck[0] + c * u.ravel() - s * v.ravel(),
                   truck[1] + s * u.ravel() + c * v.ravel()], 1)
    p = np.ascontiguousarray(frame.points, np.float32)
    paper = estimate_ground_surface(p, window_m=1.7, fill_pits=True).height_at(xy) - bottom
    new = estimate_ground_surface(p, window_m=1.7, fill_pits=True,
                                  max_rise_m=0.3).height_at(xy) - bottom
    assert np.nanmax(paper) > 2.0  # the paper's surface rides on the truck's side
    assert np.nanmax(new) < 1.0
    _parity(p)
