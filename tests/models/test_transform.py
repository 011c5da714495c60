"""Tests of gadet.models.transform: the one settings record and the torch input transform."""

import inspect
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from gadet.geometry.grid import BevGrid
from gadet.models.cli import LINKED_DATA_ARGUMENTS
from gadet.models.data import FrameEncoder, ShardDataModule
from gadet.models.lit import GroundAwareDetector
from gadet.models.settings import from_plain, leaf_names, to_plain
from gadet.models.transform import GroundAwareTransform, TransformSettings

REPO = Path(__file__).resolve().parents[2]
TINY_NET = {"backbone": {"widths": [8, 8], "feature_channels": 8}, "rpn": {"hidden": [8]},
            "roi": {"hidden": [8]}}


def test_every_input_setting_has_one_default():
    """The data module's, the LightningModule's and the encoder's defaults are the record's."""
    data = inspect.signature(ShardDataModule).parameters
    model = inspect.signature(GroundAwareDetector).parameters
    assert data["transform"].default == model["transform"].default == TransformSettings()
    assert FrameEncoder().settings == TransformSettings()
    st = TransformSettings()
    assert st.ground_window_m == 3.0 and st.grid.cell_size_m == 0.2 and st.n_slices == 5
    # the CLI links every input setting, the records inside expanded
    assert LINKED_DATA_ARGUMENTS == tuple(f"transform.{n}" for n in leaf_names(TransformSettings))
    assert LINKED_DATA_ARGUMENTS[:7] == tuple(
        f"transform.grid.{n}" for n in ("x_min_m", "x_max_m", "y_min_m", "y_max_m", "z_min_m",
                                        "z_max_m", "cell_size_m"))
    assert {"transform.anchor_sizes", "transform.n_slices"} <= set(LINKED_DATA_ARGUMENTS)


def test_plain_values_round_trip_and_are_plain():
    s = TransformSettings(grid=BevGrid(0, 70, -40, 40, -3, 3, 0.1), classes=("Car",),
                          anchor_sizes={"Car": [3.9, 1.6, 1.56]}, ground="plane",
                          ground_window_m=2.5, anchor_prune="non_ground", n_slices=3)
    plain = to_plain(s)
    assert plain["grid"] == {"x_min_m": 0, "x_max_m": 70, "y_min_m": -40, "y_max_m": 40,
                             "z_min_m": -3, "z_max_m": 3, "cell_size_m": 0.1}
    assert plain["classes"] == ["Car"] and plain["anchor_sizes"] == {"Car": [3.9, 1.6, 1.56]}
    assert all(isinstance(v, (str, int, float, list, dict)) for v in plain.values())
    assert from_plain(TransformSettings, plain) == s
    # missing ones take the defaults, a record in the record too
    assert from_plain(TransformSettings, {}) == TransformSettings()
    assert from_plain(TransformSettings, {"grid": {"cell_size_m": 0.4}}).grid == BevGrid(
        cell_size_m=0.4)


def test_bad_settings_name_the_setting():
    with pytest.raises(ValueError, match=r"missing \['Tram'\]"):
        TransformSettings(classes=("Car", "Tram"))
    with pytest.raises(ValueError, match="ground must be 'surface' or 'plane', got 'mesh'"):
        TransformSettings(ground="mesh")
    with pytest.raises(ValueError, match="ground_window_m must be > 0, got 0"):
        TransformSettings(ground_window_m=0)
    with pytest.raises(ValueError, match="slice_max_m > slice_min_m"):
        TransformSettings(slice_min_m=1.0, slice_max_m=1.0)
    with pytest.raises(ValueError, match=r"BevGrid: x range must have max > min, got \[5.0, 1.0\]"):
        from_plain(TransformSettings, {"grid": {"x_min_m": 5.0, "x_max_m": 1.0}})
    # the flat names of before are not settings of the record (an old checkpoint says so)
    with pytest.raises(ValueError, match=r"TransformSettings: unknown settings \['cell_size_m'\]"):
        from_plain(TransformSettings, {"cell_size_m": 0.1})
    with pytest.raises(ValueError, match="ShardDataModule: ground must be"):
        ShardDataModule(transform={"ground": "mesh"})
    with pytest.raises(TypeError, match=r"unknown settings \['windw_m'\]"):
        FrameEncoder(windw_m=2.0)


