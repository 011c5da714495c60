"""Stage 2, the box refinement network (paper, sections 3.3 and 3.4; AVOD's second stage).

The proposals' footprints are cropped from the same feature map as in stage 1 (S x S x C,
bilinear). Fully connected layers give the class (with a background class 0), a 7-DoF
regression ``{x, y, z, l, w, h, yaw}`` of the box relative to its proposal, and a direction
logit pair. yaw is regressed as (cos, sin) of the doubled yaw with a weighted L1 loss (the weight,
``yaw_loss_weight``, is a parameter: the paper found it mattered) and the direction classifier
(cross-entropy) picks front from back (see :func:`gadet.models.ops.encode_boxes`). Rotated BEV NMS
per class cleans the output.

Targets: a proposal whose BEV IoU with an ortho-snapped GT box is >= ``foreground_iou`` takes
that box's class; < ``background_iou`` it is background; in between it is ignored. In training the
GT boxes themselves are added to the proposals (so positives exist from the first step), and a
mini-batch is sampled per frame.

Shape shorthand: ``B`` frames; ``P`` proposals of one frame; ``M`` GT boxes; ``D`` detections of
one frame; ``n`` trained classes.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from gadet.models import ops
from gadet.models.rpn import Proposals, match_labels, mlp, sample_labels
from gadet.models.settings import RoiSettings


class RoiHeads(nn.Module):
    """Stage 2: class, 7-DoF box and direction of every proposal, then rotated BEV NMS.

    Parameters
    ----------
    settings : RoiSettings
        Its layers, targets, sampling, loss weights, score threshold and NMS.
    num_classes : int
        ``n``, without the background.
    in_channels, crop_size : int
        ``C`` of the feature map and the crop size S (the backbone's, shared with stage 1).
    """

    def __init__(
        self,
        settings: RoiSettings | None = None,
        *,
        num_classes: int,
        in_channels: int = 32,
        crop_size: int = 7,
    ) -> None:
        super().__init__()
        if num_classes < 1:
            raise ValueError(f"RoiHeads: num_classes must be >= 1, got {num_classes}")
        st = RoiSettings() if settings is None else settings
        self.settings = st
        self.num_classes = num_classes
        self.crop_size = crop_size
        self.trunk = mlp(crop_size * crop_size * in_channels, st.hidden)
        width = st.hidden[-1] if st.hidden else crop_size * crop_size * in_channels
        self.classifier = nn.Linear(width, num_classes + 1)
        self.regressor = nn.Linear(width, 8)
        self.direction = nn.Linear(width, 2)
        nn.init.normal_(self.regressor.weight, std=0.001)
        nn.init.zeros_(self.regressor.bias)

    def predict_raw(
        self,
        features: torch.Tensor,
        proposals_aa: torch.Tensor,
        *,
        origin_xy_m: tuple[float, float],
        cell_size_m: float,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Class logits (P, n + 1), box deltas (P, 8) and direction logits (P, 2) of one frame."""
        crops = ops.crop_bev_axis_aligned(
            features,
            proposals_aa,
            origin_xy_m=origin_xy_m,
            cell_size_m=cell_size_m,
            size=self.crop_size,
        )
        h = self.trunk(crops)
        return self.classifier(h), self.regressor(h), self.direction(h)

    def postprocess(
        self,
        class_logits: torch.Tensor,
        deltas: torch.Tensor,
        direction_logits: torch.Tensor,
        proposals_aa: torch.Tensor,
        valid: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Decode, threshold and NMS one frame; fixed-size output.

        Returns
        -------
        boxes : Tensor of shape (D, 7)
        scores : Tensor of shape (D,)
        labels : LongTensor of shape (D,)
            Class index (0-based, without background).
        keep : BoolTensor of shape (D,)
            Real detections come first, by score; False marks empty slots.
        """
        st = self.settings
        p = proposals_aa.shape[0]
        n = self.num_classes
        boxes = ops.decode_boxes(deltas, direction_logits, proposals_aa)  # (P, 7)
        probs = torch.softmax(class_logits, dim=1)[:, 1:]  # (P, n)
        # (P, n) -> (P * n,): one candidate per proposal and class
        scores = probs.reshape(-1)
        labels = torch.arange(n, device=probs.device).repeat(p)
        cand_ok = (scores > st.score_threshold) & valid.repeat_interleave(n)
        if torch.compiler.is_exporting():
            masked = torch.where(cand_ok, scores, torch.full_like(scores, float("-inf")))
            top_scores, top_idx = torch.topk(masked, min(st.pre_nms_top_n, masked.shape[0]))
        else:  # the same candidates, without computing the empty slots
            ok_idx = torch.nonzero(cand_ok).flatten()
            top_scores, top = torch.topk(scores[ok_idx], min(st.pre_nms_top_n, ok_idx.shape[0]))
            top_idx = ok_idx[top]
        top_boxes = boxes[top_idx // n]
        top_labels = labels[top_idx]
        iou = ops.iou_bev_rotated(top_boxes, top_boxes)
        iou = torch.where(top_labels[:, None] == top_labels[None, :], iou, torch.zeros_like(iou))
        keep = ops.greedy_nms_from_iou(iou, st.nms_iou) & torch.isfinite(top_scores)
        order = torch.argsort((~keep).to(torch.int8), stable=True)
        order = order[: min(st.detections_per_frame, order.shape[0])]
        return top_boxes[order], top_scores[order], top_labels[order], keep[order]

    def forward(
        self,
        features: torch.Tensor,
        proposals: list[Proposals],
        *,
        origin_xy_m: tuple[float, float],
        cell_size_m: float,
        gt_boxes: torch.Tensor | None = None,
        gt_classes: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]], dict[str, torch.Tensor]]:
        """Detections (in eval mode) and losses (in training).

        Parameters
        ----------
        features : Tensor of shape (B, C, X', Y')
        proposals : list of Proposals, length B
        gt_boxes : Tensor of shape (B, M, 7), optional
        gt_classes : LongTensor of shape (B, M), optional
            ``-1`` for padding and untrained classes.
        generator : torch.Generator, optional

        Returns
        -------
        detections : list of (boxes (D, 7), scores (D,), labels (D,)), length B
            Empty in training.
        losses : dict
            ``roi_class``, ``roi_box``, ``roi_yaw``, ``roi_direction`` in training.
        """
        st = self.settings
        geometry = {"origin_xy_m": origin_xy_m, "cell_size_m": cell_size_m}
        if not self.training:
            detections = []
            for b, prop in enumerate(proposals):
                cls, deltas, dirs = self.predict_raw(features[b : b + 1], prop.boxes_aa, **geometry)
                boxes, scores, labels, keep = self.postprocess(
                    cls, deltas, dirs, prop.boxes_aa, prop.valid
                )
                detections.append((boxes[keep], scores[keep], labels[keep]))
            return detections, {}
        if gt_boxes is None or gt_classes is None:
            raise ValueError("RoiHeads: training needs gt_boxes and gt_classes")
        cls_logits, cls_targets, box_pred, box_target, dir_logits, dir_target = (
            [],
            [],
            [],
            [],
            [],
            [],
        )
        for b, prop in enumerate(proposals):
            real = gt_classes[b] >= 0
            keep_gt = real | (gt_boxes[b, :, 3:6].abs().sum(dim=1) > 0)
            gt_b, gt_cls = gt_boxes[b][keep_gt], gt_classes[b][keep_gt]
            gt_aa = ops.boxes_to_axis_aligned(gt_b)
            boxes_aa = torch.cat([prop.boxes_aa.detach(), gt_aa[gt_cls >= 0]])
            iou = ops.iou_axis_aligned_bev(boxes_aa, gt_aa)
            labels, matched = match_labels(
                iou,
                gt_cls < 0,
                positive_iou=st.foreground_iou,
                negative_iou=st.background_iou,
                best_match_positive=False,
            )
            pos, neg = sample_labels(
                labels,
                batch_size=st.batch_size,
                positive_fraction=st.positive_fraction,
                generator=generator,
            )
            sampled = torch.cat([pos, neg])
            cls, deltas, dirs = self.predict_raw(features[b : b + 1], boxes_aa[sampled], **geometry)
            target = torch.zeros(len(sampled), dtype=torch.long, device=cls.device)
            if len(pos):
                target[: len(pos)] = gt_cls[matched[pos]] + 1
                t_deltas, t_dir = ops.encode_boxes(gt_b[matched[pos]], boxes_aa[pos])
                box_target.append(t_deltas)
                dir_target.append(t_dir)
                box_pred.append(deltas[: len(pos)])
                dir_logits.append(dirs[: len(pos)])
            cls_logits.append(cls)
            cls_targets.append(target)
        zero = features.sum() * 0
        cls_all = torch.cat(cls_logits)
        loss_cls = F.cross_entropy(cls_all, torch.cat(cls_targets)) if cls_all.numel() else zero
        if box_pred:
            pred, target = torch.cat(box_pred), torch.cat(box_target)
            n_pos = pred.shape[0]
            loss_box = (
                F.smooth_l1_loss(pred[:, :6], target[:, :6], beta=1 / 9, reduction="sum") / n_pos
            )
            loss_yaw = F.l1_loss(pred[:, 6:], target[:, 6:], reduction="sum") / n_pos
            loss_dir = F.cross_entropy(torch.cat(dir_logits), torch.cat(dir_target))
        else:
            loss_box = loss_yaw = loss_dir = zero
        return [], {
            "roi_class": loss_cls,
            "roi_box": st.regression_weight * loss_box,
            "roi_yaw": st.yaw_loss_weight * loss_yaw,
            "roi_direction": st.direction_loss_weight * loss_dir,
        }
