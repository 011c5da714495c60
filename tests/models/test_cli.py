"""Tests of gadet.models.cli: the LightningCLI on tiny synthetic shards.

The shards are written here with webdataset.TarWriter in the shards' sample format
(:mod:`gadet.datasets.shards`), from hand-made frames: a flat ground plane of points and
box-shaped car clusters.
"""

import io
import json
import math
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
import webdataset as wds
import yaml

from gadet.datasets.kitti.calib import read_calib
from gadet.datasets.kitti.convert import boxes_camera_to_lidar
from gadet.datasets.kitti.labels import read_label
from gadet.models.cli import main

GROUND_Z = -1.7
CAR = (3.9, 1.6, 1.56)


def toy_frame(rng: np.random.Generator, n_cars: int = 3) -> tuple[np.ndarray, np.ndarray, list]:
    xs = np.arange(-10, 10, 0.25)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    z = GROUND_Z + rng.normal(0, 0.01, gx.size)
    pts = [np.stack([gx.ravel(), gy.ravel(), z, np.full(gx.size, 0.3)], 1)]
    boxes = []
    while len(boxes) < n_cars:
        b = [rng.uniform(-7, 7), rng.uniform(-7, 7), GROUND_Z + CAR[2] / 2, *CAR]
        b.append(rng.uniform(-math.pi, math.pi))
        if all(math.hypot(b[0] - o[0], b[1] - o[1]) > 5 for o in boxes):
            boxes.append(b)
    boxes_a = np.array(boxes, np.float32)
    for b in boxes_a:
        u = rng.uniform(-0.5, 0.5, (300, 3)) * b[3:6]
        u[:, 2] = np.abs(u[:, 2])  # the upper half: no points at the ground under the car
        c, s = math.cos(b[6]), math.sin(b[6])
        x = b[0] + u[:, 0] * c - u[:, 1] * s
        y = b[1] + u[:, 0] * s + u[:, 1] * c
        pts.append(np.stack([x, y, b[2] + u[:, 2], np.full(300, 0.8)], 1))
    return np.concatenate(pts).astype(np.float32), boxes_a, ["Car"] * n_cars


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def write_shard(path, frames) -> None:
    with wds.TarWriter(str(path)) as sink:
        for frame_id, (points, boxes, names) in frames:
            m = len(names)
            sink.write({
                "__key__": f"synthetic__toy__{frame_id}",
                "points.npy": _npy(points),
                "boxes.npy": _npy(boxes),
                "labels.json": json.dumps({
                    "names": names, "truncation": [0.0] * m, "occlusion": [0] * m,
                    "alpha_rad": [0.0] * m, "bbox_2d": [[0.0, 0.0, 0.0, 0.0]] * m,
                    "score": [1.0] * m, "track_id": list(range(m)),
                }).encode(),
                "meta.json": json.dumps({
                    "source": "synthetic", "drive": "toy", "frame_id": frame_id,
                    "timestamp_s": None, "fov": "360", "calib": None, "format_version": 1,
                }).encode(),
            })


TINY_MODEL = {
    "backbone": {"widths": [8, 16, 16], "convs_per_stage": 1, "feature_channels": 8},
    "rpn": {"hidden": [32], "batch_size": 64, "pre_nms_top_n": [256, 128],
            "post_nms_top_n": [32, 16]},
    "roi": {"hidden": [32], "batch_size": 32, "score_threshold": 0.05},
    "optimizer": {"learning_rate": 0.003},
}


