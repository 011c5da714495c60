"""The binning's compiled scatter: four interleaved streams give ``np.maximum.at``'s map."""

import numpy as np
import pytest

from gadet.geometry.ground import _estimate

pytest.importorskip("numba")

from gadet.geometry._kernels.scatter import STREAMS, scatter_max  # noqa: E402

EMPTY = np.int16(np.iinfo(np.int16).min)


def scattered(cells, codes, n_slots):
    """(compiled map, numpy map) of the same updates into an empty map of ``n_slots``."""
    got = np.full(n_slots, EMPTY, np.int16)
    scatter_max(cells.astype(np.int32), codes.astype(np.int16), got, len(cells))
    want = np.full(n_slots, EMPTY, np.int16)
    np.maximum.at(want, cells, codes.astype(np.int16))
    return got, want


@pytest.mark.parametrize("m", [0, 1, 3, 4, 5, 7, 8, 2047, 2048, 2051])
def test_every_length_including_a_remainder_past_the_streams(m):
    rng = np.random.default_rng(m)
    cells = rng.integers(0, 50, m)
    codes = rng.integers(-5, 30_000, m)
    got, want = scattered(cells, codes, 50)
    np.testing.assert_array_equal(got, want)


def test_hand_worked_runs_and_streams_that_meet_in_one_cell():
    # 8 points, two per stream; every stream writes cell 2, the last quarter's second point
    # holds the max there; cell 0 gets the first point only (code 5 over empty)
    cells = np.array([0, 2, 2, 2, 2, 1, 2, 2])
    codes = np.array([5, 7, 9, 3, 4, 11, 2, 12])
    got, want = scattered(cells, codes, 4)
    np.testing.assert_array_equal(got, [5, 11, 12, EMPTY])
    np.testing.assert_array_equal(got, want)


def test_long_runs_in_one_cell_and_values_below_what_is_held():
    # a scan's successive points in one cell (the read-after-write chain), codes falling and
    # rising, and a map that already holds values (the max keeps the larger)
    cells = np.repeat(np.arange(6), 37)
    codes = np.concatenate([np.arange(37)[::-1], np.arange(37)] * 3)
    got = np.array([40, -3, 0, 100, EMPTY, 36], np.int16)
    want = got.copy()
    scatter_max(cells.astype(np.int32), codes.astype(np.int16), got, len(cells))
    np.maximum.at(want, cells, codes.astype(np.int16))
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got, [40, 36, 36, 100, 36, 36])
    assert STREAMS == 4


def test_merged_real_sweeps_compiled_equals_numpy(kitti_training):
    # four real sweeps merged and shifted as in the scaling bench (about 480k points): many
    # chunks, the last one short, the same cells visited by every sweep
    parts = []
    for j in range(4):
        p = np.fromfile(kitti_training / "velodyne" / f"{j:06d}.bin", np.float32).reshape(-1, 4)
        p = p.copy()
        p[:, :3] += np.float32([0.05 * j, 0.03 * j, 0.0])
        parts.append(p)
    pts = np.concatenate(parts)
    a = _estimate(pts, None, 1.9, tolerance_m=0.25, compiled=False)
    b = _estimate(pts, None, 1.9, tolerance_m=0.25, compiled=True)
    np.testing.assert_array_equal(a[0].height, b[0].height)
    np.testing.assert_array_equal(a[1], b[1])
    assert len(pts) > 400_000 and b[1].mean() > 0.3
