"""Tests of gadet.models.lit.GroundAwareDetector: training steps, determinism, checkpoints.

Batches are built directly from a toy scene (flat ground + car clusters), so these tests need
nothing of the data module.
"""

import math

import lightning as L
import numpy as np
import pytest
import torch

from gadet.geometry.boxes import points_in_boxes
from gadet.geometry.grid import BevGrid
from gadet.models.batch import Anchors, Batch
from gadet.models.detector import Detections
from gadet.models.lit import GroundAwareDetector
from gadet.models.settings import (
    BackboneSettings,
    OptimizerSettings,
    RoiSettings,
    RpnSettings,
    from_plain,
)
from gadet.models.transform import TransformSettings

GROUND_Z = -1.7
CAR = (3.9, 1.6, 1.56)
TINY = {
    # one class: the transform settings' default is KITTI's three
    "transform": TransformSettings(grid=BevGrid(-10.0, 10.0, -10.0, 10.0, cell_size_m=0.4),
                                   classes=("Car",), anchor_sizes={"Car": CAR}),
    "backbone": BackboneSettings(widths=(16, 32, 32), convs_per_stage=1, feature_channels=16),
    "rpn": RpnSettings(hidden=(64,), batch_size=128, pre_nms_top_n=(512, 256),
                       post_nms_top_n=(64, 32)),
    "roi": RoiSettings(hidden=(64,), batch_size=64, score_threshold=0.3),
    "optimizer": OptimizerSettings(learning_rate=3e-3),
}


def toy_batch(seed: int, n_cars: int = 3) -> Batch:
    """A one-frame Batch of a flat ground with car clusters, encoded by hand."""
    rng = np.random.default_rng(seed)
    xs = np.arange(-10, 10, 0.25)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    pts = [np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, GROUND_Z), np.full(gx.size, 0.3)], 1)]
    boxes = []
    while len(boxes) < n_cars:
        b = [rng.uniform(-7, 7), rng.uniform(-7, 7), GROUND_Z + CAR[2] / 2, *CAR]
        b.append(rng.uniform(-math.pi, math.pi))
        if all(math.hypot(b[0] - o[0], b[1] - o[1]) > 5 for o in boxes):
            boxes.append(b)
    boxes_a = np.array(boxes, np.float32)
    for b in boxes_a:
        u = rng.uniform(-0.5, 0.5, (300, 3)) * b[3:6]
        c, s = math.cos(b[6]), math.sin(b[6])
        x = b[0] + u[:, 0] * c - u[:, 1] * s
        y = b[1] + u[:, 0] * s + u[:, 1] * c
        pts.append(np.stack([x, y, b[2] + u[:, 2], np.full(300, 0.8)], 1))
    points = np.concatenate(pts).astype(np.float32)
    points = points[~(points_in_boxes(points, boxes_a).any(1) & (points[:, 2] < GROUND_Z + 0.1))]
    n = 50
    i = np.clip(((points[:, 0] + 10) / 0.4).astype(int), 0, n - 1)
    j = np.clip(((points[:, 1] + 10) / 0.4).astype(int), 0, n - 1)
    h = points[:, 2] - GROUND_Z
    bev = np.zeros((6, n, n), np.float32)
    edges = np.linspace(-0.2, 2.3, 6)
    for k in range(5):
        m = (h >= edges[k]) & (h < edges[k + 1])
        np.maximum.at(bev[k], (i[m], j[m]), (h[m] - edges[k]) / 0.5)
    count = np.zeros((n, n))
    np.add.at(count, (i, j), 1)
    bev[5] = np.minimum(1, np.log1p(count) / np.log(16))
    ax = np.arange(-9.75, 10, 0.5)
    ax, ay = [a.ravel() for a in np.meshgrid(ax, ax, indexing="ij")]
    anchors = np.concatenate(
        [
            np.stack(
                [
                    ax,
                    ay,
                    np.full(ax.size, GROUND_Z + CAR[2] / 2),
                    *[np.full(ax.size, v) for v in CAR],
                    np.full(ax.size, yaw),
                ],
                1,
            )
            for yaw in (0.0, math.pi / 2)
        ]
    ).astype(np.float32)
    t = torch.from_numpy
    return Batch(
        bev=t(bev)[None],
        anchors=Anchors.from_boxes(t(anchors)[None], torch.ones(1, len(anchors), dtype=torch.bool)),
        gt_boxes=t(boxes_a)[None],
        gt_classes=torch.zeros(1, len(boxes_a), dtype=torch.long),
        points=t(points)[None],
        points_valid=torch.ones(1, len(points), dtype=torch.bool),
        frame_ids=[f"synthetic/toy/{seed:06d}"],
    )


