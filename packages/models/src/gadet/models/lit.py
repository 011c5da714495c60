"""The ground-aware detector as a LightningModule (paper, sections 3.2 to 3.4 and 5).

Its ``__init__`` arguments are the model part of the LightningCLI config schema: one frozen
record per part of the network (:mod:`gadet.models.settings`). Its hyperparameters hold them as
plain values (nested dicts of str, int, float and lists), so that ``save_hyperparameters``
writes a checkpoint that loads with ``torch.load(weights_only=True)``, and
``load_from_checkpoint`` rebuilds the records of them. The input settings (grid, classes, anchor
sizes, ground model: the ``transform`` record) come from the data module (the CLI links them at
parse time, so they reach the saved hyperparameters); the export graph
(:mod:`gadet.models.export`) rebuilds the whole encoding from them.

Training: Adam with a step decay (the paper: x0.8 every 30k steps), each loss term logged as
``train/<term>``. Mini-batch sampling draws from a ``torch.Generator`` seeded by
``(seed, global_step, rank)``, so a resumed run draws what the uninterrupted run would have.
Validation logs ``val/recall_bev50`` (the fraction of trained GT boxes matched by a detection at
BEV IoU >= 0.5) and, at the end of each validation, AP with the protocol of the frames' source
(:func:`validation_metrics` names them ``val/<class>/<metric>_<R11|R40>/<level>``):

- KITTI object frames (source ``kitti-object``, with their calibration): the official KITTI
  protocol (:func:`gadet.datasets.evaluation.evaluate_kitti`, strict IoU), on each frame's
  whole ground truth as its shard holds it, converted to the camera frame with its calib;
  difficulties from the GT's 2D box height, occlusion and truncation, DontCare regions from its
  ``dontcare_2d``; the predictions' 2D boxes projected with the calib and clipped to the frame's
  own image. Metrics ``bbox``, ``bev``, ``3d`` and ``aos``, levels ``easy``, ``moderate``,
  ``hard``: ``val/Car/3d_R40/moderate``.
- Any other frames (KITTI raw, synthetic drives): the 360-degree protocol
  (:func:`gadet.datasets.evaluation.evaluate_360`) by distance and by points in the box, e.g.
  ``val/Car/bev@0.7_R40/distance_hard``.
"""

from __future__ import annotations

import math
import os
from typing import Any

import lightning as L
import numpy as np
import torch

from gadet.models import ops
from gadet.models.batch import Batch
from gadet.models.detector import Detections, TwoStageDetector
from gadet.models.encoder import BevEncoder
from gadet.models.rpn import RegionProposalNetwork
from gadet.models.second_stage import RoiHeads
from gadet.models.settings import (
    BackboneSettings,
    OptimizerSettings,
    RoiSettings,
    RpnSettings,
    from_plain,
    to_plain,
)
from gadet.models.transform import TransformSettings

__all__ = ["GroundAwareDetector", "validation_metrics"]
# The KITTI image size of a frame that carries none (width, height), pixels.
_KITTI_IMAGE_SIZE = (1242, 375)
# Logged metric names of the evaluators' metric keys (the rest keep theirs).
_METRIC_NAMES = {"2d": "bbox"}


