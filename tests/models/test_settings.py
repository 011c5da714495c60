"""Tests of gadet.models.settings: the records' defaults and checks, and their plain form."""

import ast
import dataclasses
from pathlib import Path

import pytest

from gadet.geometry.grid import BevGrid
from gadet.models.data.augment import AugmentSettings
from gadet.models.settings import (
    BackboneSettings,
    LoaderSettings,
    OptimizerSettings,
    RoiSettings,
    RpnSettings,
    flatten,
    from_plain,
    leaf_names,
    to_plain,
)
from gadet.models.transform import TransformSettings

REPO = Path(__file__).resolve().parents[2]
RECORDS = (TransformSettings, BackboneSettings, RpnSettings, RoiSettings, OptimizerSettings,
           LoaderSettings, AugmentSettings)


def test_defaults_are_the_papers():
    """AVOD's / the paper's detector: VGG-like encoder to 32 channels, 7 x 7 crops, 512 and 256
    sampled per frame, 300 proposals at test time after BEV NMS at 0.8, Adam at 1e-4 decayed
    x0.8 every 30k steps."""
    assert BackboneSettings() == BackboneSettings((32, 64, 128, 256), 2, 32, 2, 7)
    rpn = RpnSettings()
    assert (rpn.batch_size, rpn.pre_nms_top_n, rpn.post_nms_top_n, rpn.nms_iou) == (
        512, (4096, 2048), (1024, 300), 0.8)
    assert (rpn.positive_iou, rpn.negative_iou, rpn.crop_channels) == (0.5, 0.3, None)
    roi = RoiSettings()
    assert (roi.batch_size, roi.foreground_iou, roi.background_iou) == (256, 0.6, 0.45)
    assert OptimizerSettings() == OptimizerSettings(1e-4, 0.0, 30000, 0.8)
    assert LoaderSettings() == LoaderSettings(2, 2, 1000, 64, True)


def test_records_normalise_their_types_and_stay_hashable():
    rpn = RpnSettings(hidden=[64], pre_nms_top_n=[1024, 512], post_nms_top_n=[128, 64],
                      batch_size=128.0, crop_channels=8.0)
    assert rpn.hidden == (64,) and rpn.pre_nms_top_n == (1024, 512)
    assert isinstance(rpn.batch_size, int) and isinstance(rpn.crop_channels, int)
    assert rpn == RpnSettings(hidden=(64,), pre_nms_top_n=(1024, 512),
                              post_nms_top_n=(128, 64), batch_size=128, crop_channels=8)
    assert len({rpn, BackboneSettings(widths=[8, 8]), RoiSettings(hidden=[]),
                OptimizerSettings(learning_rate=1)}) == 4
    with pytest.raises(dataclasses.FrozenInstanceError):
        rpn.batch_size = 1


