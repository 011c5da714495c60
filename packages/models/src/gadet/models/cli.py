"""The LightningCLI of the detector: fit, validate, test and predict (paper, section 5).

Configured by stackable YAML files (``--config configs/data/x.yaml --config configs/model/y.yaml
...``); ``--print_config`` prints the merged result. Each record of settings is a group
(``--model.rpn.batch_size 128``; in YAML ``model: {rpn: {batch_size: 128}}``). The data module's
input settings (its ``transform`` record: grid, classes, anchor sizes, ground model, ...) are
linked to the model's at parse time, so they are written into the checkpoint's hyperparameters
and cannot disagree.

``predict`` writes, per frame, through :class:`KittiPredictionWriter`:

- ``<output_dir>/<source>/<drive>/label_2/<frame_id>.txt``: KITTI label lines with the score as
  the 16th column (camera frame), written by :func:`gadet.datasets.kitti.labels.write_label`;
- ``<output_dir>/<source>/<drive>/boxes_lidar/<frame_id>.npy``: float32 (K, 9)
  ``[x, y, z, l, w, h, yaw, score, class_index]`` in the lidar frame;
- ``<output_dir>/<source>/<drive>/calib/<frame_id>.txt``: the calibration used, when it was not
  found under ``calib_dir``: the frame's own from its shard, or, for a frame without one, an
  identity-like default (the camera at the lidar, looking along +x).

The 2D boxes of the labels are clipped to each frame's own image size (``image_size`` in the
shard's meta, which the KITTI readers take from ``image_2``'s PNG header); only a frame without
one takes the writer's ``image_size``.

A run given ``--ckpt_path`` (predict, validate, test, or a resumed fit) adopts from the
checkpoint every setting that shapes the network's input or the network itself
(:data:`CHECKPOINT_DATA_SETTINGS`, :data:`CHECKPOINT_MODEL_SETTINGS`) where the command line
and the ``--config`` files leave it out; one they give otherwise is an error naming both values
(exit status 2): ``--data.transform.grid.cell_size_m 0.1 contradicts the checkpoint's 0.2``.
The model's other settings (thresholds, loss weights, ...) are taken from the checkpoint where
not given, and given ones win.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lightning.pytorch.callbacks import BasePredictionWriter
from lightning.pytorch.cli import LightningCLI

from gadet.models.detector import Detections
from gadet.models.settings import (
    BackboneSettings,
    OptimizerSettings,
    RoiSettings,
    RpnSettings,
    flatten,
    leaf_names,
)
from gadet.models.transform import TransformSettings

__all__ = [
    "CHECKPOINT_DATA_SETTINGS",
    "CHECKPOINT_MODEL_SETTINGS",
    "CheckpointSettings",
    "GadetCLI",
    "KittiPredictionWriter",
    "LINKED_DATA_ARGUMENTS",
    "boxes_to_kitti",
    "checkpoint_contradictions",
    "default_calib",
    "detections_to_kitti",
    "frame_calib",
    "frame_image_size",
    "main",
    "read_checkpoint_settings",
]

# The input settings, which the data module and the model both take as ``transform``: linked
# field by field from ``data.transform.<name>`` to ``model.transform.<name>`` at parse time
# (jsonargparse links single arguments, not a whole group at parse time).
LINKED_DATA_ARGUMENTS = tuple(f"transform.{name}" for name in leaf_names(TransformSettings))

# Data settings that shape the network's input (every input setting): adopted from a checkpoint
# where not given, an error where given otherwise.
CHECKPOINT_DATA_SETTINGS = LINKED_DATA_ARGUMENTS
# Model settings that shape the network itself (its weights): the same.
CHECKPOINT_MODEL_SETTINGS = (
    *(f"backbone.{name}" for name in leaf_names(BackboneSettings)),
    "rpn.hidden",
    "rpn.crop_channels",
    "roi.hidden",
)
# The model's own records by argument name (to read a checkpoint's settings one by one).
_MODEL_RECORDS = {"backbone": BackboneSettings, "rpn": RpnSettings, "roi": RoiSettings,
                  "optimizer": OptimizerSettings}
# Subcommands that take --ckpt_path.
_CKPT_SUBCOMMANDS = ("fit", "validate", "test", "predict")


@dataclass(frozen=True)
class CheckpointSettings:
    """The settings a checkpoint was trained with (plain values, as its hyperparameters hold them).

    Attributes
    ----------
    path : Path
        The checkpoint file.
    data : dict of str to value
        The :data:`CHECKPOINT_DATA_SETTINGS` it records, by their names below ``data.``
        (``transform.grid.cell_size_m``): from the model's hyperparameters, where the CLI links
        them, else from the data module's.
    model : dict of str to value
        Every other model setting it records, by its name below ``model.``
        (``rpn.batch_size``, ``seed``).
    """

    path: Path
    data: dict[str, Any]
    model: dict[str, Any]


def read_checkpoint_settings(path: str | Path) -> CheckpointSettings:
    """The :class:`CheckpointSettings` of a Lightning checkpoint (read with ``weights_only=True``).

    Raises
    ------
    ValueError
        Naming the file, when it does not load, records no hyperparameters, or records them in
        the flat form of before the settings records.
    """
    import torch

    path = Path(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as err:  # noqa: BLE001 - any load failure is reported the same way
        raise ValueError(f"checkpoint {path} does not load with weights_only=True: {err}") from err
    model_hp = dict(ckpt.get("hyper_parameters") or {})
    data_hp = dict(ckpt.get("datamodule_hyper_parameters") or {})
    if not model_hp and not data_hp:
        raise ValueError(f"checkpoint {path} records no hyperparameters (not written by gadet?)")
    if "transform" not in model_hp and "cell_size_m" in {**data_hp, **model_hp}:
        raise ValueError(f"checkpoint {path} records its settings as flat keywords, not as the "
                         "settings records (model.transform, model.rpn, ...) this version reads")
    transform = model_hp.get("transform", data_hp.get("transform"))
    data = ({} if not isinstance(transform, Mapping)
            else flatten(TransformSettings, transform, "transform."))
    model: dict[str, Any] = {}
    for name, value in model_hp.items():
        if name.startswith("_") or name == "transform":
            continue
        record = _MODEL_RECORDS.get(name)
        if record is not None and isinstance(value, Mapping):
            model.update(flatten(record, value, f"{name}."))
        else:
            model[name] = value
    return CheckpointSettings(path=path, data=data, model=model)


def _canonical(value: Any) -> Any:
    """A comparable form: numbers as float, sequences as tuples, mappings as sorted items."""
    if isinstance(value, Mapping):
        return tuple(sorted((str(k), _canonical(v)) for k, v in value.items()))
    if isinstance(value, (list, tuple)):
        return tuple(_canonical(v) for v in value)
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, float)):
        return float(value)
    return value


def _effective(name: str, value: Any, classes: Sequence[str] | None) -> Any:
    """The part of a setting that shapes the network (anchor sizes: those of the classes)."""
    if name == "transform.anchor_sizes" and isinstance(value, Mapping) and classes is not None:
        return {c: value[c] for c in classes if c in value}
    return value


def _text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def checkpoint_contradictions(
    config: Any, settings: CheckpointSettings, *, given: Sequence[str] = ()
) -> list[str]:
    """One line per network-shaping setting of ``config`` that differs from the checkpoint's.

    Parameters
    ----------
    config : Namespace or mapping
        One subcommand's parsed config (``data.<name>`` and ``model.<name>`` keys, names
        dotted below the records: ``data.transform.grid.cell_size_m``).
    settings : CheckpointSettings
    given : sequence of str
        The command-line arguments, to say whether a value came from them or from a config file.

    Returns
    -------
    list of str
        For example ``--data.transform.grid.cell_size_m 0.1 contradicts the checkpoint's 0.2
        (runs/x.ckpt)``.
    """
    classes = settings.data.get("transform.classes")
    lines = []
    wanted = [("data", n, settings.data) for n in CHECKPOINT_DATA_SETTINGS]
    wanted += [("model", n, settings.model) for n in CHECKPOINT_MODEL_SETTINGS]
    for group, name, recorded in wanted:
        key = f"{group}.{name}"
        if name not in recorded:
            continue
        value = config[key] if key in config else None
        ours = _canonical(_effective(name, value, classes))
        theirs = _canonical(_effective(name, recorded[name], classes))
        if ours != theirs:
            flag = f"--{key}"
            where = ("" if any(a == flag or a.startswith(flag + "=") for a in given)
                     else " (set by a --config file)")
            lines.append(f"{flag} {_text(value)}{where} contradicts the checkpoint's "
                         f"{_text(recorded[name])} ({settings.path})")
    return lines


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
        The frame's image, pixels: the 2D boxes are clipped to it.

    Returns
    -------
    list of KittiObject
    """
    boxes, scores, labels = detections.numpy()
    return boxes_to_kitti(boxes, scores, labels, class_names, calib, image_size)


