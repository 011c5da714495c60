"""The detector's settings, one small frozen record per part (paper, section 5).

The LightningModule (:class:`~gadet.models.lit.GroundAwareDetector`) takes one record per stage
that reads it: the input (:class:`~gadet.models.transform.TransformSettings`), the shared
features (:class:`BackboneSettings`), stage 1 (:class:`RpnSettings`), stage 2
(:class:`RoiSettings`) and the optimiser (:class:`OptimizerSettings`); the data module
(:class:`~gadet.models.data.ShardDataModule`) takes the same input record, its loader's
(:class:`LoaderSettings`) and the augmentation's
(:class:`~gadet.models.data.augment.AugmentSettings`). Grouped so, a setting sits beside the
stage that reads it, every stage's constructor takes its record instead of a dozen keywords,
and each setting has its one default, here.

Each record is a group of the LightningCLI: ``--model.rpn.batch_size 128``, or in YAML
``model: {rpn: {batch_size: 128}}``. Each checks its values once, in ``__post_init__``, and
raises a ``ValueError`` naming the record, the setting, what it must be and what came.

Checkpoints and the CLI hold records as plain values (:func:`to_plain`: nested dicts, lists,
numbers and strings), so that a checkpoint loads with ``torch.load(weights_only=True)``;
:func:`from_plain` rebuilds a record of them.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeVar, get_args, get_origin, get_type_hints

import numpy as np

__all__ = [
    "BackboneSettings",
    "LoaderSettings",
    "OptimizerSettings",
    "RoiSettings",
    "RpnSettings",
    "flatten",
    "from_plain",
    "leaf_names",
    "to_plain",
]

R = TypeVar("R")


def _positive_ints(owner: str, name: str, values: Any, *, allow_empty: bool = True) -> tuple:
    out = tuple(int(v) for v in values)
    if (not out and not allow_empty) or any(v < 1 for v in out):
        raise ValueError(f"{owner}: {name} must be positive ints, got {list(values)}")
    return out


def _pair(owner: str, name: str, values: Any) -> tuple[int, int]:
    pair = tuple(int(v) for v in values)
    if len(pair) != 2 or min(pair) < 1:
        raise ValueError(f"{owner}: {name} must be [train, test], two positive ints, got "
                         f"{list(values)}")
    return pair


def _check(owner: str, ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(f"{owner}: {message}")


@dataclass(frozen=True)
class BackboneSettings:
    """The shared features: the BEV encoder and the crops both stages take of its map.

    Attributes
    ----------
    widths : tuple of int
        Channels of each encoder stage (VGG-like, as AVOD's); each stage after the first halves
        the resolution, the decoder brings it back to ``feature_stride``.
    convs_per_stage : int
        3x3 convolutions per stage.
    feature_channels : int
        ``C`` of the feature map.
    feature_stride : int
        The feature map's cell is this many BEV cells: 1 or a power of 2 up to
        ``2 ** (len(widths) - 1)``.
    crop_size : int
        ``S`` of the S x S crops of both stages (7 in the paper): a property of how the map is
        read, so it is set once for both.
    """

    widths: tuple[int, ...] = (32, 64, 128, 256)
    convs_per_stage: int = 2
    feature_channels: int = 32
    feature_stride: int = 2
    crop_size: int = 7

    def __post_init__(self) -> None:
        owner = "BackboneSettings"
        object.__setattr__(self, "widths",
                           _positive_ints(owner, "widths", self.widths, allow_empty=False))
        for name in ("convs_per_stage", "feature_channels", "feature_stride", "crop_size"):
            value = int(getattr(self, name))
            _check(owner, value >= 1, f"{name} must be >= 1, got {getattr(self, name)}")
            object.__setattr__(self, name, value)
        stride, top = self.feature_stride, 2 ** (len(self.widths) - 1)
        _check(owner, stride & (stride - 1) == 0 and stride <= top,
               f"feature_stride must be a power of 2 <= {top}, got {stride}")


@dataclass(frozen=True)
class RpnSettings:
    """Stage 1, the region proposal network (:class:`~gadet.models.rpn.RegionProposalNetwork`).

    Attributes
    ----------
    hidden : tuple of int
        Widths of the fully connected layers.
    positive_iou, negative_iou : float
        BEV IoU thresholds of the anchor targets (0.5 and 0.3): positive at or above the first,
        negative below the second, ignored between.
    batch_size : int
        Anchors sampled per frame for the loss.
    positive_fraction : float
        At most this fraction of the sampled anchors is positive.
    pre_nms_top_n, post_nms_top_n : (train, test) pairs of int
        Top-scoring anchors kept before NMS, and proposals kept after it (300 at test time as in
        the paper; more in training, 1024 by default).
    nms_iou : float
        The BEV NMS threshold of the proposals (AVOD: 0.8).
    regression_weight : float
        Weight of the offset loss against the objectness loss.
    crop_channels : int, optional
        When set, a 1x1 convolution first reduces the feature map to this many channels for
        the RPN's crops (AVOD's RPN bottleneck); the crop cost is linear in it. None crops all
        ``C``.
    """

    hidden: tuple[int, ...] = (256, 256)
    positive_iou: float = 0.5
    negative_iou: float = 0.3
    batch_size: int = 512
    positive_fraction: float = 0.5
    pre_nms_top_n: tuple[int, int] = (4096, 2048)
    post_nms_top_n: tuple[int, int] = (1024, 300)
    nms_iou: float = 0.8
    regression_weight: float = 2.0
    crop_channels: int | None = None

    def __post_init__(self) -> None:
        owner = "RpnSettings"
        set_ = object.__setattr__
        set_(self, "hidden", _positive_ints(owner, "hidden", self.hidden))
        set_(self, "pre_nms_top_n", _pair(owner, "pre_nms_top_n", self.pre_nms_top_n))
        set_(self, "post_nms_top_n", _pair(owner, "post_nms_top_n", self.post_nms_top_n))
        _check(owner, 0 <= self.negative_iou <= self.positive_iou <= 1,
               f"need 0 <= negative_iou <= positive_iou <= 1, got {self.negative_iou}, "
               f"{self.positive_iou}")
        _check(owner, int(self.batch_size) >= 1, f"batch_size must be >= 1, got {self.batch_size}")
        _check(owner, 0 < self.positive_fraction <= 1,
               f"positive_fraction must be in (0, 1], got {self.positive_fraction}")
        _check(owner, 0 < self.nms_iou <= 1, f"nms_iou must be in (0, 1], got {self.nms_iou}")
        _check(owner, self.regression_weight >= 0,
               f"regression_weight must be >= 0, got {self.regression_weight}")
        _check(owner, self.crop_channels is None or int(self.crop_channels) >= 1,
               f"crop_channels must be None or >= 1, got {self.crop_channels}")
        set_(self, "batch_size", int(self.batch_size))
        if self.crop_channels is not None:
            set_(self, "crop_channels", int(self.crop_channels))
        for name in ("positive_iou", "negative_iou", "positive_fraction", "nms_iou",
                     "regression_weight"):
            set_(self, name, float(getattr(self, name)))


@dataclass(frozen=True)
class RoiSettings:
    """Stage 2, the box refinement network (:class:`~gadet.models.second_stage.RoiHeads`).

    Attributes
    ----------
    hidden : tuple of int
        Widths of the fully connected layers.
    foreground_iou, background_iou : float
        BEV IoU thresholds of the proposal targets: a proposal at or above the first takes its
        GT box's class, below the second is background, between is ignored.
    batch_size : int
        Proposals sampled per frame for the loss.
    positive_fraction : float
        At most this fraction of the sampled proposals is foreground.
    regression_weight, yaw_loss_weight, direction_loss_weight : float
        Weights of the centre-and-size smooth L1, the (cos, sin) L1 and the direction
        cross-entropy against the classification loss (the paper found the yaw weight
        mattered).
    score_threshold : float
        Detections below this class probability are dropped.
    nms_iou : float
        Rotated BEV NMS threshold, per class.
    pre_nms_top_n : int
        Candidates (proposal, class) entering NMS, by score.
    detections_per_frame : int
        At most this many detections per frame.
    """

    hidden: tuple[int, ...] = (256, 256)
    foreground_iou: float = 0.6
    background_iou: float = 0.45
    batch_size: int = 256
    positive_fraction: float = 0.5
    regression_weight: float = 2.0
    yaw_loss_weight: float = 1.0
    direction_loss_weight: float = 0.5
    score_threshold: float = 0.1
    nms_iou: float = 0.1
    pre_nms_top_n: int = 100
    detections_per_frame: int = 100

    def __post_init__(self) -> None:
        owner = "RoiSettings"
        set_ = object.__setattr__
        set_(self, "hidden", _positive_ints(owner, "hidden", self.hidden))
        _check(owner, 0 <= self.background_iou <= self.foreground_iou <= 1,
               f"need 0 <= background_iou <= foreground_iou <= 1, got {self.background_iou}, "
               f"{self.foreground_iou}")
        _check(owner, 0 < self.positive_fraction <= 1,
               f"positive_fraction must be in (0, 1], got {self.positive_fraction}")
        _check(owner, 0 <= self.score_threshold < 1,
               f"score_threshold must be in [0, 1), got {self.score_threshold}")
        _check(owner, 0 < self.nms_iou <= 1, f"nms_iou must be in (0, 1], got {self.nms_iou}")
        for name in ("regression_weight", "yaw_loss_weight", "direction_loss_weight"):
            _check(owner, getattr(self, name) >= 0,
                   f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("batch_size", "pre_nms_top_n", "detections_per_frame"):
            value = int(getattr(self, name))
            _check(owner, value >= 1, f"{name} must be >= 1, got {getattr(self, name)}")
            set_(self, name, value)
        for name in ("foreground_iou", "background_iou", "positive_fraction", "regression_weight",
                     "yaw_loss_weight", "direction_loss_weight", "score_threshold", "nms_iou"):
            set_(self, name, float(getattr(self, name)))


@dataclass(frozen=True)
class OptimizerSettings:
    """Adam with a step decay (the paper: x0.8 every 30k steps).

    Attributes
    ----------
    learning_rate : float
        Adam's initial learning rate.
    weight_decay : float
        Adam's L2 penalty.
    lr_decay_steps : int
        The learning rate is multiplied by ``lr_decay_gamma`` every this many optimizer steps.
    lr_decay_gamma : float
        In (0, 1].
    """

    learning_rate: float = 1e-4
    weight_decay: float = 0.0
    lr_decay_steps: int = 30000
    lr_decay_gamma: float = 0.8

    def __post_init__(self) -> None:
        owner = "OptimizerSettings"
        _check(owner, self.learning_rate > 0,
               f"learning_rate must be > 0, got {self.learning_rate}")
        _check(owner, self.weight_decay >= 0,
               f"weight_decay must be >= 0, got {self.weight_decay}")
        _check(owner, int(self.lr_decay_steps) >= 1,
               f"lr_decay_steps must be >= 1, got {self.lr_decay_steps}")
        _check(owner, 0 < self.lr_decay_gamma <= 1,
               f"lr_decay_gamma must be in (0, 1], got {self.lr_decay_gamma}")
        object.__setattr__(self, "lr_decay_steps", int(self.lr_decay_steps))
        for name in ("learning_rate", "weight_decay", "lr_decay_gamma"):
            object.__setattr__(self, name, float(getattr(self, name)))


@dataclass(frozen=True)
class LoaderSettings:
    """How the data module's loaders batch and stream the shards.

    Attributes
    ----------
    batch_size : int
        Frames per batch.
    num_workers : int
        DataLoader worker processes per rank (decode, augment and encode run in them).
    epoch_length : int
        Training batches per rank per epoch (``with_epoch``; equal on every rank).
    shuffle_buffer : int
        Training sample shuffle buffer.
    retain_freed_memory : bool
        Let the processes that run the loader (its workers, or the main one with
        ``num_workers=0``) keep their freed heap memory instead of returning it to the kernel
        after every frame (glibc ``mallopt``; see ``gadet.models.data._memory``). It spares
        the page faults of fresh pages every frame; the price is a resident size that stays
        at its peak.
    """

    batch_size: int = 2
    num_workers: int = 2
    epoch_length: int = 1000
    shuffle_buffer: int = 64
    retain_freed_memory: bool = True

    def __post_init__(self) -> None:
        owner = "LoaderSettings"
        _check(owner, self.batch_size >= 1 and self.num_workers >= 0 and self.epoch_length >= 1
               and self.shuffle_buffer >= 0,
               "need batch_size >= 1, num_workers >= 0, epoch_length >= 1, shuffle_buffer >= 0; "
               f"got {self.batch_size}, {self.num_workers}, {self.epoch_length}, "
               f"{self.shuffle_buffer}")
        for name in ("batch_size", "num_workers", "epoch_length", "shuffle_buffer"):
            object.__setattr__(self, name, int(getattr(self, name)))
        object.__setattr__(self, "retain_freed_memory", bool(self.retain_freed_memory))


# -- plain values ------------------------------------------------------------------------------


def to_plain(value: Any) -> Any:
    """A copy made only of dict, list, str, int, float, bool and None.

    A record becomes the dict of its fields (records in it, dicts in turn), a mapping a dict
    with str keys, a tuple or list a list, a numpy scalar its Python value.
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _union_args(hint: Any) -> tuple[Any, ...]:
    if get_origin(hint) in (typing.Union, types.UnionType):
        return tuple(a for a in get_args(hint) if a is not type(None))
    return (hint,)


