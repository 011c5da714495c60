"""The batch that the data module yields and the detector consumes.

Shape shorthand:

- ``B``: frames in the batch.
- ``C``: BEV feature channels (height slices + density).
- ``X, Y``: BEV cells along x and along y (:attr:`gadet.geometry.grid.BevGrid.shape`).
- ``A``: anchors per frame. Anchors sit on a fixed BEV lattice, so every frame has the same ``A``;
  only their z and their pruning mask differ from frame to frame.
- ``M``: the most GT boxes in any frame of the batch (rows past a frame's count are padding).
- ``N``: the most points in any frame of the batch (padding as for ``M``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch


@dataclass
class Batch:
    """A collated batch of encoded frames.

    Attributes
    ----------
    bev : FloatTensor of shape (B, C, X, Y)
        BEV features: height slices measured from the ground model, then density.
    ground_height : FloatTensor of shape (B, X, Y)
        The ground model's height per cell in metres (the filled ground surface, or the plane).
    anchors : FloatTensor of shape (B, A, 7)
        Anchor boxes ``[x, y, z, l, w, h, yaw]`` with z from the ground model.
    anchor_valid : BoolTensor of shape (B, A)
        True where the anchor survived the integral-image pruning.
    anchor_class : LongTensor of shape (B, A)
        The class index whose size the anchor has.
    gt_boxes : FloatTensor of shape (B, M, 7)
        Ground-truth boxes; padding rows are zero.
    gt_classes : LongTensor of shape (B, M)
        Class index of each GT box; ``-1`` for padding and for boxes of classes not trained.
    points : FloatTensor of shape (B, N, 4)
        The (augmented) points, zero-padded.
    points_valid : BoolTensor of shape (B, N)
        True for real points.
    frame_ids : list of str, length B
        ``source/drive/frame_id`` of each frame, for writing predictions.
    """

    bev: torch.Tensor
    ground_height: torch.Tensor
    anchors: torch.Tensor
    anchor_valid: torch.Tensor
    anchor_class: torch.Tensor
    gt_boxes: torch.Tensor
    gt_classes: torch.Tensor
    points: torch.Tensor
    points_valid: torch.Tensor
    frame_ids: list[str]

    def to(self, device: torch.device | str) -> Batch:
        """The batch with every tensor on ``device``."""
        moved = {}
        for f in fields(self):
            v = getattr(self, f.name)
            moved[f.name] = v.to(device) if isinstance(v, torch.Tensor) else v
        return Batch(**moved)

    def __len__(self) -> int:
        return self.bev.shape[0]
