"""Tests of gadet.models.detector: the composed two-stage detector learns a toy scene.

The toy scene is a flat ground plane of points plus box-shaped clusters of car points; it is
encoded here directly (height slices above the known ground, density, a 0.5 m anchor lattice)
so that the detector is tested on its own.
"""

import math

import numpy as np
import pytest
import torch

from gadet.geometry.boxes import iou_bev, points_in_boxes
from gadet.geometry.grid import BevGrid
from gadet.models.batch import Anchors
from gadet.models.detector import Detections, TwoStageDetector
from gadet.models.encoder import BevEncoder
from gadet.models.rpn import RegionProposalNetwork
from gadet.models.second_stage import RoiHeads
from gadet.models.settings import RoiSettings, RpnSettings

GRID = BevGrid(-10, 10, -10, 10, -3, 3, 0.4)
GROUND_Z = -1.7
CAR = (3.9, 1.6, 1.56)


def toy_frame(rng: np.random.Generator, n_cars: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 4): flat ground and ``n_cars`` car-shaped clusters; their boxes (M, 7)."""
    xs = np.arange(-10, 10, 0.25)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    ground = np.stack(
        [gx.ravel(), gy.ravel(), GROUND_Z + rng.normal(0, 0.01, gx.size), np.full(gx.size, 0.3)], 1
    )
    boxes: list[np.ndarray] = []
    while len(boxes) < n_cars:
        b = np.array(
            [
                rng.uniform(-7, 7),
                rng.uniform(-7, 7),
                GROUND_Z + CAR[2] / 2,
                *CAR,
                rng.uniform(-math.pi, math.pi),
            ]
        )
        if all(np.hypot(*(b[:2] - o[:2])) > 5 for o in boxes):
            boxes.append(b)
    boxes_a = np.array(boxes, np.float32)
    clusters = [ground]
    for b in boxes_a:
        u = rng.uniform(-0.5, 0.5, (400, 3)) * b[3:6]
        c, s = math.cos(b[6]), math.sin(b[6])
        clusters.append(
            np.stack(
                [
                    b[0] + u[:, 0] * c - u[:, 1] * s,
                    b[1] + u[:, 0] * s + u[:, 1] * c,
                    b[2] + u[:, 2],
                    np.full(400, 0.8),
                ],
                1,
            )
        )
    pts = np.concatenate(clusters).astype(np.float32)
    under_car = points_in_boxes(pts, boxes_a).any(1) & (pts[:, 2] < GROUND_Z + 0.1)
    return pts[~under_car], boxes_a


def encode(pts: np.ndarray, boxes: np.ndarray) -> dict[str, torch.Tensor]:
    """One frame as the detector's inputs (batch of 1)."""
    nx, ny = GRID.shape
    i, j, inside = GRID.cell_index(pts)
    h = pts[:, 2] - GROUND_Z
    bev = np.zeros((6, nx, ny), np.float32)
    edges = np.linspace(-0.2, 2.3, 6)
    for k in range(5):
        m = inside & (h >= edges[k]) & (h < edges[k + 1])
        np.maximum.at(bev[k], (i[m], j[m]), (h[m] - edges[k]) / (edges[k + 1] - edges[k]))
    count = np.zeros((nx, ny))
    np.add.at(count, (i[inside], j[inside]), 1)
    bev[5] = np.minimum(1, np.log(count + 1) / np.log(16))
    ax = np.arange(GRID.x_min_m + 0.25, GRID.x_max_m, 0.5)
    gx, gy = np.meshgrid(ax, ax, indexing="ij")
    n = gx.size
    anchors = np.concatenate(
        [
            np.stack(
                [
                    gx.ravel(),
                    gy.ravel(),
                    np.full(n, GROUND_Z + CAR[2] / 2),
                    np.full(n, CAR[0]),
                    np.full(n, CAR[1]),
                    np.full(n, CAR[2]),
                    np.full(n, yaw),
                ],
                1,
            )
            for yaw in (0.0, math.pi / 2)
        ]
    ).astype(np.float32)
    return {
        "bev": torch.from_numpy(bev)[None],
        "anchors": Anchors.from_boxes(torch.from_numpy(anchors)[None],
                                      torch.ones(1, len(anchors), dtype=torch.bool)),
        "gt_boxes": torch.from_numpy(boxes)[None],
        "gt_classes": torch.zeros(1, len(boxes), dtype=torch.long),
    }


def tiny_detector(seed: int = 0) -> TwoStageDetector:
    torch.manual_seed(seed)
    return TwoStageDetector(
        BevEncoder(6, widths=(16, 32, 32), convs_per_stage=1, out_channels=16, out_stride=2),
        RegionProposalNetwork(
            RpnSettings(hidden=(64,), batch_size=128, pre_nms_top_n=(512, 256),
                        post_nms_top_n=(64, 32)),
            in_channels=16,
        ),
        RoiHeads(RoiSettings(hidden=(64,), batch_size=64, score_threshold=0.3), num_classes=1,
                 in_channels=16),
        origin_xy_m=(GRID.x_min_m, GRID.y_min_m),
        cell_size_m=GRID.cell_size_m,
    )


def recall_bev(gt: np.ndarray, det: Detections, threshold: float = 0.5) -> float:
    boxes = det.numpy()[0]
    if len(boxes) == 0:
        return 0.0
    return float((iou_bev(gt, boxes).max(axis=1) >= threshold).mean())


def test_overfits_one_frame_to_full_recall():
    pts, boxes = toy_frame(np.random.default_rng(0))
    inputs = encode(pts, boxes)
    model = tiny_detector()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(0)
    recalls = []
    for step in range(1, 121):
        model.train()
        _, losses = model(**inputs, generator=gen)
        opt.zero_grad()
        sum(losses.values()).backward()
        opt.step()
        if step % 30 == 0:
            model.eval()
            with torch.no_grad():
                dets, _ = model(inputs["bev"], inputs["anchors"])
            recalls.append(recall_bev(boxes, dets[0]))
            if recalls[-1] >= 0.9:
                break
    assert recalls[-1] >= 0.9, recalls
    # headings are learned too (direction classifier): every matched box within 0.3 rad
    b = dets[0].numpy()[0]
    best = iou_bev(boxes, b).argmax(axis=1)
    dyaw = np.angle(np.exp(1j * (b[best, 6] - boxes[:, 6])))
    assert np.abs(dyaw).max() < 0.3, dyaw


def test_eval_outputs_are_typed_and_empty_scene_works():
    model = tiny_detector().eval()
    pts, boxes = toy_frame(np.random.default_rng(1), n_cars=1)
    inputs = encode(pts, boxes)
    inputs["anchors"].valid[:] = False
    with torch.no_grad():
        dets, losses = model(inputs["bev"], inputs["anchors"])
    assert losses == {} and len(dets) == 1
    assert dets[0].boxes.shape == (0, 7) and dets[0].labels.dtype == torch.long


def test_training_needs_targets_and_checks_shapes():
    model = tiny_detector()
    inputs = encode(*toy_frame(np.random.default_rng(2), n_cars=1))
    with pytest.raises(ValueError, match="gt_boxes"):
        model(inputs["bev"], inputs["anchors"])
    with pytest.raises(ValueError, match=r"\(B, C, X, Y\)"):
        model(inputs["bev"][0], inputs["anchors"])
