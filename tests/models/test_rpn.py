"""Tests of gadet.models.rpn: target matching, sampling, proposal selection, losses."""

import math

import torch

from gadet.models import ops
from gadet.models.batch import Anchors
from gadet.models.encoder import BevEncoder
from gadet.models.rpn import (
    IGNORED,
    NEGATIVE,
    POSITIVE,
    RegionProposalNetwork,
    match_labels,
    sample_labels,
)
from gadet.models.settings import RpnSettings


def test_match_labels_thresholds_best_match_and_ignored_gt():
    iou = torch.tensor(
        [
            [0.7, 0.0, 0.0],  # positive for gt 0
            [0.4, 0.0, 0.0],  # between: ignored
            [0.1, 0.0, 0.0],  # negative
            [0.0, 0.2, 0.0],  # gt 1's best anchor: positive despite 0.2
            [0.0, 0.0, 0.35],  # overlaps an ignored gt: ignored, not negative
        ]
    )
    labels, matched = match_labels(
        iou, torch.tensor([False, False, True]), positive_iou=0.5, negative_iou=0.3
    )
    assert labels.tolist() == [POSITIVE, IGNORED, NEGATIVE, POSITIVE, IGNORED]
    assert matched[0] == 0 and matched[3] == 1


def test_match_labels_without_gt_is_all_negative():
    labels, _ = match_labels(
        torch.zeros(4, 0), torch.zeros(0, dtype=torch.bool), positive_iou=0.5, negative_iou=0.3
    )
    assert labels.tolist() == [NEGATIVE] * 4


def test_sample_labels_respects_fraction_and_is_seeded():
    labels = torch.tensor([POSITIVE] * 10 + [NEGATIVE] * 100 + [IGNORED] * 5)
    pos, neg = sample_labels(
        labels, batch_size=16, positive_fraction=0.25, generator=torch.Generator().manual_seed(0)
    )
    assert len(pos) == 4 and len(neg) == 12
    assert (labels[pos] == POSITIVE).all() and (labels[neg] == NEGATIVE).all()
    pos2, neg2 = sample_labels(
        labels, batch_size=16, positive_fraction=0.25, generator=torch.Generator().manual_seed(0)
    )
    assert torch.equal(pos, pos2) and torch.equal(neg, neg2)


def _lattice(n: int = 8) -> torch.Tensor:
    xy = torch.stack(
        torch.meshgrid(torch.arange(n) * 0.5 - 2, torch.arange(n) * 0.5 - 2, indexing="ij"), -1
    ).reshape(-1, 2)
    rows = []
    for yaw in (0.0, math.pi / 2):
        size = torch.tensor([3.9, 1.6, 1.56, yaw]).expand(len(xy), 4)
        rows.append(torch.cat([xy, torch.full((len(xy), 1), -0.9), size], 1))
    return torch.cat(rows)


def test_select_keeps_best_and_suppresses_overlaps():
    rpn = RegionProposalNetwork(
        RpnSettings(hidden=(8,), post_nms_top_n=(10, 5), nms_iou=0.5), in_channels=4
    ).eval()
    anchors_aa = ops.boxes_to_axis_aligned(_lattice())
    logits = torch.linspace(0, 1, len(anchors_aa))
    valid = torch.ones(len(anchors_aa), dtype=torch.bool)
    valid[-1] = False
    p = rpn.select(anchors_aa, logits, torch.zeros(len(anchors_aa), 6), valid, training=False)
    assert p.boxes_aa.shape == (5, 6)
    # the best valid anchor is the second-to-last; invalid ones never come out
    torch.testing.assert_close(p.boxes_aa[0], anchors_aa[-2])
    assert (p.scores[:-1] >= p.scores[1:]).all()
    iou = ops.iou_axis_aligned_bev(p.boxes_aa[p.valid], p.boxes_aa[p.valid])
    assert (iou.fill_diagonal_(0) <= 0.5).all()


def test_forward_losses_and_empty_scene():
    torch.manual_seed(0)
    enc = BevEncoder(6, widths=(8, 8), convs_per_stage=1, out_channels=8, out_stride=2)
    rpn = RegionProposalNetwork(RpnSettings(hidden=(16,), batch_size=32), in_channels=8)
    bev = torch.rand(2, 6, 20, 20)
    anchors = _lattice()[None].repeat(2, 1, 1)
    valid = torch.ones(anchors.shape[:2], dtype=torch.bool)
    valid[1, ::2] = False
    gt = torch.zeros(2, 1, 7)
    gt[0, 0] = torch.tensor([0.0, 0.0, -0.9, 3.9, 1.6, 1.56, 0.1])
    gt_cls = torch.tensor([[0], [-1]])  # frame 1 has only padding
    feats = enc(bev)
    props, losses = rpn(
        feats,
        Anchors.from_boxes(anchors, valid),
        origin_xy_m=(-4.0, -4.0),
        cell_size_m=0.8,
        gt_boxes=gt,
        gt_classes=gt_cls,
        generator=torch.Generator().manual_seed(1),
    )
    assert set(losses) == {"rpn_objectness", "rpn_offsets"}
    assert all(torch.isfinite(v) for v in losses.values()) and losses["rpn_offsets"] > 0
    sum(losses.values()).backward()
    assert enc.stages[0][0][0].weight.grad.abs().sum() > 0
    assert len(props) == 2 and props[0].boxes_aa.shape[1] == 6
    rpn.eval()
    none_valid = torch.zeros_like(valid)
    props, losses = rpn(
        feats.detach(), Anchors.from_boxes(anchors, none_valid), origin_xy_m=(-4.0, -4.0),
        cell_size_m=0.8,
    )
    assert losses == {} and [len(p.scores) for p in props] == [0, 0]