def test_encoder_keywords_change_the_settings():
    enc = FrameEncoder(grid=BevGrid(cell_size_m=0.4), classes=["Car"],
                       anchor_sizes={"Car": [3.9, 1.6, 1.56]}, window_m=2.0, min_points=3,
                       prune="non_ground")
    st = enc.settings
    assert (st.ground_window_m, st.anchor_min_points, st.anchor_prune) == (2.0, 3, "non_ground")
    assert (enc.window_m, enc.min_points, enc.prune, enc.classes) == (2.0, 3, "non_ground",
                                                                       ("Car",))
    assert enc.anchor_sizes == {"Car": (3.9, 1.6, 1.56)}


def test_data_module_and_model_record_the_same_settings():
    transform = {"classes": ["Car"], "anchor_sizes": {"Car": [3.9, 1.6, 1.56]},
                 "grid": {"x_min_m": -10.0, "x_max_m": 10.0, "cell_size_m": 0.4},
                 "ground_window_m": 2.0}
    dm = ShardDataModule(transform=transform)
    model = GroundAwareDetector(transform=transform, **TINY_NET)
    assert dm.transform_settings == model.transform_settings == dm.encoder.settings
    assert dm.hparams.transform == model.hparams.transform == to_plain(dm.transform_settings)
    assert dm.transform_settings.grid == BevGrid(-10, 10, -30, 30, -3, 3, 0.4)


def test_configs_that_train_write_the_window_out():
    """The demo and the ablation keep the 3 m window their recorded results were trained with."""
    for name in ("demo.yaml", "ablation.yaml"):
        data = yaml.safe_load((REPO / "configs" / name).read_text())["data"]
        assert data["transform"]["ground_window_m"] == 3.0, name


def test_transform_is_the_encoders_twin_on_a_hand_made_frame():
    grid = BevGrid(-6, 6, -6, 6, -3, 3, 0.4)
    settings = TransformSettings(grid=grid, classes=("Car",),
                                 anchor_sizes={"Car": (3.9, 1.6, 1.56)}, anchor_prune="non_ground")
    rng = np.random.default_rng(0)
    ground = np.c_[rng.uniform(-6, 6, (3000, 2)), np.full(3000, -1.7), np.full(3000, 0.2)]
    car = np.c_[rng.uniform(-1, 1, (400, 2)), rng.uniform(-1.5, -0.2, 400), np.ones(400)]
    pts = np.concatenate([ground, car]).astype(np.float32)
    ref = FrameEncoder(settings).encode(pts, np.zeros((0, 7), np.float32), [])
    with torch.no_grad():
        bev, anchors, keep = GroundAwareTransform(settings)(torch.from_numpy(pts))
    np.testing.assert_array_equal(bev.numpy(), ref.bev)
    np.testing.assert_array_equal(keep.numpy(), ref.anchor_valid)
    np.testing.assert_array_equal(anchors.numpy(), ref.anchors)
    # only the car's anchors are kept: their footprints reach the car's points
    assert 0 < keep.sum() and (np.hypot(*anchors[keep][:, :2].numpy().T) < 3.5).all()


def test_graph_refuses_a_transform_of_other_channels():
    from gadet.models.export import DetectorGraph

    transform = TransformSettings(grid=BevGrid(-6, 6, -6, 6, cell_size_m=0.4), classes=("Car",),
                                  anchor_sizes={"Car": (3.9, 1.6, 1.56)})
    model = GroundAwareDetector(transform=transform, **TINY_NET)
    graph = DetectorGraph.from_lightning(model, prune="non_ground", window_m=2.0)
    assert graph.transform.settings == model.transform_settings.replace(
        anchor_prune="non_ground", ground_window_m=2.0)
    other = GroundAwareTransform(model.transform_settings.replace(n_slices=3))
    with pytest.raises(ValueError, match="takes 6 BEV channels, the transform makes 4"):
        DetectorGraph(other, model.model)
