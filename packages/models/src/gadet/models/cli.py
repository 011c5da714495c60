"""The LightningCLI of the detector: fit, validate, test and predict (paper, section 5).

Configured by stackable YAML files (``--config configs/data/x.yaml --config configs/model/y.yaml
...``); ``--print_config`` prints the merged result. The data module's grid, classes, anchor sizes
and ground settings are linked to the model at parse time, so they are written into the
checkpoint's hyperparameters and cannot disagree.

``predict`` writes, per frame, through :class:`KittiPredictionWriter`:

- ``<output_dir>/<source>/<drive>/label_2/<frame_id>.txt``: KITTI label lines with the score as
  the 16th column (camera frame), written by :func:`gadet.datasets.kitti.labels.write_label`;
- ``<output_dir>/<source>/<drive>/boxes_lidar/<frame_id>.npy``: float32 (K, 9)
  ``[x, y, z, l, w, h, yaw, score, class_index]`` in the lidar frame;
- ``<output_dir>/<source>/<drive>/calib/<frame_id>.txt``: the calibration used, when the frame's
  own was not found under ``calib_dir`` (an identity-like default: the camera at the lidar,
  looking along +x).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from lightning.pytorch.callbacks import BasePredictionWriter
from lightning.pytorch.cli import LightningCLI

from gadet.models.detector import Detections

__all__ = ["GadetCLI", "KittiPredictionWriter", "default_calib", "main", "LINKED_DATA_ARGUMENTS"]

# Data-module arguments that the model takes too; linked at parse time.
LINKED_DATA_ARGUMENTS = (
    "classes",
    "anchor_sizes",
    "x_range_m",
    "y_range_m",
    "z_range_m",
    "cell_size_m",
    "ground",
    "ground_window_m",
    "anchor_stride_m",
    "anchor_min_points",
    "anchor_prune",
)


def default_calib(image_size: tuple[int, int] = (1242, 375)):
    """An identity-like KITTI calibration: rectified camera at the lidar origin, along +x.

    ``Tr_velo_to_cam`` only permutes the axes (camera x = -lidar y, y = -lidar z, z = lidar x),
    ``R0_rect`` is the identity and the cameras share a pinhole with a 90 degree horizontal field
    of view centred in an image of ``image_size`` (width, height) pixels.
    """
    from gadet.datasets.kitti.calib import KittiCalib

    w, h = image_size
    f = w / 2.0
    p = np.array([[f, 0.0, w / 2.0, 0.0], [0.0, f, h / 2.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    tr = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    return KittiCalib(
        P0=p, P1=p.copy(), P2=p.copy(), P3=p.copy(), R0_rect=np.eye(3), Tr_velo_to_cam=tr
    )


def split_frame_key(frame_key: str) -> tuple[str, str, str]:
    """``source/drive/frame_id`` -> its three parts (missing leading parts become ``unknown``)."""
    parts = frame_key.split("/")
    parts = ["unknown"] * max(0, 3 - len(parts)) + parts
    return parts[0], "/".join(parts[1:-1]), parts[-1]


def detections_to_kitti(
    detections: Detections, class_names: Sequence[str], calib, image_size: tuple[int, int]
) -> list:
    """KITTI objects (with scores) of one frame's lidar-frame detections.

    Parameters
    ----------
    detections : Detections
    class_names : sequence of str
        Name of each class index.
    calib : KittiCalib
    image_size : (width, height)
        For the 2D boxes.

    Returns
    -------
    list of KittiObject
    """
    from gadet.datasets.kitti.convert import box_to_2d, boxes_lidar_to_camera
    from gadet.datasets.kitti.labels import KittiObject

    boxes, scores, labels = detections.numpy()
    if len(boxes) == 0:
        return []
    location, dimensions, rotation_y = boxes_lidar_to_camera(boxes, calib)
    bbox = box_to_2d(boxes, calib, image_size)
    objects = []
    for k in range(len(boxes)):
        alpha = rotation_y[k] - math.atan2(location[k, 0], location[k, 2])
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        objects.append(
            KittiObject(
                type=class_names[int(labels[k])],
                truncated=-1.0,
                occluded=-1,
                alpha=float(alpha),
                bbox=bbox[k].astype(np.float64),
                dimensions=dimensions[k],
                location=location[k],
                rotation_y=float(rotation_y[k]),
                score=float(scores[k]),
            )
        )
    return objects


class KittiPredictionWriter(BasePredictionWriter):
    """Write each predicted frame as KITTI ``label_2`` (with scores) plus lidar-frame boxes.

    Parameters
    ----------
    output_dir : str or None
        Where to write; nothing is written when None.
    calib_dir : str or None
        A folder of KITTI calib files ``<frame_id>.txt``; a frame without one gets
        :func:`default_calib`, written beside its labels.
    image_size : [width, height]
        Image size for the 2D boxes, pixels (KITTI: 1242 x 375).
    """

    def __init__(
        self,
        output_dir: str | None = None,
        calib_dir: str | None = None,
        image_size: list[int] = [1242, 375],  # noqa: B006 - copied, never changed
    ) -> None:
        super().__init__(write_interval="batch")
        self.output_dir = None if output_dir is None else Path(output_dir)
        self.calib_dir = None if calib_dir is None else Path(calib_dir)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.written: list[Path] = []

    def write_on_batch_end(
        self, trainer, pl_module, prediction, batch_indices, batch, batch_idx, dataloader_idx
    ) -> None:
        if self.output_dir is None:
            return
        from gadet.datasets.kitti.calib import read_calib, write_calib
        from gadet.datasets.kitti.labels import write_label

        names = list(pl_module.hparams.classes)
        for frame_key, det in zip(batch.frame_ids, prediction, strict=True):
            source, drive, frame_id = split_frame_key(frame_key)
            root = self.output_dir / source / drive
            for sub in ("label_2", "boxes_lidar"):
                (root / sub).mkdir(parents=True, exist_ok=True)
            own = None if self.calib_dir is None else self.calib_dir / f"{frame_id}.txt"
            if own is not None and own.is_file():
                calib = read_calib(own)
            else:
                calib = default_calib(self.image_size)
                (root / "calib").mkdir(parents=True, exist_ok=True)
                write_calib(root / "calib" / f"{frame_id}.txt", calib)
            label_path = root / "label_2" / f"{frame_id}.txt"
            write_label(label_path, detections_to_kitti(det, names, calib, self.image_size))
            boxes, scores, labels = det.numpy()
            table = np.concatenate(
                [boxes, scores[:, None], labels[:, None].astype(np.float32)], axis=1
            ).astype(np.float32)
            np.save(root / "boxes_lidar" / f"{frame_id}.npy", table)
            self.written.append(label_path)


class GadetCLI(LightningCLI):
    """LightningCLI with the data -> model links and the prediction writer."""

    def add_arguments_to_parser(self, parser) -> None:
        for name in LINKED_DATA_ARGUMENTS:
            parser.link_arguments(f"data.{name}", f"model.{name}", apply_on="parse")
        parser.add_lightning_class_args(KittiPredictionWriter, "prediction_writer")


def main(args: Sequence[str] | None = None, *, run: bool = True, **cli_kwargs: Any) -> GadetCLI:
    """Run the CLI (``args`` default to ``sys.argv[1:]``).

    ``cli_kwargs`` go to :class:`GadetCLI` (for example ``trainer_defaults`` with extra
    callbacks, which are added to the configured ones).
    """
    from gadet.models.data import ShardDataModule
    from gadet.models.lit import GroundAwareDetector

    return GadetCLI(
        GroundAwareDetector,
        ShardDataModule,
        args=None if args is None else list(args),
        run=run,
        seed_everything_default=0,
        save_config_kwargs={"overwrite": True},
        auto_configure_optimizers=False,
        **cli_kwargs,
    )
