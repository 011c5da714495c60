"""The two-stage ground-aware detector, composed torchvision-style (paper, sections 3.2 to 3.4).

``features = encoder(bev)``; ``proposals, proposal_losses = rpn(...)``;
``detections, detector_losses = roi_heads(...)``. The stages are passed in through the
constructor. The ground enters through the batch: the BEV slices are measured from the ground
model and the anchors' z is the ground height at their centre plus h/2 (see
:mod:`gadet.models.export` for the graph that computes both from raw points).

Shape shorthand: ``B`` frames, ``C`` BEV channels, ``X, Y`` BEV cells, ``A`` anchors, ``M`` GT
boxes, ``K`` detections of one frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from gadet.models.batch import Anchors
from gadet.models.encoder import BevEncoder
from gadet.models.rpn import RegionProposalNetwork
from gadet.models.second_stage import RoiHeads


@dataclass
class Detections:
    """One frame's detections, by descending score.

    Not frozen: Lightning moves prediction outputs between devices by assigning their fields.

    Attributes
    ----------
    boxes : Tensor of shape (K, 7)
        ``[x, y, z, l, w, h, yaw]`` in the lidar frame (centre, metres, radians in [-pi, pi)).
    scores : Tensor of shape (K,)
        Class probability in (0, 1].
    labels : LongTensor of shape (K,)
        Index into the trained classes.
    """

    boxes: torch.Tensor
    scores: torch.Tensor
    labels: torch.Tensor

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    def numpy(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(boxes (K, 7) float32, scores (K,) float32, labels (K,) int64)`` on the CPU."""
        return (
            self.boxes.detach().cpu().numpy().astype(np.float32),
            self.scores.detach().cpu().numpy().astype(np.float32),
            self.labels.detach().cpu().numpy().astype(np.int64),
        )


class TwoStageDetector(nn.Module):
    """BEV encoder, RPN and second stage.

    Parameters
    ----------
    encoder : BevEncoder
    rpn : RegionProposalNetwork
    roi_heads : RoiHeads
    origin_xy_m : (float, float)
        The BEV grid's ``(x_min_m, y_min_m)``.
    cell_size_m : float
        The BEV grid's cell edge; the feature map's cells are ``encoder.out_stride`` times larger.
    """

    def __init__(
        self,
        encoder: BevEncoder,
        rpn: RegionProposalNetwork,
        roi_heads: RoiHeads,
        *,
        origin_xy_m: tuple[float, float],
        cell_size_m: float,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.rpn = rpn
        self.roi_heads = roi_heads
        self.origin_xy_m = (float(origin_xy_m[0]), float(origin_xy_m[1]))
        self.feature_cell_m = float(cell_size_m) * encoder.out_stride

    def forward(
        self,
        bev: torch.Tensor,
        anchors: Anchors,
        *,
        gt_boxes: torch.Tensor | None = None,
        gt_classes: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[list[Detections], dict[str, torch.Tensor]]:
        """Detections in eval mode, losses in training mode.

        Parameters
        ----------
        bev : Tensor of shape (B, C, X, Y)
        anchors : Anchors
            The batch's anchors (:class:`gadet.models.batch.Anchors`, e.g. ``batch.anchors``).
        gt_boxes : Tensor of shape (B, M, 7), optional
            Needed in training.
        gt_classes : LongTensor of shape (B, M), optional
            ``-1`` for padding and untrained classes.
        generator : torch.Generator, optional
            Mini-batch sampling randomness (training).

        Returns
        -------
        detections : list of Detections, length B (empty in training)
        losses : dict of str to scalar Tensor (empty in eval mode)
        """
        if bev.ndim != 4 or not isinstance(anchors, Anchors) or len(anchors) != len(bev):
            raise ValueError(
                f"TwoStageDetector: need bev (B, C, X, Y) and the Anchors of its B frames, got "
                f"bev {tuple(bev.shape)} and {type(anchors).__name__} of "
                f"{len(anchors) if isinstance(anchors, Anchors) else '?'} frames"
            )
        geometry = {"origin_xy_m": self.origin_xy_m, "cell_size_m": self.feature_cell_m}
        targets = {"gt_boxes": gt_boxes, "gt_classes": gt_classes, "generator": generator}
        features = self.encoder(bev)
        proposals, proposal_losses = self.rpn(features, anchors, **geometry, **targets)
        raw, detector_losses = self.roi_heads(features, proposals, **geometry, **targets)
        detections = [Detections(boxes=b, scores=s, labels=c) for b, s, c in raw]
        return detections, {**proposal_losses, **detector_losses}
