"""Tests of the CLI's checkpoint settings: adopted where not given, an error where contradicted.

A tiny detector is trained for one step at 0.2 m on synthetic shards; predict and validate then
run from a config that leaves the grid out, and from one that contradicts it.
"""

import copy

import numpy as np
import pytest
import torch
import yaml
from tests.models.test_cli import CAR, TINY_MODEL, toy_frame, toy_transform, write_shard

from gadet.models.cli import (
    CheckpointSettings,
    checkpoint_contradictions,
    main,
    read_checkpoint_settings,
)

TRAINED_CELL_M = 0.2


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """(root, the training config as a dict, the checkpoint path) after one step at 0.2 m."""
    root = tmp_path_factory.mktemp("ckpt_settings")
    rng = np.random.default_rng(3)
    shard = root / "frames-000000.tar"
    write_shard(shard, [(f"{i:06d}", toy_frame(rng)) for i in range(2)])
    cfg = {
        "data": {
            "train_shards": str(shard), "val_shards": str(shard), "predict_shards": str(shard),
            "transform": toy_transform(TRAINED_CELL_M, ground_window_m=2.5),
            "loader": {"batch_size": 1, "num_workers": 0, "epoch_length": 1},
            "augment": None,
        },
        "model": TINY_MODEL,
        "trainer": {
            "accelerator": "cpu", "devices": 1, "logger": False, "enable_progress_bar": False,
            "enable_model_summary": False, "num_sanity_val_steps": 0,
        },
    }
    path = root / "train.yaml"
    path.write_text(yaml.safe_dump(cfg))
    cli = main(["fit", "--config", str(path), f"--trainer.default_root_dir={root / 'fit'}",
                "--trainer.max_steps=1", "--trainer.limit_val_batches=0"])
    ckpt = root / "model.ckpt"
    cli.trainer.save_checkpoint(ckpt)
    return root, cfg, ckpt


def _config_without_grid(root, cfg, name: str):
    """The training config less every network-shaping setting (the config of another run)."""
    bare = copy.deepcopy(cfg)
    del bare["data"]["transform"]
    del bare["model"]["backbone"]
    for group in ("rpn", "roi"):
        del bare["model"][group]["hidden"]
    path = root / name
    path.write_text(yaml.safe_dump(bare))
    return path


def test_checkpoint_records_the_network_shaping_settings(trained):
    _, _, ckpt = trained
    settings = read_checkpoint_settings(ckpt)
    assert settings.path == ckpt
    assert settings.data["transform.grid.cell_size_m"] == TRAINED_CELL_M
    assert settings.data["transform.grid.x_min_m"] == -10.0
    assert settings.data["transform.grid.x_max_m"] == 10.0
    assert settings.data["transform.classes"] == ["Car"]
    assert settings.data["transform.anchor_sizes"] == {"Car": list(CAR)}  # one setting
    assert settings.data["transform.ground_window_m"] == 2.5
    assert settings.data["transform.n_slices"] == 5
    assert settings.model["backbone.widths"] == TINY_MODEL["backbone"]["widths"]
    assert settings.model["rpn.batch_size"] == TINY_MODEL["rpn"]["batch_size"]
    assert settings.model["seed"] == 0
    # linked: recorded once, under data
    assert not any(k.startswith("transform") for k in settings.model)


def test_predict_without_the_grid_adopts_the_checkpoints(trained):
    root, cfg, ckpt = trained
    bare = _config_without_grid(root, cfg, "predict_bare.yaml")
    run, out = root / "adopt", root / "adopt" / "out"
    cli = main(["predict", "--config", str(bare), f"--ckpt_path={ckpt}",
                f"--trainer.default_root_dir={run}", f"--prediction_writer.output_dir={out}",
                "--model.roi.score_threshold=0.0"])
    # the data module encodes on the checkpoint's grid, the model decodes on it
    assert cli.datamodule.grid.cell_size_m == TRAINED_CELL_M
    assert cli.datamodule.grid.shape == (100, 100)
    assert cli.datamodule.encoder.window_m == 2.5
    assert cli.model.transform_settings.grid.cell_size_m == TRAINED_CELL_M
    # the network is the checkpoint's (the defaults are the paper's, 4x wider)
    assert cli.model.hparams.backbone["widths"] == TINY_MODEL["backbone"]["widths"]
    assert cli.model.hparams.backbone["feature_channels"] == 8
    assert cli.model.hparams.rpn["hidden"] == cli.model.hparams.roi["hidden"] == [32]
    # the trainer loads the checkpoint with weights_only=True, not torch's default
    assert cli.config["predict"]["weights_only"] is True
    # a setting given explicitly that does not shape the network stays as given, the others
    # of its group are the checkpoint's
    assert cli.model.hparams.roi["score_threshold"] == 0.0
    assert cli.model.hparams.roi["batch_size"] == TINY_MODEL["roi"]["batch_size"]
    written = yaml.safe_load((run / "config.yaml").read_text())
    assert written["data"]["transform"]["grid"]["cell_size_m"] == TRAINED_CELL_M
    assert written["data"]["transform"]["grid"]["x_min_m"] == -10.0
    assert written["model"]["rpn"]["hidden"] == TINY_MODEL["rpn"]["hidden"]
    tables = sorted((out / "synthetic" / "toy" / "boxes_lidar").glob("*.npy"))
    assert [p.stem for p in tables] == ["000000", "000001"]
    # the same detections as a predict given the training config itself
    same = root / "adopt" / "same"
    main(["predict", "--config", str(root / "train.yaml"), f"--ckpt_path={ckpt}",
          f"--trainer.default_root_dir={same}", f"--prediction_writer.output_dir={same}",
          "--model.roi.score_threshold=0.0"])
    assert sum(len(np.load(t)) for t in tables) > 0
    for table in tables:
        np.testing.assert_array_equal(
            np.load(table), np.load(same / "synthetic" / "toy" / "boxes_lidar" / table.name))
    # the weights are the checkpoint's: its state dict loaded into the adopted network
    state = torch.load(ckpt, weights_only=True)["state_dict"]
    for name, value in cli.model.state_dict().items():
        torch.testing.assert_close(value, state[name])