def boxes_to_kitti(
    boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, class_names: Sequence[str],
    calib, image_size: tuple[int, int],
) -> list:
    """KITTI objects (with scores) of lidar-frame boxes: :func:`detections_to_kitti` on arrays.

    Parameters
    ----------
    boxes : ndarray of shape (K, 7)
        ``[x, y, z, l, w, h, yaw]`` in the lidar frame.
    scores : ndarray of shape (K,)
    labels : ndarray of shape (K,), int
        Index into ``class_names``.
    class_names : sequence of str
    calib : KittiCalib
    image_size : (width, height)
        Pixels; the 2D boxes (the extent of the projected corners) are clipped to
        ``[0, width - 1] x [0, height - 1]``, and are ``-1`` rows for a box behind the camera
        or outside the image.

    Returns
    -------
    list of KittiObject
        ``truncated = -1`` and ``occluded = -1`` (a detection has neither); ``alpha`` from the
        location and ``rotation_y``.
    """
    from gadet.datasets.kitti.convert import box_to_2d, boxes_lidar_to_camera
    from gadet.datasets.kitti.labels import KittiObject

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


def frame_image_size(info, default: tuple[int, int]) -> tuple[int, int]:
    """``(width, height)`` of a frame's image: its own (``FrameInfo.image_size``), else
    ``default``."""
    size = None if info is None else info.image_size
    return (int(size[0]), int(size[1])) if size is not None else default


