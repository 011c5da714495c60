"""The KITTI size table shipped with the synthetic world, against the real labels."""

from __future__ import annotations

import numpy as np
import pytest

from gadet.datasets.errors import DataFormatError
from gadet.datasets.synthetic.kitti_shapes import kitti_vehicle
from gadet.datasets.synthetic.kitti_sizes import (
    MAX_ROWS,
    SIZE_CLASSES,
    TABLE_PATH,
    derive_size_table,
    kitti_size_table,
    label_files,
    parse_label_sizes,
)
from gadet.datasets.synthetic.scene import BOX_MARGIN_M

# the complete label set's counts (../shared/data/README.md)
COUNTS = {"Car": 28_742, "Van": 2_914, "Truck": 1_094, "Pedestrian": 4_487, "Cyclist": 1_627}


def test_shipped_table_holds_the_label_facts():
    table = kitti_size_table()
    assert table.names == SIZE_CLASSES
    assert dict(zip(table.names, table.counts.tolist(), strict=True)) == COUNTS
    np.testing.assert_allclose(table.medians_m[0], [3.88, 1.63, 1.50], atol=0.005)
    for name, rows in zip(table.names, table.rows_cm, strict=True):
        assert rows.dtype == np.uint16 and rows.shape == (min(COUNTS[name], MAX_ROWS), 3)
        # the rows are a fair sample: their medians sit near the whole class's
        np.testing.assert_allclose(np.median(table.rows_m(name), 0),
                                   table.medians_m[table.names.index(name)], atol=0.05)
    assert TABLE_PATH.stat().st_size < 200_000


@pytest.mark.slow
def test_table_rederived_from_the_labels(kitti_labels_calib):
    derived = derive_size_table(label_files(kitti_labels_calib / "label_2"))
    shipped = kitti_size_table()
    np.testing.assert_array_equal(derived.counts, shipped.counts)
    np.testing.assert_array_equal(derived.medians_m, shipped.medians_m)
    for a, b in zip(derived.rows_cm, shipped.rows_cm, strict=True):
        np.testing.assert_array_equal(a, b)


def test_draw_keeps_rows_joint():
    table = kitti_size_table()
    rng = np.random.default_rng(0)
    rows = {tuple(r) for r in table.rows_m("Car").round(2)}
    for _ in range(50):
        assert tuple(np.round(table.draw("Car", rng), 2)) in rows
    with pytest.raises(ValueError, match="Tram"):
        table.draw("Tram", rng)


def test_vehicle_label_box_has_the_drawn_size():
    table = kitti_size_table()
    for name in ("Car", "Van"):
        # the same generator state: the shape draws its size first
        l, w, h = table.draw(name, np.random.default_rng(3))
        shape = kitti_vehicle(name, table, np.random.default_rng(3), semantic=10,
                              margin_m=BOX_MARGIN_M)
        lo, hi = shape.bounds()
        np.testing.assert_allclose(hi - lo + BOX_MARGIN_M * np.array([2, 2, 1]), [l, w, h],
                                   atol=1e-9)


def test_label_parsing():
    text = ("Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n"
            "\nPedestrian 0.00 0 0.21 423.17 173.67 433.17 224.03 1.87 0.50 0.90 -5.9 1.8 13.5 "
            "0.2 0.99\n")
    assert parse_label_sizes(text) == [("Car", (3.64, 1.67, 1.65)),
                                       ("Pedestrian", (0.9, 0.5, 1.87))]
    with pytest.raises(DataFormatError, match=r"x\.txt:2: expected 15"):
        parse_label_sizes("Car 0 0 0 0 0 0 0 1 1 1 0 0 0 0\nCar 1 2\n", path="x.txt")
    with pytest.raises(DataFormatError, match="h w l must be numbers"):
        parse_label_sizes("Car 0 0 0 0 0 0 0 a 1 1 0 0 0 0\n", path="x.txt")
