"""Tests of gadet.models.second_stage.RoiHeads: decoding, NMS, losses."""

import math
from dataclasses import replace

import torch

from gadet.models import ops
from gadet.models.rpn import Proposals
from gadet.models.second_stage import RoiHeads
from gadet.models.settings import RoiSettings


def test_postprocess_decodes_thresholds_and_suppresses():
    heads = RoiHeads(
        RoiSettings(hidden=(8,), score_threshold=0.3, nms_iou=0.1), num_classes=2, in_channels=4
    ).eval()
    props = torch.tensor([[0.0, 0, -1, 4, 2, 1.5], [0.2, 0, -1, 4, 2, 1.5], [5, 5, -1, 1, 1, 1.7]])
    # proposal 0: class 0 (p~0.88); proposal 1 overlaps it with a lower class-0 score;
    # proposal 2: class 1; its class-0 score is below the threshold
    logits = torch.tensor([[0.0, 2.0, -9], [0.0, 1.0, -9], [0.0, -9, 1.5]])
    heading = torch.tensor([0.3, 0.3, -2.0])
    gt = torch.cat([props[:, :3], props[:, 3:6], heading[:, None]], 1)
    gt[2, 3:5] = torch.tensor([1.0, 1.0])
    deltas, direction = ops.encode_boxes(gt, props)
    dirs = torch.nn.functional.one_hot(direction, 2).float() * 5
    boxes, scores, labels, keep = heads.postprocess(
        logits, deltas, dirs, props, torch.ones(3, dtype=torch.bool)
    )
    boxes, scores, labels = boxes[keep], scores[keep], labels[keep]
    assert labels.tolist() == [0, 1]
    torch.testing.assert_close(scores, torch.softmax(logits, 1)[[0, 2], [1, 2]])
    torch.testing.assert_close(boxes[:, 6], heading[[0, 2]], atol=1e-5, rtol=0)
    torch.testing.assert_close(boxes[0, :6], gt[0, :6], atol=1e-5, rtol=0)


def test_training_losses_are_finite_and_reach_all_terms():
    torch.manual_seed(0)
    heads = RoiHeads(
        RoiSettings(hidden=(8,), batch_size=16, yaw_loss_weight=3.0), num_classes=1, in_channels=4
    )
    feats = torch.rand(1, 4, 10, 10, requires_grad=True)
    gt = torch.tensor([[[0.0, 0.0, -1.0, 3.9, 1.6, 1.5, math.pi / 3]]])
    props = [
        Proposals(
            torch.tensor([[3.0, 3.0, -1, 4, 2, 1.5]]), torch.tensor([0.9]), torch.tensor([True])
        )
    ]
    _, losses = heads(
        feats,
        props,
        origin_xy_m=(-4, -4),
        cell_size_m=0.8,
        gt_boxes=gt,
        gt_classes=torch.tensor([[0]]),
        generator=torch.Generator().manual_seed(0),
    )
    assert set(losses) == {"roi_class", "roi_box", "roi_yaw", "roi_direction"}
    assert all(torch.isfinite(v) and v > 0 for v in losses.values())
    sum(losses.values()).backward()
    assert feats.grad.abs().sum() > 0
    # the yaw weight scales the yaw term only
    heads.settings = replace(heads.settings, yaw_loss_weight=1.0)
    _, l1 = heads(
        feats,
        props,
        origin_xy_m=(-4, -4),
        cell_size_m=0.8,
        gt_boxes=gt,
        gt_classes=torch.tensor([[0]]),
        generator=torch.Generator().manual_seed(0),
    )
    torch.testing.assert_close(losses["roi_yaw"], 3 * l1["roi_yaw"])
    torch.testing.assert_close(losses["roi_box"], l1["roi_box"])


def test_eval_with_no_proposals_gives_no_detections():
    heads = RoiHeads(RoiSettings(hidden=(8,)), num_classes=1, in_channels=4).eval()
    props = [Proposals(torch.zeros(0, 6), torch.zeros(0), torch.zeros(0, dtype=torch.bool))]
    dets, losses = heads(torch.rand(1, 4, 10, 10), props, origin_xy_m=(0, 0), cell_size_m=1.0)
    assert losses == {} and dets[0][0].shape == (0, 7)