def test_predict_with_a_contradicting_cell_size_exits_2_naming_both(trained, capsys):
    root, cfg, ckpt = trained
    bare = _config_without_grid(root, cfg, "predict_bare2.yaml")
    with pytest.raises(SystemExit) as exc:
        main(["predict", "--config", str(bare), f"--ckpt_path={ckpt}",
              "--data.transform.grid.cell_size_m=0.1",
              f"--trainer.default_root_dir={root / 'contra'}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert (f"predict: error: --data.transform.grid.cell_size_m 0.1 contradicts the "
            f"checkpoint's 0.2 ({ckpt})") in err


def test_a_config_file_that_contradicts_is_named_as_such(trained, capsys):
    root, cfg, ckpt = trained
    other = copy.deepcopy(cfg)
    other["data"]["transform"]["grid"]["cell_size_m"] = 0.1  # a 0.1 m config, a 0.2 m checkpoint
    other["data"]["transform"]["ground"] = "plane"
    other["model"]["backbone"]["widths"] = [8, 16, 32]
    path = root / "paper.yaml"
    path.write_text(yaml.safe_dump(other))
    with pytest.raises(SystemExit) as exc:
        main(["validate", "--config", str(path), f"--ckpt_path={ckpt}",
              f"--trainer.default_root_dir={root / 'contra2'}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert ("--data.transform.grid.cell_size_m 0.1 (set by a --config file) contradicts the "
            f"checkpoint's 0.2 ({ckpt})") in err
    assert ("--data.transform.ground plane (set by a --config file) contradicts the "
            "checkpoint's surface") in err
    assert ("--model.backbone.widths [8, 16, 32] (set by a --config file) contradicts the "
            "checkpoint's [8, 16, 16]") in err


def test_validate_with_the_training_config_agrees(trained):
    root, cfg, ckpt = trained
    path = root / "train.yaml"
    cli = main(["validate", "--config", str(path), f"--ckpt_path={ckpt}",
                f"--trainer.default_root_dir={root / 'val'}"])
    assert cli.datamodule.grid.cell_size_m == TRAINED_CELL_M
    assert "val/recall_bev50" in cli.trainer.logged_metrics


def test_an_unreadable_checkpoint_exits_2_naming_it(trained, tmp_path, capsys):
    root, _, _ = trained
    bad = tmp_path / "broken.ckpt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit) as exc:
        main(["predict", "--config", str(root / "train.yaml"), f"--ckpt_path={bad}",
              f"--trainer.default_root_dir={tmp_path}"])
    assert exc.value.code == 2
    assert f"checkpoint {bad} does not load with weights_only=True" in capsys.readouterr().err


def test_contradictions_compare_values_not_spellings(tmp_path):
    settings = CheckpointSettings(
        path=tmp_path / "x.ckpt",
        data={"transform.classes": ["Car"], "transform.grid.x_max_m": 70.0,
              "transform.grid.cell_size_m": 0.1,
              "transform.anchor_sizes": {"Car": [3.9, 1.6, 1.56]}},
        model={"backbone.widths": [16, 32]},
    )
    same = {"data.transform.classes": ("Car",), "data.transform.grid.x_max_m": 70,
            "data.transform.grid.cell_size_m": 0.1,
            # sizes of classes not trained do not shape the network
            "data.transform.anchor_sizes": {"Car": (3.9, 1.6, 1.56), "Cyclist": [1.76, 0.6, 1.73]},
            "model.backbone.widths": (16, 32)}
    assert checkpoint_contradictions(same, settings) == []
    other = {**same, "data.transform.grid.x_max_m": 50.0, "model.backbone.widths": [16, 32, 64]}
    lines = checkpoint_contradictions(other, settings,
                                      given=["--data.transform.grid.x_max_m=50"])
    assert lines == [
        f"--data.transform.grid.x_max_m 50.0 contradicts the checkpoint's 70.0 "
        f"({tmp_path / 'x.ckpt'})",
        f"--model.backbone.widths [16, 32, 64] (set by a --config file) contradicts the "
        f"checkpoint's [16, 32] ({tmp_path / 'x.ckpt'})",
    ]


def test_a_checkpoint_of_flat_settings_exits_2_naming_it(trained, tmp_path, capsys):
    root, _, _ = trained
    old = tmp_path / "flat.ckpt"
    torch.save({"hyper_parameters": {"classes": ["Car"], "cell_size_m": 0.2, "rpn_hidden": [64]},
                "state_dict": {}}, old)
    with pytest.raises(ValueError, match=f"checkpoint {old} records its settings as flat"):
        read_checkpoint_settings(old)
    with pytest.raises(SystemExit) as exc:
        main(["predict", "--config", str(root / "train.yaml"), f"--ckpt_path={old}",
              f"--trainer.default_root_dir={tmp_path}"])
    assert exc.value.code == 2
    assert f"predict: error: checkpoint {old} records its settings as flat" in (
        capsys.readouterr().err)
