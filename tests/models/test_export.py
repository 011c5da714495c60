"""Tests of gadet.models.export: the whole inference from points to boxes as one exported graph.

The frames are synthetic: a sloped, bumpy ground with an unobserved patch (so the surface fill
matters) and car-shaped clusters on it, over a 20 x 20 m region at 0.4 m. The detector is
small and untrained, with a zero score threshold so that every frame has detections to compare.
"""

import math

import numpy as np
import pytest
import torch

from gadet.geometry.grid import BevGrid
from gadet.models.data import FrameEncoder, collate
from gadet.models.export import (
    DetectorGraph,
    ExportedDetector,
    GraphOutput,
    export_detector,
    export_program,
    load_exported,
)
from gadet.models.lit import GroundAwareDetector
from gadet.models.settings import BackboneSettings, RoiSettings, RpnSettings
from gadet.models.transform import TransformSettings
from gadet.models.twins import point_cells_torch

CAR = (3.9, 1.6, 1.56)
GRID = BevGrid(-10, 10, -10, 10, -3, 3, 0.4)
TRANSFORM = TransformSettings(grid=GRID, classes=("Car",), anchor_sizes={"Car": CAR},
                              ground_window_m=2.0)
NETWORK = {
    "backbone": BackboneSettings(widths=(8, 16, 16), convs_per_stage=1, feature_channels=8),
    "rpn": RpnSettings(hidden=(32,), pre_nms_top_n=(256, 128), post_nms_top_n=(32, 16)),
    "roi": RoiSettings(hidden=(32,), score_threshold=0.0, nms_iou=0.1),
}


def ground_z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return -1.7 + 0.04 * x + 0.2 * np.exp(-((x + 4) ** 2 + (y - 3) ** 2) / 8)