def toy_transform(cell_size_m: float, **more) -> dict:
    """The ``data.transform`` of the toy frames: Car only, a 20 x 20 m region."""
    grid = {"x_min_m": -10.0, "x_max_m": 10.0, "y_min_m": -10.0, "y_max_m": 10.0,
            "cell_size_m": cell_size_m}
    return {"grid": grid, "classes": ["Car"], "anchor_sizes": {"Car": list(CAR)}, **more}


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    rng = np.random.default_rng(0)
    (root / "shards").mkdir()
    write_shard(root / "shards" / "train-000000.tar",
                [(f"{i:06d}", toy_frame(rng)) for i in range(3)])
    write_shard(root / "shards" / "val-000000.tar",
                [(f"{i:06d}", toy_frame(rng)) for i in range(10, 12)])
    cfg = {
        "data": {
            "train_shards": str(root / "shards" / "train-000000.tar"),
            "val_shards": str(root / "shards" / "val-000000.tar"),
            "predict_shards": str(root / "shards" / "val-000000.tar"),
            "transform": toy_transform(0.4),
            "loader": {"batch_size": 1, "num_workers": 0, "epoch_length": 3},
            "augment": None,
        },
        "model": TINY_MODEL,
        "trainer": {
            "accelerator": "cpu", "devices": 1, "logger": False, "enable_progress_bar": False,
            "enable_model_summary": False, "num_sanity_val_steps": 0,
        },
    }
    path = root / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return root, path


def test_fast_dev_run_links_the_data_settings_into_the_model(config):
    root, cfg = config
    cli = main(["fit", "--config", str(cfg), "--trainer.fast_dev_run=true",
                f"--trainer.default_root_dir={root / 'fdr'}"])
    assert cli.trainer.global_step == 1
    hp = cli.model.hparams.transform  # plain values, as the checkpoint holds them
    assert hp["grid"]["cell_size_m"] == 0.4 and hp["classes"] == ["Car"]
    assert (hp["grid"]["x_min_m"], hp["grid"]["x_max_m"]) == (-10.0, 10.0)
    assert hp["anchor_sizes"] == {"Car": list(CAR)}
    assert cli.model.transform_settings == cli.datamodule.transform_settings
    assert "val/recall_bev50" in cli.trainer.logged_metrics
    # synthetic 360-degree frames: the distance and points bins, not KITTI's difficulties
    assert "val/Car/bev@0.7_R40/distance_easy" in cli.trainer.logged_metrics
    assert "val/Car/3d@0.5_R11/points_hard" in cli.trainer.logged_metrics
    assert not any(k.endswith("/moderate") for k in cli.trainer.logged_metrics)


def test_print_config_shows_the_stacked_configs(config, tmp_path, capsys):
    _, cfg = config
    extra = tmp_path / "more.yaml"
    extra.write_text(yaml.safe_dump({"model": {"roi": {"yaw_loss_weight": 2.5}}}))
    with pytest.raises(SystemExit):
        main(["fit", "--config", str(cfg), "--config", str(extra), "--print_config"])
    printed = yaml.safe_load(capsys.readouterr().out)
    # the second file changes one setting of the group, the first one's others stay
    assert printed["model"]["roi"]["yaw_loss_weight"] == 2.5
    assert printed["model"]["roi"]["batch_size"] == 32
    assert printed["data"]["transform"]["grid"]["cell_size_m"] == 0.4


class Interrupt(L.Callback):
    """Stops the run with an error once ``at_step`` optimizer steps are done."""

    def __init__(self, at_step: int):
        self.at_step = at_step

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step >= self.at_step:
            raise RuntimeError("interrupted")


class FirstStep(L.Callback):
    def __init__(self):
        self.first = None

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if self.first is None:
            self.first = trainer.global_step


def test_interrupted_fit_resumes_from_the_saved_step(config):
    root, cfg = config
    run = root / "resume"
    ckpt_cb = {"class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
               "init_args": {"dirpath": str(run / "ckpt"), "save_last": True,
                             "every_n_train_steps": 2, "save_top_k": -1}}
    args = ["fit", "--config", str(cfg), f"--trainer.default_root_dir={run}",
            "--trainer.max_steps=4", "--trainer.limit_val_batches=0",
            f"--trainer.callbacks={json.dumps([ckpt_cb])}"]
    with pytest.raises(RuntimeError, match="interrupted"):
        main(args, trainer_defaults={"callbacks": [Interrupt(3)]})
    last = run / "ckpt" / "last.ckpt"
    assert torch.load(last, weights_only=True)["global_step"] == 2
    first = FirstStep()
    cli = main([*args, f"--ckpt_path={last}"], trainer_defaults={"callbacks": [first]})
    assert first.first == 2 and cli.trainer.global_step == 4


