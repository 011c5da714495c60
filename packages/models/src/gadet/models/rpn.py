"""Stage 1, the region proposal network (paper, section 3.2; AVOD's RPN).

Each unpruned anchor's BEV footprint is cropped from the feature map and resized to S x S x C
(bilinear ``grid_sample``); fully connected layers give an objectness logit and six box offsets.
Anchors are axis-aligned (yaw 0 or pi/2), so the RPN works in the axis-aligned box format of
:mod:`gadet.models.ops`: GT boxes are ortho-snapped (rotated to the nearest multiple of pi/2, as
AVOD does) for matching and for the offsets, and proposals are axis-aligned boxes. Crops are
taken in the lidar axes (rows along x), so the offsets' axes are the crop's.

Targets: BEV IoU >= ``positive_iou`` (0.5) with a GT box is positive, < ``negative_iou`` (0.3)
negative, in between ignored; the best anchor of each GT box is positive too (so small or
rotated boxes are never unmatched). A mini-batch of anchors is sampled per frame. In training all
anchors are scored without gradient to make the proposals, and only the sampled mini-batch is
scored again with gradient for the loss: the proposals do not back-propagate anyway.

Shape shorthand: ``B`` frames; ``A`` anchors per frame; ``K`` scored anchors of one frame;
``M`` GT boxes (padded); ``P`` proposals of one frame.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from gadet.models import ops
from gadet.models.batch import Anchors
from gadet.models.settings import RpnSettings

#: Anchors scored at once from which the crops are split across the intra-op threads.
_PARALLEL_CROPS = 2048

# Anchor labels
NEGATIVE = 0
POSITIVE = 1
IGNORED = -1


@dataclass
class Proposals:
    """One frame's proposals, by descending objectness.

    Attributes
    ----------
    boxes_aa : Tensor of shape (P, 6)
        Axis-aligned boxes ``[x, y, z, dx, dy, dz]``.
    scores : Tensor of shape (P,)
        Objectness probability.
    valid : BoolTensor of shape (P,)
        All True in eager mode; in the exported graph (fixed P) False marks empty slots.
    """

    boxes_aa: torch.Tensor
    scores: torch.Tensor
    valid: torch.Tensor


def mlp(in_features: int, hidden: tuple[int, ...]) -> nn.Sequential:
    """Fully connected layers with ReLU (the shared trunk of a head)."""
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_features, h), nn.ReLU(inplace=True)]
        in_features = h
    return nn.Sequential(*layers)


def sample_labels(
    labels: torch.Tensor,
    *,
    batch_size: int,
    positive_fraction: float,
    generator: torch.Generator | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """A random mini-batch of positive and negative indices.

    Parameters
    ----------
    labels : LongTensor of shape (K,)
        ``POSITIVE``, ``NEGATIVE`` or ``IGNORED``.
    batch_size : int
        At most this many in all; positives fill up to ``positive_fraction`` of it, negatives
        the rest.
    generator : torch.Generator, optional
        The randomness.

    Returns
    -------
    positive, negative : LongTensor
        Indices into ``labels``.
    """
    pos = torch.nonzero(labels == POSITIVE).flatten()
    neg = torch.nonzero(labels == NEGATIVE).flatten()
    n_pos = min(len(pos), int(batch_size * positive_fraction))
    n_neg = min(len(neg), batch_size - n_pos)
    pos = pos[torch.randperm(len(pos), generator=generator, device=labels.device)[:n_pos]]
    neg = neg[torch.randperm(len(neg), generator=generator, device=labels.device)[:n_neg]]
    return pos, neg


def match_labels(
    iou: torch.Tensor,
    gt_ignored: torch.Tensor,
    *,
    positive_iou: float,
    negative_iou: float,
    best_match_positive: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Label anchors (or proposals) by their IoU with the GT boxes.

    Parameters
    ----------
    iou : Tensor of shape (K, M)
    gt_ignored : BoolTensor of shape (M,)
        GT boxes of untrained classes: overlapping them never makes a negative or a positive.
    best_match_positive : bool
        Also mark each trained GT box's best anchor positive (when its IoU is > 0).

    Returns
    -------
    labels : LongTensor of shape (K,)
    matched : LongTensor of shape (K,)
        The best trained GT box of each anchor (0 when there is none; read it only for positives).
    """
    k = iou.shape[0]
    labels = torch.full((k,), NEGATIVE, dtype=torch.long, device=iou.device)
    if iou.shape[1] == 0:
        return labels, torch.zeros(k, dtype=torch.long, device=iou.device)
    trained = iou.masked_fill(gt_ignored[None, :], -1.0)
    best, matched = trained.max(dim=1)
    labels[best >= negative_iou] = IGNORED
    labels[best >= positive_iou] = POSITIVE
    if gt_ignored.any():
        near_ignored = iou[:, gt_ignored].max(dim=1).values >= negative_iou
        labels[near_ignored & (labels == NEGATIVE)] = IGNORED
    if best_match_positive:
        best_per_gt = trained.max(dim=0).values  # (M,)
        is_best = (
            (trained == best_per_gt[None, :]) & (best_per_gt[None, :] > 0) & ~gt_ignored[None, :]
        )
        anchor_is_best = is_best.any(dim=1)
        labels[anchor_is_best] = POSITIVE
        # such an anchor regresses towards the GT box it is best for
        matched = torch.where(anchor_is_best, is_best.to(torch.long).argmax(dim=1), matched)
    return labels, matched