def frame_calib(info):
    """A frame's own :class:`~gadet.datasets.kitti.calib.KittiCalib` (from its shard), or None."""
    from gadet.datasets.kitti.calib import KittiCalib

    calib = None if info is None else info.calib
    return calib if isinstance(calib, KittiCalib) else None


class KittiPredictionWriter(BasePredictionWriter):
    """Write each predicted frame as KITTI ``label_2`` (with scores) plus lidar-frame boxes.

    Parameters
    ----------
    output_dir : str or None
        Where to write; nothing is written when None.
    calib_dir : str or None
        A folder of KITTI calib files ``<frame_id>.txt``. A frame without one there takes the
        calibration its shard holds, else :func:`default_calib`; either is written beside its
        labels.
    image_size : [width, height]
        Image size for the 2D boxes of a frame that carries none, pixels (KITTI's most common,
        1242 x 375). A frame's own size (``image_size`` in its shard's meta) comes first.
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

        names = list(pl_module.classes)
        infos = tuple(getattr(batch, "info", ()) or ())
        if len(infos) != len(batch.frame_ids):
            infos = (None,) * len(batch.frame_ids)
        for frame_key, det, info in zip(batch.frame_ids, prediction, infos, strict=True):
            source, drive, frame_id = split_frame_key(frame_key)
            root = self.output_dir / source / drive
            for sub in ("label_2", "boxes_lidar"):
                (root / sub).mkdir(parents=True, exist_ok=True)
            image_size = frame_image_size(info, self.image_size)
            own = None if self.calib_dir is None else self.calib_dir / f"{frame_id}.txt"
            if own is not None and own.is_file():
                calib = read_calib(own)
            else:
                calib = frame_calib(info)
                if calib is None:
                    calib = default_calib(image_size)
                (root / "calib").mkdir(parents=True, exist_ok=True)
                write_calib(root / "calib" / f"{frame_id}.txt", calib)
            label_path = root / "label_2" / f"{frame_id}.txt"
            write_label(label_path, detections_to_kitti(det, names, calib, image_size))
            boxes, scores, labels = det.numpy()
            table = np.concatenate(
                [boxes, scores[:, None], labels[:, None].astype(np.float32)], axis=1
            ).astype(np.float32)
            np.save(root / "boxes_lidar" / f"{frame_id}.npy", table)
            self.written.append(label_path)


def _exit_with_error(subcommand: str, message: str) -> None:
    """Print ``error: <message>`` (without the long usage) and exit with status 2, as a parse
    error does."""
    sys.stderr.write(f"{subcommand}: error: {message}\n")
    raise SystemExit(2)


class GadetCLI(LightningCLI):
    """LightningCLI with the data -> model links, the prediction writer and checkpoint settings.

    With ``--ckpt_path`` (a file), the settings the checkpoint records become the defaults of
    the subcommand's parser and the arguments are parsed again: what the command line and the
    config files leave out is the checkpoint's, what they give stays. A network-shaping setting
    given otherwise than the checkpoint's is an error (exit status 2) naming both values.
    Checkpoints are loaded with ``weights_only=True``.
    """

    def add_arguments_to_parser(self, parser) -> None:
        for name in LINKED_DATA_ARGUMENTS:
            parser.link_arguments(f"data.{name}", f"model.{name}", apply_on="parse")
        parser.add_lightning_class_args(KittiPredictionWriter, "prediction_writer")

    def parse_arguments(self, parser, args) -> None:
        subparsers = getattr(self, "_subcommand_parsers", {})
        for sub, sub_parser in subparsers.items():
            if "weights_only" in self._subcommand_method_arguments.get(sub, ()):
                sub_parser.set_defaults({"weights_only": True})
        super().parse_arguments(parser, args)
        sub = self.config.get("subcommand")
        if sub not in _CKPT_SUBCOMMANDS or sub not in subparsers:
            return
        ckpt_path = self.config[sub].get("ckpt_path")
        if not ckpt_path or not Path(ckpt_path).is_file():
            return  # none, or "last" / "best", which the trainer resolves
        try:
            settings = read_checkpoint_settings(ckpt_path)
        except ValueError as err:
            _exit_with_error(sub, str(err))
        current = self.config[sub]
        defaults = {f"data.{k}": v for k, v in settings.data.items() if f"data.{k}" in current}
        defaults.update({f"model.{k}": v for k, v in settings.model.items()
                         if f"model.{k}" in current})
        subparsers[sub].set_defaults(defaults)
        super().parse_arguments(parser, args)
        given = ([] if isinstance(args, Mapping)
                 else [str(a) for a in (sys.argv[1:] if args is None else args)])
        lines = checkpoint_contradictions(self.config[sub], settings, given=given)
        if lines:
            lines.append("leave these settings out to adopt the checkpoint's values")
            _exit_with_error(sub, "\n".join(lines))

    def _parse_ckpt_path(self) -> None:
        # Lightning's own adoption overwrites every model setting, given ones included, and
        # none of the data module's; parse_arguments adopts both and keeps what was given.
        return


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