def load_weights(path: str) -> dict[str, torch.Tensor]:
    """The ``state_dict`` of a gadet checkpoint (``weights_only=True``).

    Raises
    ------
    FileNotFoundError
        Where ``path`` is not a file (naming it).
    ValueError
        Where it holds no ``state_dict`` (naming it).
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such checkpoint (init_from)")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        raise ValueError(f"{path}: not a gadet checkpoint (no state_dict)")
    return ckpt["state_dict"]


class GroundAwareDetector(L.LightningModule):
    """Two-stage ground-aware 3D detector on BEV features.

    Its arguments are one record per part of the network, each a group of the CLI
    (``--model.rpn.batch_size 128``): a stage reads its own record, and each setting has its
    one default (:mod:`gadet.models.settings`). Each may also come as its plain form (a
    mapping of its fields), as a checkpoint's hyperparameters hold it.

    Parameters
    ----------
    transform : TransformSettings
        The network's input: grid, classes and anchor sizes, ground model, anchors and height
        slices (``n_slices + 1`` input channels). Linked from the data module by the CLI; the
        export graph (:mod:`gadet.models.export`) rebuilds the whole encoding from it.
    backbone : BackboneSettings
        The BEV encoder and the crop size of both stages.
    rpn : RpnSettings
        Stage 1.
    roi : RoiSettings
        Stage 2.
    optimizer : OptimizerSettings
        Adam and its step decay.
    seed : int
        Root of the mini-batch sampling randomness.
    init_from : str, optional
        A checkpoint whose weights a new training starts from (its ``state_dict``, loaded with
        ``weights_only=True`` and strict names when ``fit`` starts at step 0), with this
        module's own fresh optimizer and schedule: fine-tuning, where ``fit --ckpt_path``
        would continue the checkpoint's schedule. A resumed run (step > 0) ignores it.
    """

    def __init__(
        self,
        *,
        # frozen records: one shared default instance is safe
        transform: TransformSettings = TransformSettings(),  # noqa: B008
        backbone: BackboneSettings = BackboneSettings(),  # noqa: B008
        rpn: RpnSettings = RpnSettings(),  # noqa: B008
        roi: RoiSettings = RoiSettings(),  # noqa: B008
        optimizer: OptimizerSettings = OptimizerSettings(),  # noqa: B008
        seed: int = 0,
        init_from: str | None = None,
    ) -> None:
        super().__init__()
        try:
            transform = from_plain(TransformSettings, transform)
            backbone = from_plain(BackboneSettings, backbone)
            rpn = from_plain(RpnSettings, rpn)
            roi = from_plain(RoiSettings, roi)
            optimizer = from_plain(OptimizerSettings, optimizer)
        except (TypeError, ValueError) as err:
            raise ValueError(f"GroundAwareDetector: {err}") from None
        self.save_hyperparameters()
        # hparams hold only plain types (checkpoints load with weights_only=True)
        for key in list(self.hparams):
            self.hparams[key] = to_plain(self.hparams[key])
        self.transform_settings = transform
        self.optimizer_settings = optimizer
        self.classes = list(transform.classes)
        grid = transform.grid
        self.model = TwoStageDetector(
            BevEncoder(
                transform.n_channels,
                widths=backbone.widths,
                convs_per_stage=backbone.convs_per_stage,
                out_channels=backbone.feature_channels,
                out_stride=backbone.feature_stride,
            ),
            RegionProposalNetwork(
                rpn, in_channels=backbone.feature_channels, crop_size=backbone.crop_size
            ),
            RoiHeads(
                roi,
                num_classes=len(transform.classes),
                in_channels=backbone.feature_channels,
                crop_size=backbone.crop_size,
            ),
            origin_xy_m=(grid.x_min_m, grid.y_min_m),
            cell_size_m=grid.cell_size_m,
        )
        self._val_records: list[dict[str, np.ndarray]] = []

    # -- helpers --------------------------------------------------------------------------------

    def _generator(self) -> torch.Generator:
        gen = torch.Generator(device=self.device)
        rank = self.global_rank if self._trainer is not None else 0
        gen.manual_seed(
            (int(self.hparams.seed) * 1_000_003 + self.global_step * 101 + rank) % (2**63)
        )
        return gen

    def forward(self, batch: Batch) -> list[Detections]:
        """Detections of every frame of a batch (eval mode)."""
        detections, _ = self.model(batch.bev, batch.anchors)
        return detections

    def transfer_batch_to_device(
        self, batch: Any, device: torch.device, dataloader_idx: int
    ) -> Any:
        if isinstance(batch, Batch):
            return batch.to(device)
        return super().transfer_batch_to_device(batch, device, dataloader_idx)

    # -- steps ----------------------------------------------------------------------------------

    def on_fit_start(self) -> None:
        init = self.hparams.get("init_from")
        if init is not None and self.trainer.global_step == 0:
            try:
                self.load_state_dict(load_weights(init), strict=True)
            except RuntimeError as err:  # names or shapes that differ: another network
                lines = str(err).splitlines()
                first = (lines[1] if len(lines) > 1 else lines[0]).strip().rstrip(".")
                raise ValueError(
                    f"{init}: its weights do not fit this network ({first}); init_from needs "
                    "the network settings it was trained with (--model.backbone.*, classes, "
                    "slices: see its hyper_parameters)") from None

    def training_step(self, batch: Batch, batch_idx: int) -> torch.Tensor:
        _, losses = self.model(
            batch.bev,
            batch.anchors,
            gt_boxes=batch.gt_boxes,
            gt_classes=batch.gt_classes,
            generator=self._generator(),
        )
        loss = torch.stack(list(losses.values())).sum()
        n = len(batch)
        for name, value in losses.items():
            self.log(f"train/{name}", value, batch_size=n)
        self.log("train/loss", loss, batch_size=n, prog_bar=True)
        return loss

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        detections = self(batch)
        matched, total = 0, 0
        for b, det in enumerate(detections):
            real = batch.gt_classes[b] >= 0
            gt = batch.gt_boxes[b][real]
            total += int(gt.shape[0])
            if gt.shape[0] and len(det):
                iou = ops.iou_bev_rotated(gt, det.boxes)
                matched += int((iou.max(dim=1).values >= 0.5).sum())
            info = batch.info[b] if b < len(batch.info) else None
            self._val_records.append(self._record(batch, b, det, info))
        self.log(
            "val/recall_bev50",
            matched / max(total, 1),
            batch_size=max(total, 1),
            sync_dist=True,
            prog_bar=True,
        )

    def _record(self, batch: Batch, b: int, det: Detections, info=None) -> dict[str, Any]:
        real = (batch.gt_classes[b] >= 0).cpu().numpy()
        gt = batch.gt_boxes[b].cpu().numpy()[real]
        gt_cls = batch.gt_classes[b].cpu().numpy()[real]
        points = batch.points[b][batch.points_valid[b]].cpu().numpy()
        boxes, scores, labels = det.numpy()
        return {
            "gt_boxes": gt,
            "gt_classes": gt_cls,
            "points": points,
            "pred_boxes": boxes,
            "pred_scores": scores,
            "pred_labels": labels,
            "info": info,
        }

    def on_validation_epoch_end(self) -> None:
        records, self._val_records = self._val_records, []
        if not records:
            return
        metrics = _evaluate_kitti(records, self.classes)
        if metrics is None:
            metrics = _evaluate_360(records, self.classes)
        for name, value in validation_metrics(metrics).items():
            self.log(f"val/{name}", value, rank_zero_only=True)

    def test_step(self, batch: Batch, batch_idx: int) -> None:
        self.validation_step(batch, batch_idx)

    def on_test_epoch_end(self) -> None:
        self.on_validation_epoch_end()

    def predict_step(
        self, batch: Batch, batch_idx: int, dataloader_idx: int = 0
    ) -> list[Detections]:
        return self(batch)

    # -- optimisation ---------------------------------------------------------------------------

    def configure_optimizers(self):
        opt = self.optimizer_settings
        optimizer = torch.optim.Adam(
            self.parameters(), lr=opt.learning_rate, weight_decay=opt.weight_decay
        )
        scheduler = torch.optim.lr_scheduler.StepLR(
            optimizer, step_size=opt.lr_decay_steps, gamma=opt.lr_decay_gamma
        )
        return {
            "optimizer": optimizer,
            "lr_scheduler": {"scheduler": scheduler, "interval": "step", "frequency": 1},
        }

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # plain dicts only, so that torch.load(weights_only=True) reads the checkpoint
        for key in ("hyper_parameters", "datamodule_hyper_parameters"):
            if key in checkpoint:
                checkpoint[key] = to_plain(dict(checkpoint[key]))


def validation_metrics(metrics) -> dict[str, float]:
    """The finite APs of an evaluation, named ``<class>/<metric>_<R11|R40>/<level>``.

    Parameters
    ----------
    metrics : DetectionMetrics
        Of :func:`~gadet.datasets.evaluation.evaluate_kitti` (metrics ``2d``, named ``bbox``
        here as in OpenPCDet's report, ``bev``, ``3d``, ``aos``; levels ``easy``, ``moderate``,
        ``hard``) or :func:`~gadet.datasets.evaluation.evaluate_360` (``bev@0.7``, ...; the
        distance and points bins).

    Returns
    -------
    dict of str to float
        AP in percent; a metric that was not computed (AOS without orientations) is left out.
    """
    out = {}
    for cls, per_metric in metrics.to_dict().items():
        for metric, per_recall in per_metric.items():
            for recall, per_level in per_recall.items():
                for level, value in per_level.items():
                    if value is not None and math.isfinite(float(value)):
                        name = _METRIC_NAMES.get(metric, metric)
                        out[f"{cls}/{name}_{recall}/{level}"] = float(value)
    return out


def _is_kitti_object(info) -> bool:
    from gadet.datasets.kitti.calib import KittiCalib

    return (info is not None and info.source == "kitti-object"
            and isinstance(info.calib, KittiCalib))


def _kitti_ground_truth(info) -> list:
    """A frame's ground truth as KITTI camera-frame objects, its DontCare regions included."""
    from gadet.datasets.kitti.convert import boxes_lidar_to_camera
    from gadet.datasets.kitti.labels import KittiObject

    objects = []
    if len(info.names):
        location, dimensions, rotation_y = boxes_lidar_to_camera(info.boxes, info.calib)
        for k, name in enumerate(info.names):
            objects.append(KittiObject(
                type=name, truncated=float(info.truncation[k]),
                occluded=int(info.occlusion[k]), alpha=float(info.alpha_rad[k]),
                bbox=np.asarray(info.bbox_2d[k], np.float64), dimensions=dimensions[k],
                location=location[k], rotation_y=float(rotation_y[k]),
            ))
    for region in info.dontcare_2d:  # KITTI's placeholder 3D fields for DontCare
        objects.append(KittiObject(
            type="DontCare", truncated=-1.0, occluded=-1, alpha=-10.0,
            bbox=np.asarray(region, np.float64), dimensions=np.full(3, -1.0),
            location=np.full(3, -1000.0), rotation_y=-10.0,
        ))
    return objects