def _record_type(hint: Any) -> type | None:
    """The record class a field's type names (``X`` or ``X | None``), else None."""
    for arg in _union_args(hint):
        if isinstance(arg, type) and dataclasses.is_dataclass(arg):
            return arg
    return None


def _field_types(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


def _convert(hint: Any, value: Any) -> Any:
    record = _record_type(hint)
    if record is not None and isinstance(value, Mapping):
        return from_plain(record, value)
    if isinstance(value, list) and any(get_origin(a) is tuple for a in _union_args(hint)):
        return tuple(value)
    return value


def from_plain(cls: type[R], values: R | Mapping[str, Any]) -> R:
    """The record ``cls`` of plain values (:func:`to_plain`'s form); a record comes back as is.

    Missing fields take their defaults; records inside are rebuilt by their field types, lists
    become tuples where the field is a tuple. The record's ``__post_init__`` checks the rest.

    Raises
    ------
    ValueError
        Naming the record and the keys that are not its fields.
    TypeError
        When ``values`` is neither a ``cls`` nor a mapping.
    """
    if isinstance(values, cls):
        return values
    if not isinstance(values, Mapping):
        raise TypeError(f"{cls.__name__}: expected a {cls.__name__} or a mapping of its "
                        f"fields, got {type(values).__name__}")
    hints = _field_types(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown settings {unknown}; known: {names}")
    return cls(**{k: _convert(hints[k], v) for k, v in values.items()})


def leaf_names(cls: type) -> tuple[str, ...]:
    """The dotted names of a record's settings, records inside expanded (``grid.cell_size_m``).

    These are the CLI's keys below the record's group: ``--data.transform.grid.cell_size_m``.
    """
    hints = _field_types(cls)
    out: list[str] = []
    for f in dataclasses.fields(cls):
        inner = _record_type(hints[f.name])
        out += [f"{f.name}.{n}" for n in leaf_names(inner)] if inner else [f.name]
    return tuple(out)


def flatten(cls: type, values: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """The plain values of a record (:func:`to_plain`'s form) by :func:`leaf_names`.

    Only the keys ``values`` holds come out, each as ``prefix + dotted name``; a mapping that is
    a setting (``anchor_sizes``) stays one value.
    """
    hints = _field_types(cls)
    out: dict[str, Any] = {}
    for name, value in values.items():
        inner = _record_type(hints[name]) if name in hints else None
        if inner is not None and isinstance(value, Mapping):
            out.update(flatten(inner, value, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = value
    return out