def test_predict_writes_kitti_files_the_readers_read_back(config):
    root, cfg = config
    run = root / "pred"
    cli = main(["fit", "--config", str(cfg), f"--trainer.default_root_dir={run}",
                "--trainer.max_steps=2", "--trainer.limit_val_batches=0"])
    ckpt = run / "model.ckpt"
    cli.trainer.save_checkpoint(ckpt)
    out = run / "out"
    main(["predict", "--config", str(cfg), f"--ckpt_path={ckpt}",
          f"--trainer.default_root_dir={run}",  # its config.yaml goes there, not into the cwd
          f"--prediction_writer.output_dir={out}", "--model.roi.score_threshold=0.0"])
    folder = out / "synthetic" / "toy"
    labels = sorted((folder / "label_2").glob("*.txt"))
    assert [p.stem for p in labels] == ["000010", "000011"]
    n_total = 0
    for path in labels:
        objects = read_label(path)
        table = np.load(folder / "boxes_lidar" / f"{path.stem}.npy")
        calib = read_calib(folder / "calib" / f"{path.stem}.txt")
        assert table.shape == (len(objects), 9)
        n_total += len(objects)
        if objects:
            assert all(o.type == "Car" and o.score is not None for o in objects)
            np.testing.assert_allclose([o.score for o in objects], table[:, 7], rtol=1e-6)
            back = boxes_camera_to_lidar(objects, calib)
            np.testing.assert_allclose(back[:, :6], table[:, :6], atol=1e-4)
            dyaw = np.angle(np.exp(1j * (back[:, 6] - table[:, 6])))
            np.testing.assert_allclose(dyaw, 0, atol=1e-5)
    assert n_total > 0


REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow  # about 2 s each: the LightningCLI parser of the whole schema
@pytest.mark.parametrize(("stack", "expect"), [
    (["demo.yaml"], {("data", "transform", "grid", "x_min_m"): -40.0,
                     ("data", "transform", "anchor_prune"): "non_ground",
                     ("data", "augment"): None, ("model", "rpn", "batch_size"): 128,
                     ("model", "backbone", "crop_size"): 7}),
    (["ablation.yaml"], {("data", "augment", "gt_samples"): {"Car": 10},
                         ("data", "augment", "flip_p"): 0.5,
                         ("model", "optimizer", "lr_decay_steps"): 700}),
    (["data/synthetic.yaml", "data/paper_resolution.yaml", "data/plane.yaml", "model/cpu.yaml",
      "trainer/cpu.yaml"],
     {("data", "transform", "grid", "cell_size_m"): 0.1,
      ("data", "transform", "grid", "y_min_m"): -30.0, ("data", "transform", "ground"): "plane",
      ("model", "rpn", "crop_channels"): 8, ("model", "roi", "batch_size"): 128}),
    (["data/kitti_object.yaml", "model/paper.yaml", "trainer/gpu.yaml"],
     {("data", "transform", "grid", "x_min_m"): 0.0, ("data", "loader", "epoch_length"): 3712,
      ("model", "backbone", "widths"): [32, 64, 128, 256]}),
])
def test_every_config_parses_and_stacks(stack, expect, capsys):
    """The shipped configs are in the records' nested form; a later file changes only the
    settings it names."""
    args = [a for name in stack for a in ("--config", str(REPO / "configs" / name))]
    with pytest.raises(SystemExit) as exc:
        main(["fit", *args, "--print_config"])
    assert exc.value.code in (0, None)
    printed = yaml.safe_load(capsys.readouterr().out)
    for path, value in expect.items():
        got = printed
        for key in path:
            got = got[key]
        assert got == value, path
