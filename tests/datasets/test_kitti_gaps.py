"""Tests of gadet.datasets.synthetic.kitti_gaps and the parked rows that use it."""

import numpy as np
import pytest

from gadet.datasets.errors import DataFormatError
from gadet.datasets.synthetic.kitti_gaps import (
    GapTable,
    derive_gap_table,
    kitti_gap_table,
    parse_row_labels,
    read_gap_table,
    row_gaps,
    save_gap_table,
)


def _line(cls, l, x, z, ry):  # a label_2 line: h w l x y z ry at fields 8..14
    return f"{cls} 0.00 0 0.0 0 0 10 10 1.5 1.6 {l} {x} 1.7 {z} {ry}"


def test_row_gaps_hand_worked():
    # camera frame: heading ry = 0 points along +x; all at z = 10 except C, 2 m to the side
    a = [4.0, 0.0, 10.0, 0.0]        # A -> B: along 5, gap 5 - (4 + 4) / 2 = 1.0
    b = [4.0, 5.0, 10.0, 0.0]        # B -> D: along 5.5, gap 5.5 - 4 = 1.5
    c = [4.0, 5.0, 12.0, 0.0]        # 2 m beside B: another row, nothing ahead of it
    d = [4.0, 10.5, 10.0, np.pi]     # faces -x: its nearest ahead is B, gap 1.5; turned by pi
    gaps = row_gaps(np.array([a, b, c, d]))
    np.testing.assert_allclose(np.sort(gaps), [1.0, 1.5, 1.5])
    # 12 m apart bumper to bumper: the same road, not neighbours in a row
    assert len(row_gaps(np.array([a, [4.0, 16.0, 10.0, 0.0]]))) == 0
    # headings 20 degrees apart are not one row
    assert len(row_gaps(np.array([a, [4.0, 5.0, 10.0, np.radians(20.0)]]))) == 0


def test_parse_row_labels_keeps_cars_and_vans_and_names_a_bad_line():
    text = "\n".join([_line("Car", 4.0, 1.0, 20.0, 0.1), _line("Pedestrian", 0.8, 2, 9, 0),
                      _line("Van", 5.0, -3.0, 30.0, -1.5),
                      "DontCare -1 -1 -10 1 2 3 4 -1 -1 -1 -1000 -1000 -1000 -10"])
    np.testing.assert_allclose(parse_row_labels(text),
                               [[4.0, 1.0, 20.0, 0.1], [5.0, -3.0, 30.0, -1.5]])
    with pytest.raises(DataFormatError, match=r"000007.txt:2: expected 15"):
        parse_row_labels("\nCar 0 0 0 1 2 3", path="label_2/000007.txt")


def test_derived_table_round_trips_and_draws_within_it(tmp_path):
    row = "\n".join(_line("Car", 4.0, x, 10.0, 0.0) for x in (0.0, 5.0, 10.5, 17.0))
    table = derive_gap_table([("a.txt", row), ("b.txt", _line("Car", 4.0, 0, 10, 0))])
    assert table.count == 3  # gaps 1.0, 1.5, 2.5
    np.testing.assert_allclose(table.quantiles_m[[0, 50, 100]], [1.0, 1.5, 2.5])
    save_gap_table(table, tmp_path / "gaps.npz")
    back = read_gap_table(tmp_path / "gaps.npz")
    np.testing.assert_array_equal(back.quantiles_m, table.quantiles_m)
    rng = np.random.default_rng(0)
    draws = np.array([table.draw(rng) for _ in range(2000)])
    assert draws.min() >= 1.0 and draws.max() <= 2.5
    assert abs(np.median(draws) - 1.5) < 0.05
    with pytest.raises(ValueError, match="non-decreasing"):
        GapTable(quantiles_m=np.arange(101)[::-1].astype(float), count=1)


def test_the_shipped_table_holds_kittis_tight_rows():
    t = kitti_gap_table()
    # the full label_2 (7,481 files): 7,330 neighbours in a row, a quarter under 1.6 m
    assert t.count == 7330
    assert 1.5 < t.quantiles_m[25] < 1.6 and 2.8 < t.quantiles_m[50] < 3.0
    assert t.quantiles_m[0] >= 0 and t.quantiles_m[100] <= 10.0


def _parked_gaps(kitti_parking: bool) -> np.ndarray:
    """Bumper gaps between successive parked vehicles of both rows of a few flat worlds."""
    from gadet.datasets.synthetic.scene import make_world
    from gadet.datasets.synthetic.style import kitti_style
    from gadet.datasets.synthetic.terrain import make_terrain

    out = []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        terrain = make_terrain("flat", s_min_m=-450.0, s_max_m=450.0, rng=rng)
        world = make_world(terrain, duration_s=1.0, rng=rng,
                           style=kitti_style(kitti_parking=kitti_parking))
        parked = [a for a in world.actors if a.speed_mps == 0 and a.name in ("Car", "Van")]
        for side in (-1, 1):
            # (centre station, length) of each footprint: the shape's x extent, turned by facing
            row = sorted((a.s0_m + a.facing * (lo[0] + hi[0]) / 2, hi[0] - lo[0])
                         for a in parked if np.sign(a.d_m) == side
                         for lo, hi in [a.shape.bounds()])
            for (cp, lp), (cq, lq) in zip(row[:-1], row[1:], strict=True):
                out.append(cq - cp - (lp + lq) / 2)
    return np.array(out)


def test_kitti_parking_puts_cars_as_close_as_kitti_does():
    slots, kitti = _parked_gaps(False), _parked_gaps(True)
    assert len(slots) > 50 and len(kitti) > 50
    assert kitti.min() >= -1e-6  # parked cars never overlap
    # the slots leave 2 m and more between most cars; KITTI's rows are tighter
    assert np.mean(slots < 1.6) < 0.1
    assert np.mean(kitti < 1.6) > 0.15