class RegionProposalNetwork(nn.Module):
    """Stage 1: objectness and offsets of every unpruned anchor, then BEV NMS.

    Parameters
    ----------
    settings : RpnSettings
        Its layers, targets, sampling, proposal counts, NMS and loss weight.
    in_channels : int
        ``C`` of the feature map.
    crop_size : int
        ``S`` (7 in the paper; the backbone's, shared with stage 2).
    chunk_size : int
        Anchors cropped and scored at a time: bounds memory, changes no result.
    """

    def __init__(
        self,
        settings: RpnSettings | None = None,
        *,
        in_channels: int = 32,
        crop_size: int = 7,
        chunk_size: int = 16384,
    ) -> None:
        super().__init__()
        st = RpnSettings() if settings is None else settings
        self.settings = st
        self.crop_size = crop_size
        self.chunk_size = chunk_size
        self.bottleneck = (
            nn.Identity()
            if st.crop_channels is None
            else nn.Conv2d(in_channels, st.crop_channels, 1)
        )
        c = in_channels if st.crop_channels is None else st.crop_channels
        self.trunk = mlp(crop_size * crop_size * c, st.hidden)
        width = st.hidden[-1] if st.hidden else crop_size * crop_size * c
        self.objectness = nn.Linear(width, 1)
        self.offsets = nn.Linear(width, 6)
        nn.init.normal_(self.offsets.weight, std=0.001)
        nn.init.zeros_(self.offsets.bias)

    def score(
        self,
        features: torch.Tensor,
        anchors_aa: torch.Tensor,
        *,
        origin_xy_m: tuple[float, float],
        cell_size_m: float,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits (K,) and offsets (K, 6) of anchors (K, 6) on one frame's map (1, C, X', Y')."""
        # an exported graph has an unbacked K (the unpruned anchors): one chunk, no Python loop
        if torch.compiler.is_exporting():
            return self._score_chunk(features, anchors_aa, origin_xy_m, cell_size_m)
        logits, deltas = [], []
        for start in range(0, max(anchors_aa.shape[0], 1), self.chunk_size):
            chunk = anchors_aa[start : start + self.chunk_size]
            chunk_logits, chunk_deltas = self._score_chunk(
                features, chunk, origin_xy_m, cell_size_m
            )
            logits.append(chunk_logits)
            deltas.append(chunk_deltas)
        return torch.cat(logits), torch.cat(deltas)

    def _score_chunk(
        self,
        features: torch.Tensor,
        anchors_aa: torch.Tensor,
        origin_xy_m: tuple[float, float],
        cell_size_m: float,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        geometry = {"origin_xy_m": origin_xy_m, "cell_size_m": cell_size_m, "size": self.crop_size}
        # one grid_sample batch entry per thread (ops.crop_bev_axis_aligned_parts): not in an
        # exported graph, whose anchor count is symbolic, nor for the mini-batch scored with grad
        if torch.compiler.is_exporting() or anchors_aa.shape[0] < _PARALLEL_CROPS:
            h = self.trunk(ops.crop_bev_axis_aligned(features, anchors_aa, **geometry))
        else:
            parts = ops.crop_bev_axis_aligned_parts(
                features, anchors_aa, parts=torch.get_num_threads(), **geometry
            )
            h = torch.cat([self.trunk(crops) for crops in parts])
        return self.objectness(h)[:, 0], self.offsets(h)

    def select(
        self,
        anchors_aa: torch.Tensor,
        logits: torch.Tensor,
        deltas: torch.Tensor,
        valid: torch.Tensor,
        *,
        training: bool,
    ) -> Proposals:
        """Top anchors, decoded, BEV NMS, top proposals; fixed-size (see ``Proposals.valid``).

        Parameters
        ----------
        anchors_aa : Tensor of shape (K, 6)
        logits : Tensor of shape (K,)
        deltas : Tensor of shape (K, 6)
        valid : BoolTensor of shape (K,)
            Anchors that may be proposed (the unpruned ones).
        """
        st = self.settings
        pre_n = st.pre_nms_top_n[0 if training else 1]
        post_n = st.post_nms_top_n[0 if training else 1]
        masked = torch.where(valid, logits, torch.full_like(logits, float("-inf")))
        top_logits, top_idx = torch.topk(masked, min(pre_n, masked.shape[0]))
        boxes = ops.decode_axis_aligned(deltas[top_idx], anchors_aa[top_idx])
        keep = ops.greedy_nms_from_iou(ops.iou_axis_aligned_bev(boxes, boxes), st.nms_iou)
        keep = keep & torch.isfinite(top_logits)
        # kept boxes first, by score (topk sorted them), then the rest
        order = torch.argsort((~keep).to(torch.int8), stable=True)[: min(post_n, keep.shape[0])]
        return Proposals(
            boxes_aa=boxes[order], scores=torch.sigmoid(top_logits[order]), valid=keep[order]
        )

    def forward(
        self,
        features: torch.Tensor,
        anchors: Anchors,
        *,
        origin_xy_m: tuple[float, float],
        cell_size_m: float,
        gt_boxes: torch.Tensor | None = None,
        gt_classes: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[list[Proposals], dict[str, torch.Tensor]]:
        """Proposals and (in training) losses.

        Parameters
        ----------
        features : Tensor of shape (B, C, X', Y')
            The feature map (channels_last).
        anchors : Anchors
            The batch's anchors; only the unpruned ones (``anchors.valid``) are scored.
        origin_xy_m, cell_size_m :
            Where the feature map lies (see :func:`gadet.models.ops.crop_bev`).
        gt_boxes : Tensor of shape (B, M, 7), optional
            Needed in training.
        gt_classes : LongTensor of shape (B, M), optional
            ``-1`` for padding and untrained classes.
        generator : torch.Generator, optional
            The mini-batch sampling randomness.

        Returns
        -------
        proposals : list of Proposals, length B
            Trimmed to the valid ones.
        losses : dict
            ``rpn_objectness`` and ``rpn_offsets`` in training, empty otherwise.
        """
        training = self.training
        st = self.settings
        if training and (gt_boxes is None or gt_classes is None):
            raise ValueError("RegionProposalNetwork: training needs gt_boxes and gt_classes")
        geometry = {"origin_xy_m": origin_xy_m, "cell_size_m": cell_size_m}
        features = self.bottleneck(features).contiguous(memory_format=torch.channels_last)
        proposals = []
        obj_logits, obj_targets, reg_pred, reg_target = [], [], [], []
        for b in range(features.shape[0]):
            fmap = features[b : b + 1]
            idx = torch.nonzero(anchors.valid[b]).flatten()
            anchors_aa = ops.boxes_to_axis_aligned(anchors.boxes(b, idx))
            grad_off = torch.no_grad() if training else contextlib.nullcontext()
            with grad_off:
                logits, deltas = self.score(fmap, anchors_aa, **geometry)
                p = self.select(
                    anchors_aa,
                    logits,
                    deltas,
                    torch.ones_like(logits, dtype=torch.bool),
                    training=training,
                )
            proposals.append(Proposals(p.boxes_aa[p.valid], p.scores[p.valid], p.valid[p.valid]))
            if not training:
                continue
            real = gt_classes[b] >= 0
            keep_gt = real | (gt_boxes[b, :, 3:6].abs().sum(dim=1) > 0)  # drop padding rows
            gt_b = gt_boxes[b][keep_gt]
            gt_aa = ops.boxes_to_axis_aligned(gt_b)
            iou = ops.iou_axis_aligned_bev(anchors_aa, gt_aa)
            labels, matched = match_labels(
                iou, ~real[keep_gt], positive_iou=st.positive_iou, negative_iou=st.negative_iou
            )
            pos, neg = sample_labels(
                labels,
                batch_size=st.batch_size,
                positive_fraction=st.positive_fraction,
                generator=generator,
            )
            sampled = torch.cat([pos, neg])
            s_logits, s_deltas = self.score(fmap, anchors_aa[sampled], **geometry)
            obj_logits.append(s_logits)
            obj_targets.append((labels[sampled] == POSITIVE).to(s_logits.dtype))
            reg_pred.append(s_deltas[: len(pos)])
            reg_target.append(ops.encode_axis_aligned(gt_aa[matched[pos]], anchors_aa[pos]))
        if not training:
            return proposals, {}
        obj_logits_t = torch.cat(obj_logits)
        n_pos = sum(len(r) for r in reg_pred)
        loss_obj = (
            F.binary_cross_entropy_with_logits(obj_logits_t, torch.cat(obj_targets))
            if obj_logits_t.numel()
            else features.sum() * 0
        )
        loss_reg = (
            F.smooth_l1_loss(
                torch.cat(reg_pred), torch.cat(reg_target), beta=1 / 9, reduction="sum"
            )
            / max(n_pos, 1)
            if n_pos
            else features.sum() * 0
        )
        return proposals, {
            "rpn_objectness": loss_obj,
            "rpn_offsets": st.regression_weight * loss_reg,
        }
