import numpy as np
import pytest

from gadet.geometry.grid import BevGrid


def test_default_grid_shape_is_100_by_60_m_at_0p1():
    assert BevGrid().shape == (1000, 600)
    assert BevGrid(cell_size_m=0.2).shape == (500, 300)


def test_cell_index_hand_worked():
    grid = BevGrid(cell_size_m=0.5)
    i, j, inside = grid.cell_index(np.array([[-50.0, -30.0], [0.26, 0.74], [50.0, 0.0]]))
    # (-50, -30) is the first cell's corner; 0.26 m lies in cell 100 + 0 = 100 along x,
    # 0.74 m in cell 60 + 1 = 61 along y; x = 50 m is past the last cell.
    assert i[:2].tolist() == [0, 100]
    assert j[:2].tolist() == [0, 61]
    assert inside.tolist() == [True, True, False]


def test_bad_grid_is_refused():
    with pytest.raises(ValueError, match="cell_size_m"):
        BevGrid(cell_size_m=0)
    with pytest.raises(ValueError, match="x range"):
        BevGrid(x_min_m=1, x_max_m=0)


def test_contains_is_half_open_and_drops_nan():
    g = BevGrid(x_min_m=0, x_max_m=10, y_min_m=-5, y_max_m=5, z_min_m=-3, z_max_m=3)
    pts = np.array([
        [0.0, -5.0, -3.0],  # every lower bound: inside
        [10.0, 0.0, 0.0],  # x at its upper bound: outside
        [5.0, 5.0, 0.0],  # y at its upper bound: outside
        [5.0, 0.0, 3.0],  # z at its upper bound: outside
        [9.99, 4.99, 2.99],
        [np.nan, 0.0, 0.0],
        [5.0, 0.0, -3.01],
    ], np.float32)
    np.testing.assert_array_equal(g.contains(pts), [1, 0, 0, 0, 1, 0, 0])