def frame(seed: int, n_cars: int = 3, spacing_m: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 4) and car boxes (M, 7) of one synthetic frame."""
    rng = np.random.default_rng(seed)
    xs = np.arange(-10, 10, spacing_m) + rng.uniform(0, spacing_m)
    gx, gy = (a.ravel() for a in np.meshgrid(xs, xs, indexing="ij"))
    seen = ~((np.abs(gx - 3) < 3.5) & (np.abs(gy + 4) < 2.5))  # an unobserved patch
    gx, gy = gx[seen], gy[seen]
    pts = [np.stack([gx, gy, ground_z(gx, gy) + rng.normal(0, 0.01, gx.size),
                     np.full(gx.size, 0.3)], 1)]
    boxes = []
    while len(boxes) < n_cars:
        x, y = rng.uniform(-7, 7, 2)
        if all(math.hypot(x - b[0], y - b[1]) > 5 for b in boxes):
            boxes.append([x, y, ground_z(x, y) + CAR[2] / 2, *CAR, rng.uniform(-math.pi, math.pi)])
    boxes_a = np.array(boxes, np.float32)
    for b in boxes_a:
        u = rng.uniform(-0.5, 0.5, (300, 3)) * b[3:6]
        u[:, 2] = np.abs(u[:, 2])
        c, s = math.cos(b[6]), math.sin(b[6])
        pts.append(np.stack([b[0] + u[:, 0] * c - u[:, 1] * s, b[1] + u[:, 0] * s + u[:, 1] * c,
                             b[2] + u[:, 2], np.full(300, 0.8)], 1))
    return np.concatenate(pts).astype(np.float32), boxes_a


def detector(ground: str) -> GroundAwareDetector:
    torch.manual_seed(0)
    return GroundAwareDetector(transform=TRANSFORM.replace(ground=ground), **NETWORK).eval()


def encoder(ground: str) -> FrameEncoder:
    return FrameEncoder(grid=GRID, classes=["Car"], anchor_sizes={"Car": CAR}, ground=ground,
                        window_m=2.0)


def same_detections(a: GraphOutput, b: GraphOutput, atol: float = 1e-5) -> int:
    """Assert the valid detections agree; their number."""
    assert int(a.valid.sum()) == int(b.valid.sum())
    da, db = a.detections(), b.detections()
    torch.testing.assert_close(da.boxes, db.boxes, rtol=0, atol=atol)
    torch.testing.assert_close(da.scores, db.scores, rtol=0, atol=atol)
    assert torch.equal(da.labels, db.labels)
    return len(da)


def test_graph_encodes_as_the_data_pipeline_and_detects_as_the_detector():
    model = detector("surface")
    graph = DetectorGraph.from_lightning(model)
    pts, boxes = frame(0)
    ref = encoder("surface").encode(pts, boxes, ["Car"] * len(boxes))
    with torch.no_grad():
        bev, anchors, keep = graph.encode(torch.from_numpy(pts))
    # the torch ground surface, its nearest-cell fill, the slices and the pruning: bit for bit
    assert bev.shape == (6, 50, 50) and anchors.shape == ref.anchors.shape == (3200, 7)
    np.testing.assert_array_equal(bev.numpy(), ref.bev)
    np.testing.assert_array_equal(keep.numpy(), ref.anchor_valid)
    assert 0 < keep.sum() < len(keep)
    np.testing.assert_array_equal(anchors.numpy()[keep.numpy()], ref.anchors[ref.anchor_valid])
    # anchors in the unobserved patch need the fill: z follows the nearby ground there
    patch = (np.abs(ref.anchors[:, 0] - 3) < 3.3) & (np.abs(ref.anchors[:, 1] + 4) < 2.3)
    assert (patch & ref.anchor_valid).any() and (patch & ~ref.anchor_valid).any()

    batch = collate([ref])
    with torch.no_grad():
        eager, _ = model.model(batch.bev, batch.anchors)
    mine = graph.detect(torch.from_numpy(pts))
    assert len(mine) > 0
    torch.testing.assert_close(mine.boxes, eager[0].boxes, rtol=0, atol=1e-5)
    torch.testing.assert_close(mine.scores, eager[0].scores, rtol=0, atol=1e-5)


def test_exported_surface_graph_equals_eager_on_another_n(tmp_path):
    model = detector("surface")
    graph = DetectorGraph.from_lightning(model)
    example = torch.from_numpy(frame(1)[0])
    path = export_detector(model, example, tmp_path / "detector.pt2")
    assert path.is_file()
    exported = load_exported(path)
    assert isinstance(exported, ExportedDetector)
    for points in (example, torch.from_numpy(frame(2, n_cars=2, spacing_m=0.3)[0])):
        with torch.no_grad():
            eager = GraphOutput(*graph(points))
        assert same_detections(exported.raw(points), eager) > 0
    other = torch.from_numpy(frame(2, n_cars=2, spacing_m=0.3)[0])
    assert other.shape[0] != example.shape[0]  # the dynamic N
    dets = exported(other)
    assert dets.boxes.shape[1] == 7 and dets.labels.dtype == torch.long
    assert torch.all(dets.scores[:-1] >= dets.scores[1:])


def test_exported_plane_graph_equals_eager_and_fits_the_pipelines_plane():
    model = detector("plane")
    graph = DetectorGraph.from_lightning(model)
    pts, _ = frame(3)
    enc = encoder("plane")
    plane = enc.ground_model(enc.crop_points(pts))
    points = torch.from_numpy(pts)
    _, inside = point_cells_torch(points, GRID)
    a, b, c, d = graph.transform.plane(points, inside).tolist()
    # another RANSAC draw of the same plane: heights within 2 cm over the region
    corners = np.array([[-10, -10], [-10, 10], [10, -10], [10, 10], [0, 0]], np.float64)
    mine = -(a * corners[:, 0] + b * corners[:, 1] + d) / c
    np.testing.assert_allclose(mine, plane.height_at(corners), atol=0.02)

    exported = ExportedDetector(export_program(model, points))  # saving is tested above
    smaller = points[: points.shape[0] * 3 // 4]
    for p in (points, smaller):
        with torch.no_grad():
            eager = GraphOutput(*graph(p))
        assert same_detections(exported.raw(p), eager) > 0


@pytest.mark.parametrize("ground", ["surface", "plane"])
def test_empty_and_ground_only_frames(ground):
    graph = DetectorGraph.from_lightning(detector(ground))
    empty = graph.detect(torch.zeros(0, 4))
    assert empty.boxes.shape == (0, 7) and empty.scores.shape == (0,)
    pts, _ = frame(4, n_cars=0)
    with torch.no_grad():
        bev, anchors, keep = graph.encode(torch.from_numpy(pts))
    assert torch.isfinite(anchors).all() and torch.isfinite(bev).all()
    # the kept anchors' bottoms rest on the ground (away from the unobserved patch, where the
    # surface is the nearest seen cell's). The surface is the lowest ground within the min
    # filter's window (1 m each way): at most about 0.1 m lower where slope and bump add up
    # (0.04 + 0.06 per metre); one plane cannot follow the 0.2 m bump
    x, y = anchors[:, 0].numpy(), anchors[:, 1].numpy()
    seen = keep.numpy() & ~((np.abs(x - 3) < 4) & (np.abs(y + 4) < 3))
    bottom = (anchors[:, 2] - anchors[:, 5] / 2).numpy()
    tol = 0.12 if ground == "surface" else 0.3
    assert seen.sum() > 1000
    assert np.abs(bottom - ground_z(x, y))[seen].max() < tol


def test_inputs_are_checked():
    graph = DetectorGraph.from_lightning(detector("surface"))
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        graph.detect(torch.zeros(10, 3))
    with pytest.raises(ValueError, match="16 points"):
        export_detector(graph, torch.zeros(3, 4), "unused.pt2")


def test_non_ground_pruning_matches_the_pipeline_and_drops_bare_road():
    """prune="non_ground": the graph keeps exactly the anchors FrameEncoder keeps, and those are
    the anchors whose footprint holds a point above the ground (the cars), not bare road."""
    pts, boxes = frame(0)
    graph = DetectorGraph.from_lightning(detector("surface"), prune="non_ground")
    enc = FrameEncoder(grid=GRID, classes=["Car"], anchor_sizes={"Car": CAR}, ground="surface",
                       window_m=2.0, prune="non_ground")
    ref = enc.encode(pts, boxes, ["Car"] * len(boxes))
    every = encoder("surface").encode(pts, boxes, ["Car"] * len(boxes))
    with torch.no_grad():
        _, anchors, keep = graph.encode(torch.from_numpy(pts))
    np.testing.assert_array_equal(keep.numpy(), ref.anchor_valid)
    # fewer anchors than counting every point, and every kept one is a kept one of "all"
    assert 0 < ref.anchor_valid.sum() < every.anchor_valid.sum()
    assert not (ref.anchor_valid & ~every.anchor_valid).any()
    # each car's centre anchors survive (their footprint holds the car's points)
    for b in boxes:
        near = np.hypot(ref.anchors[:, 0] - b[0], ref.anchors[:, 1] - b[1]) < 0.5
        assert ref.anchor_valid[near].any()
    with pytest.raises(ValueError, match="prune must be"):
        FrameEncoder(grid=GRID, classes=["Car"], anchor_sizes={"Car": CAR}, prune="some")