@pytest.mark.parametrize(("make", "message"), [
    (lambda: RpnSettings(negative_iou=0.6),
     "RpnSettings: need 0 <= negative_iou <= positive_iou <= 1, got 0.6, 0.5"),
    (lambda: RpnSettings(pre_nms_top_n=(4096,)),
     r"RpnSettings: pre_nms_top_n must be \[train, test\], two positive ints, got \[4096\]"),
    (lambda: RpnSettings(hidden=(64, 0)), r"RpnSettings: hidden must be positive ints"),
    (lambda: RpnSettings(crop_channels=0), "RpnSettings: crop_channels must be None or >= 1"),
    (lambda: RoiSettings(background_iou=0.7),
     "RoiSettings: need 0 <= background_iou <= foreground_iou <= 1, got 0.7, 0.6"),
    (lambda: RoiSettings(score_threshold=1.0), r"RoiSettings: score_threshold must be in \[0, 1\)"),
    (lambda: RoiSettings(detections_per_frame=0),
     "RoiSettings: detections_per_frame must be >= 1, got 0"),
    (lambda: BackboneSettings(widths=()), "BackboneSettings: widths must be positive ints"),
    (lambda: BackboneSettings(widths=(8, 8), feature_stride=4),
     "BackboneSettings: feature_stride must be a power of 2 <= 2, got 4"),
    (lambda: BackboneSettings(feature_stride=3),
     "BackboneSettings: feature_stride must be a power of 2 <= 8, got 3"),
    (lambda: OptimizerSettings(lr_decay_gamma=0.0),
     r"OptimizerSettings: lr_decay_gamma must be in \(0, 1\], got 0.0"),
    (lambda: LoaderSettings(num_workers=-1), "LoaderSettings: need batch_size >= 1, num_workers"),
])
def test_bad_values_name_the_record_and_the_setting(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_plain_form_round_trips_every_record():
    records = [
        TransformSettings(grid=BevGrid(0, 48, -24, 24, cell_size_m=0.1), classes=("Car",),
                          anchor_sizes={"Car": (3.9, 1.6, 1.56)}, ground="plane"),
        BackboneSettings(widths=(16, 32, 32), convs_per_stage=1, feature_channels=16),
        RpnSettings(hidden=(64,), crop_channels=8, pre_nms_top_n=(1024, 512)),
        RoiSettings(hidden=(), score_threshold=0.3, pre_nms_top_n=50),
        OptimizerSettings(learning_rate=3e-3, lr_decay_steps=700, lr_decay_gamma=0.5),
        LoaderSettings(batch_size=1, num_workers=0, epoch_length=5),
        AugmentSettings(gt_samples={"Car": 10}, scale_range=(0.9, 1.1), flip_p=0.0),
    ]
    for record in records:
        plain = to_plain(record)

        def is_plain(v):
            if isinstance(v, dict):
                return all(isinstance(k, str) and is_plain(x) for k, x in v.items())
            if isinstance(v, list):
                return all(is_plain(x) for x in v)
            return v is None or isinstance(v, (str, int, float, bool))

        assert is_plain(plain), plain
        back = from_plain(type(record), plain)
        assert back == record and type(back) is type(record)
        assert from_plain(type(record), record) is record
    assert to_plain(records[0])["grid"]["x_max_m"] == 48
    assert to_plain(records[2])["pre_nms_top_n"] == [1024, 512]


def test_plain_form_errors_name_the_record():
    with pytest.raises(ValueError, match=r"RoiSettings: unknown settings \['nms'\]; known: "):
        from_plain(RoiSettings, {"nms": 0.2})
    with pytest.raises(TypeError, match="LoaderSettings: expected a LoaderSettings or a mapping"):
        from_plain(LoaderSettings, [1, 2])


def test_leaf_names_and_flatten_expand_the_records_inside():
    names = leaf_names(TransformSettings)
    assert names[:7] == ("grid.x_min_m", "grid.x_max_m", "grid.y_min_m", "grid.y_max_m",
                         "grid.z_min_m", "grid.z_max_m", "grid.cell_size_m")
    # 16 fields, the grid's 7 in place of the grid
    assert len(names) == 16 - 1 + 7 and names[7:9] == ("classes", "anchor_sizes")
    assert leaf_names(OptimizerSettings) == ("learning_rate", "weight_decay", "lr_decay_steps",
                                             "lr_decay_gamma")
    plain = {"grid": {"cell_size_m": 0.1}, "anchor_sizes": {"Car": [3.9, 1.6, 1.56]}}
    assert flatten(TransformSettings, plain, "transform.") == {
        "transform.grid.cell_size_m": 0.1,
        "transform.anchor_sizes": {"Car": [3.9, 1.6, 1.56]},  # a mapping that is one setting
    }


def test_every_record_is_a_frozen_dataclass_with_a_default_per_setting():
    for record in RECORDS:
        assert dataclasses.is_dataclass(record) and record.__dataclass_params__.frozen
        assert record() == record()  # every field has its default
        assert record.__doc__ and "Attributes" in record.__doc__


def test_no_function_of_the_models_package_takes_more_than_12_arguments():
    """Settings come grouped in records, not as dozens of keywords (self and cls not counted)."""
    over = []
    for path in sorted((REPO / "packages" / "models" / "src").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                n = (len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg)
                     + bool(a.kwarg))
                if a.args and a.args[0].arg in ("self", "cls"):
                    n -= 1
                if n > 12:
                    over.append(f"{path.relative_to(REPO)}:{node.lineno} {node.name} {n}")
    assert over == []