def _evaluate_kitti(records: list[dict[str, Any]], classes: list[str]):
    """The KITTI protocol's metrics of validation records, or None where it does not apply
    (a frame that is not KITTI object or has no calib, or no trained class it evaluates)."""
    if not all(_is_kitti_object(r["info"]) for r in records):
        return None
    from gadet.datasets.evaluation import evaluate_kitti
    from gadet.datasets.evaluation.kitti import KITTI_EVAL_CLASSES
    from gadet.models.cli import boxes_to_kitti

    known = {c.lower() for c in KITTI_EVAL_CLASSES}
    evaluated = [c for c in classes if c.lower() in known]
    if not evaluated:
        return None
    gt, pred = [], []
    for r in records:
        info = r["info"]
        gt.append(_kitti_ground_truth(info))
        pred.append(boxes_to_kitti(r["pred_boxes"], r["pred_scores"], r["pred_labels"], classes,
                                   info.calib, info.image_size or _KITTI_IMAGE_SIZE))
    return evaluate_kitti(gt, pred, classes=evaluated)


def _evaluate_360(records: list[dict[str, Any]], classes: list[str]):
    """The 360-degree protocol's metrics of validation records (the trained GT in the grid)."""
    from gadet.datasets.evaluation import evaluate_360
    from gadet.geometry.boxes import count_points_in_boxes

    return evaluate_360(
        [r["gt_boxes"] for r in records],
        [[classes[c] for c in r["gt_classes"]] for r in records],
        [count_points_in_boxes(r["points"], r["gt_boxes"]) for r in records],
        [r["pred_boxes"] for r in records],
        [[classes[c] for c in r["pred_labels"]] for r in records],
        [r["pred_scores"] for r in records],
        classes=classes,
    )