def loader(batches):
    return torch.utils.data.DataLoader(batches, batch_size=None, collate_fn=lambda b: b)


class LossRecorder(L.Callback):
    def __init__(self):
        self.losses = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.losses.append(float(outputs["loss"]))


def fit(tmp_path, steps: int, seed: int = 0, **overrides):
    L.seed_everything(seed, verbose=False)
    model = GroundAwareDetector(**{**TINY, **overrides, "seed": seed})
    rec = LossRecorder()
    trainer = L.Trainer(
        max_steps=steps,
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=[rec],
        default_root_dir=tmp_path,
        enable_checkpointing=False,
        num_sanity_val_steps=0,
    )
    trainer.fit(model, loader([toy_batch(0)] * steps))
    return model, trainer, rec.losses


def test_same_seed_same_loss_curve_and_losses_logged(tmp_path):
    _, trainer, a = fit(tmp_path / "a", 4, seed=3)
    _, _, b = fit(tmp_path / "b", 4, seed=3)
    _, _, c = fit(tmp_path / "c", 4, seed=4)
    assert len(a) == 4 and a == b
    assert a != c
    logged = set(trainer.logged_metrics)
    for term in (
        "rpn_objectness",
        "rpn_offsets",
        "roi_class",
        "roi_box",
        "roi_yaw",
        "roi_direction",
        "loss",
    ):
        assert f"train/{term}" in logged


def test_loss_falls_and_validation_recall_is_logged(tmp_path):
    model, trainer, losses = fit(tmp_path, 25)
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])
    metrics = trainer.validate(model, loader([toy_batch(0)]), verbose=False)[0]
    assert 0.0 <= metrics["val/recall_bev50"] <= 1.0
    preds = trainer.predict(model, loader([toy_batch(0)]))
    assert isinstance(preds[0][0], Detections) and preds[0][0].boxes.shape[1] == 7


def test_step_decay_schedule():
    opt = OptimizerSettings(learning_rate=3e-3, lr_decay_steps=2, lr_decay_gamma=0.5)
    model = GroundAwareDetector(**{**TINY, "optimizer": opt})
    conf = model.configure_optimizers()
    opt, sched = conf["optimizer"], conf["lr_scheduler"]["scheduler"]
    assert conf["lr_scheduler"]["interval"] == "step"
    lrs = []
    for _ in range(5):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    torch.testing.assert_close(torch.tensor(lrs), 3e-3 * torch.tensor([1, 1, 0.5, 0.5, 0.25]))


def test_checkpoint_loads_with_weights_only(tmp_path):
    model, trainer, _ = fit(tmp_path, 2)
    path = tmp_path / "m.ckpt"
    trainer.save_checkpoint(path)
    ckpt = torch.load(path, weights_only=True)
    assert ckpt["global_step"] == 2
    hp = ckpt["hyper_parameters"]
    assert set(hp) >= {"transform", "backbone", "rpn", "roi", "optimizer", "seed"}
    assert hp["transform"]["classes"] == ["Car"]
    assert hp["transform"]["grid"]["cell_size_m"] == 0.4
    assert hp["rpn"]["pre_nms_top_n"] == [512, 256] and hp["roi"]["score_threshold"] == 0.3

    def plain(v):
        if isinstance(v, dict):
            return all(isinstance(k, str) and plain(x) for k, x in v.items())
        if isinstance(v, list):
            return all(plain(x) for x in v)
        return v is None or isinstance(v, (str, int, float, bool))

    assert plain(hp)
    again = GroundAwareDetector.load_from_checkpoint(path, weights_only=True)
    # the records are rebuilt from the plain values, equal to the ones trained with
    assert again.transform_settings == TINY["transform"]
    assert again.model.rpn.settings == TINY["rpn"]
    assert again.model.roi_heads.settings == TINY["roi"]
    assert again.optimizer_settings == TINY["optimizer"]
    for p, q in zip(model.parameters(), again.parameters(), strict=True):
        assert torch.equal(p, q)


