"""gadet.datasets.plots: the pictures are written, sized, and refuse mismatched inputs."""

from __future__ import annotations

import numpy as np
import pytest

from gadet.datasets.plots import plot_anchors, plot_detections

EXTENT = ((-10.0, 10.0), (-5.0, 5.0))


def png_size(path):
    """(width, height) from the PNG header."""
    data = path.read_bytes()[:24]
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_plot_anchors_writes_a_png(tmp_path):
    rng = np.random.default_rng(0)
    points = rng.uniform([-10, -5, -2, 0], [10, 5, 0, 1], (500, 4)).astype(np.float32)
    xs, ys = np.meshgrid(np.arange(-9.75, 10, 0.5), np.arange(-4.75, 5, 0.5), indexing="ij")
    n = xs.size
    boxes = np.column_stack([np.repeat(xs.ravel(), 2), np.repeat(ys.ravel(), 2),
                             np.full(2 * n, -0.9), np.full(2 * n, 3.9), np.full(2 * n, 1.6),
                             np.full(2 * n, 1.56), np.tile([0.0, np.pi / 2], n)])
    keep = rng.random(2 * n) < 0.5
    out = plot_anchors(points, boxes, keep, tmp_path / "a" / "anchors.png", extent=EXTENT,
                       title="t", dpi=50)
    assert out.is_file() and out.parent.name == "a"
    w, h = png_size(out)
    assert 300 <= w <= 500 and h > 150  # 8 in wide at 50 dpi
    with pytest.raises(ValueError, match="keep must have shape"):
        plot_anchors(points, boxes, keep[:-1], tmp_path / "b.png", extent=EXTENT)


def test_plot_detections_writes_a_png_and_checks_scores(tmp_path):
    points = np.zeros((10, 4), np.float32)
    gt = np.array([[0.0, 0.0, -1.0, 3.9, 1.6, 1.56, 0.3]])
    out = plot_detections(points, gt, gt + 0.1, [0.8], tmp_path / "d.png", extent=EXTENT, dpi=50)
    assert png_size(out)[0] == 400
    empty = plot_detections(points, np.zeros((0, 7)), np.zeros((0, 7)), [], tmp_path / "e.png",
                            extent=EXTENT, dpi=50)
    assert empty.is_file()
    with pytest.raises(ValueError, match="1 boxes but"):
        plot_detections(points, gt, gt, [0.5, 0.6], tmp_path / "f.png", extent=EXTENT)


def test_plot_ground_bev_writes_both_panels(tmp_path):
    from gadet.datasets.plots import plot_ground_bev

    rng = np.random.default_rng(1)
    ground = np.column_stack([rng.uniform(0, 40, (4000, 2)) - [0, 20],
                              np.full(4000, -1.7), np.zeros(4000)])
    box = np.array([[10.0, 0.0, -0.92, 3.9, 1.6, 1.56, 0.0]])
    car = np.column_stack([rng.uniform([8.2, -0.7, -1.5], [11.8, 0.7, -0.2], (200, 3)),
                           np.zeros(200)])
    out = plot_ground_bev(np.concatenate([ground, car]).astype(np.float32), tmp_path / "g.png",
                          boxes=box, dpi=40)
    assert png_size(out)[0] == 11 * 40  # two panels side by side, 11 in wide
