"""The whole inference as one exported graph, points to boxes (paper, sections 3.1 to 3.4).

:class:`DetectorGraph` is torchvision's composition of an input transform and a detector:

1. :class:`~gadet.models.transform.GroundAwareTransform`, the torch twin of the data pipeline's
   :class:`~gadet.models.data.FrameEncoder` for the same
   :class:`~gadet.models.transform.TransformSettings`: the ground model, the BEV input and the
   pruned anchors;
2. the detector: the BEV encoder, stage 1 (crops of the unpruned anchors, objectness, BEV NMS),
   stage 2 (crops of the proposals, class, 7-DoF box, direction) and the rotated BEV NMS.

:func:`export_detector` exports it with :func:`torch.export.export` (the number of points N is a
dynamic dimension) and saves it; :func:`load_exported` loads it back as an
:class:`ExportedDetector` that returns :class:`~gadet.models.detector.Detections`.

The graph stays exportable without data-dependent Python control flow: the unpruned anchors
are gathered with ``torch.nonzero`` (an unbacked size, which ``torch.export`` supports) and
padded with ``pre_nms_top_n`` empty slots so that the top-k has a fixed size; the proposals and
the detections are fixed-size with a ``valid`` mask; the greedy NMS is a ``while_loop``
(:func:`gadet.models.ops.greedy_nms_from_iou`).

Shape shorthand: ``N`` points, ``A`` anchors, ``P`` proposals, ``D`` detection slots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import torch
from torch import nn

from gadet.models import ops
from gadet.models.detector import Detections, TwoStageDetector
from gadet.models.transform import GroundAwareTransform

__all__ = [
    "DetectorGraph",
    "ExportedDetector",
    "GraphOutput",
    "export_detector",
    "export_program",
    "load_exported",
]

@dataclass(frozen=True)
class GraphOutput:
    """The graph's fixed-size output for one frame.

    Attributes
    ----------
    boxes : Tensor of shape (D, 7)
        ``[x, y, z, l, w, h, yaw]``, lidar frame, metres and radians.
    scores : Tensor of shape (D,)
    labels : LongTensor of shape (D,)
    valid : BoolTensor of shape (D,)
        The real detections come first, by descending score; False marks empty slots.
    """

    boxes: torch.Tensor
    scores: torch.Tensor
    labels: torch.Tensor
    valid: torch.Tensor

    def detections(self) -> Detections:
        """The valid slots as :class:`~gadet.models.detector.Detections`."""
        v = self.valid
        return Detections(boxes=self.boxes[v], scores=self.scores[v], labels=self.labels[v])


class DetectorGraph(nn.Module):
    """Raw points (N, 4) to detections, ground model included, as one graph.

    torchvision's composition: ``transform`` makes the detector's input of the raw points,
    ``detector`` finds the boxes. Build it with :meth:`from_lightning` from a trained
    :class:`~gadet.models.lit.GroundAwareDetector`, or directly.

    Parameters
    ----------
    transform : GroundAwareTransform
        The input transform, of the data's :class:`~gadet.models.transform.TransformSettings`.
    detector : TwoStageDetector
        Its encoder, RPN and second stage; used in eval mode.
    """

    def __init__(self, transform: GroundAwareTransform, detector: TwoStageDetector) -> None:
        super().__init__()
        first_conv = detector.encoder.stages[0][0][0]  # stage 0, layer 0, its Conv2d
        if first_conv.in_channels != transform.settings.n_channels:
            raise ValueError(
                f"DetectorGraph: the detector takes {first_conv.in_channels} BEV channels, the "
                f"transform makes {transform.settings.n_channels} (n_slices + 1)"
            )
        self.transform = transform
        self.detector = detector.eval()

    @classmethod
    def from_lightning(cls, model, *, seed: int | None = None, **changes) -> DetectorGraph:
        """The graph of a :class:`~gadet.models.lit.GroundAwareDetector`: its input settings
        (``model.transform_settings``, the data's) and its network.

        ``changes`` are :class:`~gadet.models.transform.TransformSettings` fields to change
        (``window_m``, ``min_points`` and ``prune`` name ``ground_window_m``,
        ``anchor_min_points`` and ``anchor_prune``). ``seed`` (default: the model's) seeds the
        plane's hypothesis draws.
        """
        settings = model.transform_settings.replace(**changes)
        seed = int(model.hparams.get("seed", 0)) if seed is None else int(seed)
        return cls(GroundAwareTransform(settings, seed=seed), model.model)

    # -- 1 to 3. the input transform (its stages: self.transform.ground_heights, ...) ---------

    def encode(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """BEV input (C, X, Y), anchors (A, 7) and their keep mask (A,) of one frame."""
        return self.transform(points)

    # -- 4. the detector -----------------------------------------------------------------------

    def propose(self, features: torch.Tensor, anchors: torch.Tensor, keep: torch.Tensor):
        """Stage "RPN": proposals (fixed P, with ``valid``) of the unpruned anchors."""
        det = self.detector
        rpn = det.rpn
        geometry = {"origin_xy_m": det.origin_xy_m, "cell_size_m": det.feature_cell_m}
        # the unpruned anchors, padded with pre_n empty slots (a fixed top-k size)
        pre_n = rpn.settings.pre_nms_top_n[1]
        fmap = rpn.bottleneck(features).contiguous(memory_format=torch.channels_last)
        idx = torch.nonzero(keep).flatten()
        anchors_aa = ops.boxes_to_axis_aligned(anchors[idx])
        logits, deltas = rpn.score(fmap, anchors_aa, **geometry)
        pad_boxes = anchors_aa.new_zeros(pre_n, 6)
        pad_boxes[:, 3:] = 1.0  # unit boxes at the origin: finite codes, masked out below
        anchors_aa = torch.cat([anchors_aa, pad_boxes])
        logits = torch.cat([logits, logits.new_full((pre_n,), -math.inf)])
        deltas = torch.cat([deltas, deltas.new_zeros(pre_n, 6)])
        return rpn.select(anchors_aa, logits, deltas, torch.isfinite(logits), training=False)

    def refine(self, features: torch.Tensor, proposals) -> tuple[torch.Tensor, ...]:
        """Stage "stage 2": class logits, box deltas and direction logits of the proposals."""
        det = self.detector
        geometry = {"origin_xy_m": det.origin_xy_m, "cell_size_m": det.feature_cell_m}
        return det.roi_heads.predict_raw(features, proposals.boxes_aa, **geometry)

    def suppress(self, raw: tuple[torch.Tensor, ...], proposals) -> tuple[torch.Tensor, ...]:
        """Stage "NMS": decode, threshold and rotated BEV NMS (fixed D, with ``valid``)."""
        cls, deltas, dirs = raw
        return self.detector.roi_heads.postprocess(
            cls, deltas, dirs, proposals.boxes_aa, proposals.valid
        )

    def forward(
        self, points: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Detections of one frame.

        Parameters
        ----------
        points : Tensor of shape (N, 4)
            ``[x, y, z, intensity]`` in the lidar frame (any N >= 0 in eager mode; the exported
            graph's minimum is its export's).

        Returns
        -------
        boxes (D, 7), scores (D,), labels (D,), valid (D,)
            As :class:`GraphOutput` (a tuple, so that the exported graph's output is plain).
        """
        bev, anchors, keep = self.encode(points)
        features = self.detector.encoder(bev[None])
        proposals = self.propose(features, anchors, keep)
        return self.suppress(self.refine(features, proposals), proposals)

    def detect(self, points: torch.Tensor) -> Detections:
        """Eager-mode detections of one frame (checks its input)."""
        _check_points(points)
        with torch.no_grad():
            return GraphOutput(*self(points)).detections()


def _check_points(points: torch.Tensor) -> None:
    if not isinstance(points, torch.Tensor) or points.dim() != 2 or points.shape[1] != 4:
        shape = tuple(points.shape) if hasattr(points, "shape") else type(points)
        raise ValueError(f"expected points as a Tensor of shape (N, 4), got {shape}")


class ExportedDetector:
    """A loaded exported graph: points (N, 4) to :class:`~gadet.models.detector.Detections`."""

    def __init__(self, program: torch.export.ExportedProgram) -> None:
        self.program = program
        self._module = program.module()

    def raw(self, points: torch.Tensor) -> GraphOutput:
        """The graph's fixed-size output."""
        _check_points(points)
        with torch.no_grad():
            return GraphOutput(*self._module(points.to(torch.float32)))

    def __call__(self, points: torch.Tensor) -> Detections:
        return self.raw(points).detections()


def export_program(
    model, example_points: torch.Tensor, *, min_points: int = 16, **settings
) -> torch.export.ExportedProgram:
    """``torch.export`` the whole inference of a detector, with a dynamic number of points.

    Parameters
    ----------
    model : GroundAwareDetector or DetectorGraph
    example_points : Tensor of shape (N, 4)
        A frame to trace with; N becomes a dynamic dimension.
    min_points : int
        The smallest N the exported graph accepts.
    settings :
        Passed to :meth:`DetectorGraph.from_lightning`.
    """
    _check_points(example_points)
    if example_points.shape[0] < min_points:
        raise ValueError(
            f"export_detector: the example frame needs >= {min_points} points, "
            f"got {example_points.shape[0]}"
        )
    graph = model if isinstance(model, DetectorGraph) else DetectorGraph.from_lightning(
        model, **settings
    )
    graph = graph.eval()
    n = torch.export.Dim("n_points", min=min_points)
    with torch.no_grad():
        return torch.export.export(
            graph, (example_points.to(torch.float32),), dynamic_shapes=({0: n},)
        )


def export_detector(
    model, example_points: torch.Tensor, path: str | PathLike, *, min_points: int = 16,
    **settings,
) -> Path:
    """Export the whole inference of a trained detector (:func:`export_program`) and save it.

    Parameters
    ----------
    model : GroundAwareDetector or DetectorGraph
    example_points : Tensor of shape (N, 4)
    path : str or PathLike
        Where to save the program (``torch.export.save``; ``.pt2`` by convention).
    min_points, settings :
        As :func:`export_program`.

    Returns
    -------
    Path
    """
    program = export_program(model, example_points, min_points=min_points, **settings)
    path = Path(path)
    torch.export.save(program, path)
    return path


def load_exported(path: str | PathLike) -> ExportedDetector:
    """Load what :func:`export_detector` saved."""
    return ExportedDetector(torch.export.load(Path(path)))