def test_records_or_their_plain_form_build_the_same_model():
    torch.manual_seed(0)
    a = GroundAwareDetector(**TINY)
    torch.manual_seed(0)
    b = GroundAwareDetector(**{**a.hparams})  # nested dicts, as a checkpoint holds them
    assert b.transform_settings == a.transform_settings
    assert from_plain(BackboneSettings, b.hparams.backbone) == TINY["backbone"]
    for (n, p), (m, q) in zip(a.named_parameters(), b.named_parameters(), strict=True):
        assert n == m and torch.equal(p, q)
    # the input has n_slices + 1 channels, the feature map the backbone's
    assert a.model.encoder.stages[0][0][0].in_channels == 6
    assert a.model.encoder.top.out_channels == 16


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="GroundAwareDetector: anchor_sizes"):
        GroundAwareDetector(transform={"classes": ["Car", "Tram"]})
    with pytest.raises(ValueError, match=r"GroundAwareDetector: RpnSettings: unknown settings "
                                         r"\['batch_sizes'\]"):
        GroundAwareDetector(rpn={"batch_sizes": 64})
    with pytest.raises(ValueError, match="GroundAwareDetector: BevGrid: x range"):
        GroundAwareDetector(transform={"grid": {"x_min_m": 0.0, "x_max_m": 0.0}})


class WeightsAtStart(L.Callback):
    def on_train_start(self, trainer, pl_module):
        self.state = {k: v.clone() for k, v in pl_module.state_dict().items()}


def test_init_from_starts_from_the_weights_with_a_fresh_schedule(tmp_path):
    source, trainer, _ = fit(tmp_path, 3)
    path = tmp_path / "source.ckpt"
    trainer.save_checkpoint(path)
    L.seed_everything(1, verbose=False)
    model = GroundAwareDetector(**{**TINY, "seed": 1, "init_from": str(path)})
    assert not torch.equal(next(model.parameters()), next(source.parameters()))  # other init
    seen = WeightsAtStart()
    again = L.Trainer(max_steps=1, accelerator="cpu", devices=1, logger=False,
                      enable_progress_bar=False, enable_model_summary=False, callbacks=[seen],
                      default_root_dir=tmp_path / "b", enable_checkpointing=False,
                      num_sanity_val_steps=0)
    again.fit(model, loader([toy_batch(0)]))
    for k, v in source.state_dict().items():
        assert torch.equal(seen.state[k], v), k
    # the schedule is this run's own: one step taken at the configured rate, not the source's
    assert again.global_step == 1
    assert again.lr_scheduler_configs[0].scheduler.last_epoch == 1
    assert model.hparams.init_from == str(path)


def test_load_weights_names_the_file(tmp_path):
    from gadet.models.lit import load_weights

    with pytest.raises(FileNotFoundError, match="nope.ckpt: no such checkpoint"):
        load_weights(str(tmp_path / "nope.ckpt"))
    bad = tmp_path / "bad.ckpt"
    torch.save({"weights": {}}, bad)
    with pytest.raises(ValueError, match="bad.ckpt: not a gadet checkpoint"):
        load_weights(str(bad))


def test_init_from_another_network_names_the_file(tmp_path):
    _, trainer, _ = fit(tmp_path, 1)
    path = tmp_path / "small.ckpt"
    trainer.save_checkpoint(path)
    wider = {**TINY, "backbone": BackboneSettings(widths=(16, 32, 64), convs_per_stage=1,
                                                   feature_channels=16)}
    model = GroundAwareDetector(**{**wider, "init_from": str(path)})
    again = L.Trainer(max_steps=1, accelerator="cpu", devices=1, logger=False,
                      enable_progress_bar=False, enable_model_summary=False,
                      default_root_dir=tmp_path / "b", enable_checkpointing=False,
                      num_sanity_val_steps=0)
    with pytest.raises(ValueError, match="small.ckpt: its weights do not fit this network"):
        again.fit(model, loader([toy_batch(0)]))
