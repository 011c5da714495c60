"""gadet.models.data: shard listing, decoding, the frame encoder, collate and the data module.

Shards are written here with ``webdataset.TarWriter`` in the sample format of docs/design.md
(the shard format), on a tiny 20 x 20 m grid at 0.4 m so that every test stays fast.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import webdataset as wds

from gadet.geometry.grid import BevGrid
from gadet.models.batch import Batch
from gadet.models.data import (
    IGNORED_CLASS,
    AugmentSettings,
    EncodedFrame,
    FrameEncoder,
    ShardDataModule,
    collate,
    decode_sample,
    expand_shards,
)
from gadet.models.settings import LoaderSettings
from gadet.models.transform import TransformSettings

GROUND_Z = -1.7
SIZES = {"Car": [3.9, 1.6, 1.56], "Pedestrian": [0.8, 0.6, 1.73], "Cyclist": [1.76, 0.6, 1.73]}
TINY_GRID = BevGrid(-10.0, 10.0, -10.0, 10.0, -3.0, 3.0, 0.4)
TINY_LOADER = LoaderSettings(batch_size=2, num_workers=0, epoch_length=3)


def npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.ascontiguousarray(a), allow_pickle=False)
    return buf.getvalue()


def tiny_frame(rng: np.random.Generator, n_ground: int = 300):
    """A flat ground at GROUND_Z, one Car with points on its faces, one DontCare, one Van."""
    ground = np.column_stack([
        rng.uniform(-9.5, 9.5, n_ground), rng.uniform(-9.5, 9.5, n_ground),
        np.full(n_ground, GROUND_Z), rng.uniform(0, 1, n_ground),
    ])
    car = np.array([3.0, 2.0, GROUND_Z + 0.78, 3.9, 1.6, 1.56, 0.3])
    local = rng.uniform(-0.5, 0.5, (60, 3)) * car[3:6]
    c, s = math.cos(car[6]), math.sin(car[6])
    car_pts = np.column_stack([
        car[0] + c * local[:, 0] - s * local[:, 1], car[1] + s * local[:, 0] + c * local[:, 1],
        car[2] + local[:, 2], np.full(60, 0.5),
    ])
    boxes = np.array([car, [-5.0, -5.0, -1.0, 2.0, 2.0, 2.0, 0.0],
                      [6.0, -6.0, -0.9, 5.0, 2.0, 1.8, 0.0]], np.float32)
    points = np.concatenate([ground, car_pts]).astype(np.float32)
    return points, boxes, ("Car", "DontCare", "Van")


def write_shards(out: Path, *, n_shards: int, per_shard: int, seed: int = 0) -> list[str]:
    """``n_shards`` tars of ``per_shard`` tiny frames; frame ids count 0.. over all shards."""
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    k = 0
    for s in range(n_shards):
        with wds.TarWriter(str(out / f"train-{s:06d}.tar"), mtime=0) as w:
            for _ in range(per_shard):
                points, boxes, names = tiny_frame(rng, n_ground=200 + 10 * k)
                m = len(names)
                w.write({
                    "__key__": f"synthetic__d0__{k:06d}",
                    "points.npy": npy(points), "boxes.npy": npy(boxes),
                    "labels.json": json.dumps({
                        "names": list(names), "truncation": [0.0] * m, "occlusion": [0] * m,
                        "alpha_rad": [-10.0] * m, "bbox_2d": [[-1.0] * 4] * m,
                        "score": [None] * m, "track_id": [-1] * m,
                    }).encode(),
                    "meta.json": json.dumps({
                        "source": "synthetic", "drive": "d0", "frame_id": f"{k:06d}",
                        "timestamp_s": 0.1 * k, "fov": "360", "calib": None,
                        "format_version": 1, "extras": {},
                    }).encode(),
                })
                k += 1
    return sorted(str(p) for p in out.glob("*.tar"))


def tiny_encoder(**kw) -> FrameEncoder:
    return FrameEncoder(grid=TINY_GRID, classes=["Car", "Pedestrian", "Cyclist"],
                        anchor_sizes=SIZES, window_m=2.0, **kw)


# -- shard listing and decoding --------------------------------------------------------------------


def test_expand_shards_directory_glob_and_braces(tmp_path):
    urls = write_shards(tmp_path / "s", n_shards=3, per_shard=1)
    (tmp_path / "s" / "notes.txt").write_text("not a shard")
    assert expand_shards(str(tmp_path / "s")) == urls
    assert expand_shards(str(tmp_path / "s" / "train-*.tar")) == urls
    assert expand_shards(str(tmp_path / "s" / "train-{000000..000002}.tar")) == urls
    with pytest.raises(ValueError, match="no \\*.tar"):
        expand_shards(str(tmp_path))
    with pytest.raises(ValueError, match="do not exist"):
        expand_shards(str(tmp_path / "s" / "train-{000000..000004}.tar"))


def test_decode_sample_roundtrip_and_missing_member(tmp_path):
    urls = write_shards(tmp_path, n_shards=1, per_shard=2)
    samples = list(wds.DataPipeline(wds.SimpleShardList(urls), wds.tarfile_to_samples()))
    frame = decode_sample(samples[1])
    points, boxes, names = tiny_frame(np.random.default_rng(0))  # frame 0 of the same rng
    assert (frame.source, frame.drive, frame.frame_id) == ("synthetic", "d0", "000001")
    assert frame.names == names and frame.boxes.dtype == np.float32
    assert decode_sample(samples[0]).points.shape == (200 + 60, 4)
    broken = dict(samples[0])
    del broken["boxes.npy"]
    with pytest.raises(ValueError, match="boxes.npy") as err:
        decode_sample(broken)
    assert urls[0] in str(err.value) and "synthetic__d0__000000" in str(err.value)


# -- collate ---------------------------------------------------------------------------------------


#: 4 x 3 cells of 0.5 m; a 0.5 m lattice of one 1 m cube class: L = 12 points, A = 24 anchors.
_COLLATE_GRID = BevGrid(0.0, 2.0, 0.0, 1.5, -3.0, 3.0, 0.5)


def _encoded(n_points: int, n_boxes: int, fid: str, ground_z: float = 0.0,
             grid: BevGrid = _COLLATE_GRID) -> EncodedFrame:
    from gadet.geometry.anchors import lattice_plan

    plan = lattice_plan(grid, {"Car": (1.0, 1.0, 1.0)}, stride_m=0.5)
    return EncodedFrame(
        bev=np.ones((6, 4, 3), np.float32), lattice=plan,
        anchor_ground_z=np.full(12, ground_z, np.float32), anchor_valid=np.ones(24, bool),
        gt_boxes=np.arange(7 * n_boxes, dtype=np.float32).reshape(n_boxes, 7) + 1,
        gt_classes=np.arange(n_boxes, dtype=np.int64), points=np.ones((n_points, 4), np.float32),
        frame_id=fid,
    )


def test_collate_pads_boxes_and_points():
    batch = collate([_encoded(3, 2, "a", ground_z=-1.5), _encoded(5, 0, "b")])
    assert isinstance(batch, Batch) and len(batch) == 2
    assert batch.bev.shape == (2, 6, 4, 3) and batch.anchors.dense().shape == (2, 24, 7)
    assert batch.gt_boxes.shape == (2, 2, 7) and batch.points.shape == (2, 5, 4)
    assert batch.gt_classes.tolist() == [[0, 1], [IGNORED_CLASS, IGNORED_CLASS]]
    assert torch.all(batch.gt_boxes[1] == 0) and batch.gt_boxes[0, 1, 0] == 8.0
    assert batch.points_valid.tolist() == [[True] * 3 + [False] * 2, [True] * 5]
    assert torch.all(batch.points[0, 3:] == 0)
    assert batch.frame_ids == ["a", "b"]
    assert batch.gt_classes.dtype == torch.int64 and batch.anchors.valid.dtype == torch.bool
    # z = ground + h / 2; the first anchor stands at the first lattice point (0.25, 0.25), yaw 0
    boxes = batch.anchors.dense()
    assert boxes[0, :, 2].tolist() == [-1.0] * 24 and boxes[1, :, 2].tolist() == [0.5] * 24
    assert boxes[0, 0].tolist() == [0.25, 0.25, -1.0, 1.0, 1.0, 1.0, 0.0]
    assert batch.anchors.lattice.point.tolist() == [k // 2 for k in range(24)]
    # the lattice tensors are made once, not per batch
    assert collate([_encoded(1, 0, "c")]).anchors.lattice is batch.anchors.lattice


def test_collate_all_empty_and_mismatch():
    batch = collate([_encoded(0, 0, "a"), _encoded(0, 0, "b")])
    assert batch.gt_boxes.shape == (2, 0, 7) and batch.points.shape == (2, 0, 4)
    # another plan of the same anchors (made apart, e.g. by a second encoder) collates
    from gadet.geometry.anchors import _lattice_plan

    twin = _encoded(1, 0, "t")
    twin = EncodedFrame(**{**twin.__dict__, "lattice": _lattice_plan.__wrapped__(
        _COLLATE_GRID, (("Car", (1.0, 1.0, 1.0)),), 0.5, (0.0, float(np.pi / 2)))})
    assert twin.lattice is not _encoded(0, 0, "a").lattice
    assert len(collate([_encoded(1, 1, "a"), twin])) == 2
    odd = _encoded(1, 1, "c", grid=BevGrid(0.0, 2.0, 0.0, 1.0, -3.0, 3.0, 0.5))
    with pytest.raises(ValueError, match="different encoders"):
        collate([_encoded(1, 1, "a"), odd])
    with pytest.raises(ValueError, match="at least one"):
        collate([])


def test_anchors_from_boxes_round_trip_and_checks():
    from gadet.models.batch import Anchors

    boxes = torch.tensor([
        [[1.0, 2.0, -1.0, 4.0, 2.0, 1.5, 0.0], [3.0, 2.0, -0.5, 4.0, 2.0, 1.5, 1.0]],
        [[1.0, 2.0, 0.25, 4.0, 2.0, 1.5, 0.0], [3.0, 2.0, 0.0, 4.0, 2.0, 1.5, 1.0]],
    ])
    valid = torch.tensor([[True, False], [True, True]])
    anchors = Anchors.from_boxes(boxes, valid)
    assert torch.equal(anchors.dense(), boxes) and len(anchors) == 2
    assert torch.equal(anchors.boxes(1, torch.tensor([1])), boxes[1, 1:])
    moved = anchors.to("cpu")
    assert torch.equal(moved.dense(), boxes) and torch.equal(moved.valid, valid)
    shifted = boxes.clone()
    shifted[1, 0, 0] += 1.0  # x differs between frames: not one lattice
    with pytest.raises(ValueError, match="more than z"):
        Anchors.from_boxes(shifted, valid)
    with pytest.raises(ValueError, match="valid"):
        Anchors(anchors.lattice, anchors.ground_z, valid[:, :1])


# -- the encoder -----------------------------------------------------------------------------------


def test_encoder_crops_points_and_filters_gt():
    enc = tiny_encoder()
    pts = np.array([[0, 0, 0, 1], [10.0, 0, 0, 1], [-10.0, 0, 0, 1], [0, 0, 3.5, 1],
                     [9.99, -9.99, -2.99, 1]], np.float32)
    assert enc.crop_points(pts).tolist() == pts[[0, 2, 4]].tolist()
    boxes = np.array([[1, 1, 0, 1, 1, 1, 0], [2, 2, 0, 1, 1, 1, 0], [3, 3, 0, 1, 1, 1, 0],
                      [30, 0, 0, 1, 1, 1, 0], [4, 4, 0, 1, 1, 1, 0]], np.float32)
    kept, cls = enc.filter_gt(boxes, ("Cyclist", "DontCare", "Van", "Car", "Car"))
    assert kept[:, 0].tolist() == [1.0, 3.0, 4.0]  # DontCare and the box outside are dropped
    assert cls.tolist() == [2, IGNORED_CLASS, 0]


@pytest.mark.parametrize("grid", [BevGrid(cell_size_m=0.2),
                                  BevGrid(x_min_m=-0.1, x_max_m=30.3, y_min_m=-7.7, y_max_m=7.7,
                                          z_min_m=-2.1, z_max_m=1.3, cell_size_m=0.2)])
def test_compiled_crop_is_the_numpy_one(grid, monkeypatch, kitti_training):
    """Bounds that float32 cannot hold exactly (0.1, 7.7, ...) are compared as NumPy does."""
    from gadet.geometry import _kernels

    sweep = kitti_training / "velodyne/000003.bin"
    real = np.fromfile(sweep, np.float32).reshape(-1, 4)
    rng = np.random.default_rng(0)
    edges = np.array([grid.x_min_m, grid.x_max_m, grid.y_min_m, grid.y_max_m], np.float32)
    odd = rng.uniform(-60, 60, (20_000, 4)).astype(np.float32)
    odd[:4000, 0] = rng.choice(edges, 4000)  # exactly on the bounds
    odd[4000:5000, 1] = rng.choice(edges, 1000)
    odd[5000:5100] = np.nan
    odd[5100:5200, 2] = [grid.z_min_m, grid.z_max_m] * 50
    encoder = FrameEncoder(grid=grid, classes=["Car"], anchor_sizes={"Car": [3.9, 1.6, 1.56]})
    for pts in (real, odd, odd[::3], real[:0], odd[:, :3], np.c_[odd, odd[:, :2]]):
        out = {}
        for flag in ("0", "1"):
            monkeypatch.setenv("GADET_NUMBA", flag)
            _kernels.numba_enabled.cache_clear()
            out[flag] = encoder.crop_points(pts)
        monkeypatch.delenv("GADET_NUMBA")
        _kernels.numba_enabled.cache_clear()
        assert out["1"].dtype == np.float32 and out["1"].flags.c_contiguous
        np.testing.assert_array_equal(out["0"], out["1"])
    assert 0 < len(encoder.crop_points(real)) < len(real)


def test_encoder_rejects_bad_settings_and_input():
    with pytest.raises(ValueError, match="missing \\['Cyclist'\\]"):
        FrameEncoder(grid=TINY_GRID, classes=["Car", "Cyclist"], anchor_sizes={"Car": [4, 2, 1.5]})
    with pytest.raises(ValueError, match="ground must be"):
        tiny_encoder(ground="mesh")
    with pytest.raises(ValueError, match="points must be \\(N, 4\\)"):
        tiny_encoder().encode(np.zeros((3, 3), np.float32), np.zeros((0, 7), np.float32), ())


@pytest.mark.parametrize("ground", ["surface", "plane"])
def test_encoder_empty_frame(ground):
    enc = tiny_encoder(ground=ground)
    e = enc.encode(np.zeros((0, 4), np.float32), np.zeros((0, 7), np.float32), (), frame_id="x")
    n_x, n_y = TINY_GRID.shape
    assert (n_x, n_y) == (50, 50)
    assert e.bev.shape == (6, 50, 50) and e.bev.dtype == np.float32 and not e.bev.any()
    assert e.anchor_ground_z.shape == (len(enc.lattice.lattice_cell),)
    assert np.isfinite(e.anchor_ground_z).all()
    assert e.anchors.shape[1] == 7 and np.isfinite(e.anchors).all()
    assert not e.anchor_valid.any()
    assert e.gt_boxes.shape == (0, 7) and e.gt_classes.shape == (0,) and e.points.shape == (0, 4)
    batch = collate([e])
    assert batch.gt_boxes.shape == (1, 0, 7) and batch.points_valid.shape == (1, 0)


@pytest.mark.parametrize("ground", ["surface", "plane"])
def test_encoder_flat_ground_frame(ground):
    enc = tiny_encoder(ground=ground)
    # Dense enough (about 8 ground points per m^2) that every 2 m min-filter window sees the
    # ground: a window holding only the car's points would rightly put the surface on them.
    points, boxes, names = tiny_frame(np.random.default_rng(1), n_ground=3000)
    e = enc.encode(points, boxes, names, frame_id="synthetic/d0/000001")
    # Anchors: 0.5 m lattice over 20 x 20 m, 3 sizes x 2 yaws, the same A for every frame.
    a = e.anchors.shape[0]
    assert a == enc.encode(points[:5], boxes[:0], ()).anchors.shape[0]
    assert e.anchor_class.shape == (a,) and set(e.anchor_class.tolist()) == {0, 1, 2}
    # Flat ground: kept anchors stand on it (z = ground + h / 2).
    kept = e.anchors[e.anchor_valid]
    assert len(kept) > 0
    np.testing.assert_allclose(kept[:, 2] - kept[:, 5] / 2, GROUND_Z, atol=0.05)
    # The ground under the lattice points is at GROUND_Z (filled where their cell is empty);
    # BEV density is set exactly where points fall.
    np.testing.assert_allclose(e.anchor_ground_z, GROUND_Z, atol=0.05)
    i, j, inside = TINY_GRID.cell_index(points)
    occupied = np.zeros(TINY_GRID.shape, bool)
    occupied[i[inside], j[inside]] = True
    assert np.array_equal(e.bev[-1] > 0, occupied)
    # GT: DontCare dropped, Van ignored (-1).
    assert e.gt_classes.tolist() == [0, IGNORED_CLASS]
    np.testing.assert_array_equal(e.gt_boxes, boxes[[0, 2]])


def test_encoder_does_not_change_inputs():
    points, boxes, names = tiny_frame(np.random.default_rng(2))
    p0, b0 = points.copy(), boxes.copy()
    tiny_encoder().encode(points, boxes, names)
    assert np.array_equal(points, p0) and np.array_equal(boxes, b0)


# -- the data module -------------------------------------------------------------------------------


def tiny_module(tmp_path: Path, *, grid: BevGrid = TINY_GRID, augment=None, seed: int = 7,
                **loader) -> ShardDataModule:
    """Every split reads ``tmp_path``; ``loader`` changes :data:`TINY_LOADER`'s fields."""
    spec = str(tmp_path)
    return ShardDataModule(spec, spec, spec, spec, transform=TransformSettings(grid=grid),
                           loader=replace(TINY_LOADER, **loader), augment=augment, seed=seed)


def test_module_init_does_no_io_and_exposes_grid(tmp_path):
    dm = ShardDataModule(train_shards=str(tmp_path / "absent"),
                         transform=TransformSettings(grid=TINY_GRID))
    assert dm.grid == TINY_GRID and dm.encoder.grid == TINY_GRID
    hp = dm.hparams  # plain values, as a checkpoint holds them
    assert hp.transform["grid"]["cell_size_m"] == 0.4
    assert hp.transform["classes"] == ["Car", "Pedestrian", "Cyclist"]
    assert hp.loader == {"batch_size": 2, "num_workers": 2, "epoch_length": 1000,
                         "shuffle_buffer": 64, "retain_freed_memory": True}
    assert hp.augment["gt_samples"] == {"Car": 15, "Pedestrian": 10, "Cyclist": 10}
    assert dm.augment_settings == AugmentSettings()
    with pytest.raises(ValueError, match="absent"):
        dm.setup("fit")


def test_module_takes_the_plain_form_and_checks_it():
    dm = ShardDataModule(loader={"batch_size": 1}, augment={"flip_p": 0.0})
    assert dm.loader_settings == LoaderSettings(batch_size=1)
    assert dm.augment_settings == AugmentSettings(flip_p=0.0)
    with pytest.raises(ValueError, match="ShardDataModule: LoaderSettings: need batch_size >= 1"):
        ShardDataModule(loader={"batch_size": 0})
    with pytest.raises(ValueError, match=r"ShardDataModule: AugmentSettings: flip_p must be in"):
        ShardDataModule(augment={"flip_p": 2.0})
    with pytest.raises(ValueError, match="ShardDataModule: on_damaged must be"):
        ShardDataModule(on_damaged="ignore")


def test_module_val_reads_every_frame_once_in_order(tmp_path):
    write_shards(tmp_path, n_shards=2, per_shard=3)
    dm = tiny_module(tmp_path)
    dm.setup("validate")
    batches = list(dm.val_dataloader())
    assert [len(b) for b in batches] == [2, 2, 2]
    ids = [f for b in batches for f in b.frame_ids]
    assert ids == [f"synthetic/d0/{k:06d}" for k in range(6)]
    b = batches[0]
    a = len(b.anchors.lattice)
    assert b.bev.shape == (2, 6, 50, 50) and b.anchors.ground_z.shape == (2, 40 * 40)
    assert b.anchors.dense().shape == (2, a, 7) and b.anchors.valid.shape == (2, a)
    assert b.anchors.lattice.class_index.shape == (a,) == (3 * 40 * 40 * 2,)
    assert b.anchors.lattice.class_index.dtype == torch.int64
    assert b.gt_boxes.shape == (2, 2, 7) and b.gt_classes.tolist() == [[0, -1], [0, -1]]
    # Frame k has 200 + 10 k ground points and 60 car points, all inside the grid.
    assert b.points.shape == (2, 270, 4)
    assert b.points_valid.sum(dim=1).tolist() == [260, 270]
    assert (b.points[0, 260:] == 0).all() and (b.points[0, :260, 3] >= 0).all()  # zero padding


def test_worker_batches_carry_the_same_anchors(tmp_path):
    """Batches made in a worker process (the lattice tensors pickled across) equal the
    in-process ones, anchors included, and every batch of a worker shares one lattice."""
    write_shards(tmp_path, n_shards=1, per_shard=4)
    runs = []
    for workers in (0, 1):
        dm = tiny_module(tmp_path, num_workers=workers)
        dm.setup("validate")
        runs.append(list(dm.val_dataloader()))
    (b0, b1), (w0, w1) = runs
    for mine, theirs in ((b0, w0), (b1, w1)):
        assert mine.frame_ids == theirs.frame_ids
        assert torch.equal(mine.bev, theirs.bev)
        assert torch.equal(mine.anchors.dense(), theirs.anchors.dense())
        assert torch.equal(mine.anchors.valid, theirs.anchors.valid)
    assert b0.anchors.lattice is b1.anchors.lattice


def test_module_train_epoch_length_and_seed(tmp_path):
    write_shards(tmp_path, n_shards=3, per_shard=2)

    def epoch_ids(seed, num_workers=0):
        dm = tiny_module(tmp_path, seed=seed, num_workers=num_workers)
        dm.setup("fit")
        loader = dm.train_dataloader()
        return [[f for b in loader for f in b.frame_ids] for _ in range(2)]

    e0, e1 = epoch_ids(7)
    assert len(e0) == 3 * 2 and len(e1) == 6  # epoch_length batches of batch_size frames
    assert epoch_ids(7) == [e0, e1]  # same seed, same stream
    assert e0 != e1  # the epoch enters the seed
    assert epoch_ids(8)[0] != e0
    w0, _ = epoch_ids(7, num_workers=2)
    assert len(w0) == 6 and set(w0) <= {f"synthetic/d0/{k:06d}" for k in range(6)}


def test_module_train_with_flip_rotation_scale(tmp_path):
    write_shards(tmp_path, n_shards=1, per_shard=2)
    wide = BevGrid(-20.0, 20.0, -20.0, 20.0, -3.0, 3.0, 0.4)  # holds every rotated point
    augment = AugmentSettings(rotation_max_rad=math.radians(30.0), scale_range=(0.9, 1.1))
    dm = tiny_module(tmp_path, grid=wide, augment=augment, epoch_length=2, batch_size=1)
    plain = tiny_module(tmp_path, grid=wide, batch_size=1)
    for m in (dm, plain):
        m.setup("fit")
    aug = list(dm.train_dataloader())
    ref = {b.frame_ids[0]: b for b in plain.val_dataloader()}
    assert len(aug) == 2
    for b in aug:
        r = ref[b.frame_ids[0]]
        n = int(r.points_valid.sum())
        assert int(b.points_valid.sum()) == n
        # Flip, rotation about z and scale move point k to factor * R (point k): the ratio of
        # the distances from the sensor is one factor for all points, in [0.9, 1.1].
        ratio = torch.linalg.norm(b.points[0, :n, :3], dim=1) / torch.linalg.norm(
            r.points[0, :n, :3], dim=1)
        assert 0.9 - 1e-4 <= ratio.mean().item() <= 1.1 + 1e-4
        torch.testing.assert_close(ratio, torch.full_like(ratio, ratio.mean().item()))
        assert not torch.equal(b.points[0, :n], r.points[0, :n])
        torch.testing.assert_close(b.points[0, :n, 3], r.points[0, :n, 3])


def _masks(rng):
    """Random masks of many sizes and densities, and lattices (many exact ties)."""
    for k in range(60):
        n0, n1 = (int(v) for v in rng.integers(1, 40, 2))
        invalid = rng.random((n0, n1)) > rng.choice([0.01, 0.1, 0.5, 0.9])
        if k % 3 == 0:
            invalid = np.ones((n0, n1), bool)
            invalid[:: int(rng.integers(1, 5)), :: int(rng.integers(1, 5))] = False
        if invalid.all():
            invalid[0, -1] = False
        yield invalid


def test_compiled_feature_transform_is_scipys():
    """The numba twin picks the very cells SciPy's transform picks, ties included."""
    pytest.importorskip("numba")
    from scipy import ndimage

    from gadet.geometry._kernels import fill as _kernels

    rng = np.random.default_rng(0)
    for invalid in _masks(rng):
        ii, jj = ndimage.distance_transform_edt(invalid, return_distances=False,
                                                return_indices=True)
        got0, got1 = np.empty(invalid.shape, np.int32), np.empty(invalid.shape, np.int32)
        _kernels.feature_transform(invalid, got0, got1)
        np.testing.assert_array_equal(got0, ii)
        np.testing.assert_array_equal(got1, jj)


def test_fill_within_reach_is_the_transforms_fill():
    """The column scan fills the very cells that SciPy's transform cut at k does, ties included
    (lattices of valid cells tie everywhere), at every reach up to its limit."""
    pytest.importorskip("numba")
    from gadet.geometry._kernels import fill as _kernels
    from gadet.geometry.ground import GroundSurface

    rng = np.random.default_rng(4)
    for invalid in _masks(rng):
        grid = BevGrid(0.0, invalid.shape[0] * 0.5, 0.0, invalid.shape[1] * 0.5, -3, 3, 0.5)
        height = rng.normal(-1.7, 0.3, invalid.shape).astype(np.float32)
        height[invalid] = np.nan
        for k in (0.5, 1.0, 1.5, 2.0, 3.7, 8.0, float(_kernels.MAX_SCAN_REACH)):
            out = np.full(invalid.shape, 7.0, np.float32)
            scratch = np.empty(invalid.shape, np.int32)
            _kernels.fill_within_reach(height, invalid, int(np.floor(k)), k * k, scratch, out)
            np.testing.assert_array_equal(out, GroundSurface(grid, height).fill(k).height)


def test_fill_nearest_is_the_surface_fill(numba_path):
    """fill_nearest == GroundSurface.fill(np.inf).height, on both paths; all-valid and all-empty
    grids come back as copies."""
    from gadet.geometry.ground import GroundSurface
    from gadet.models.data.encoder import fill_nearest

    rng = np.random.default_rng(1)
    for invalid in _masks(rng):
        grid = BevGrid(0.0, invalid.shape[0] * 0.5, 0.0, invalid.shape[1] * 0.5, -3, 3, 0.5)
        height = rng.normal(-1.7, 0.3, invalid.shape).astype(np.float32)
        height[invalid] = np.nan
        ref = GroundSurface(grid, height).fill(np.inf).height
        got = fill_nearest(height)
        assert got.dtype == np.float32 and got is not height
        np.testing.assert_array_equal(got, ref)
    full = np.zeros((3, 4), np.float32)
    assert fill_nearest(full) is not full and (fill_nearest(full) == 0).all()
    assert np.isnan(fill_nearest(np.full((3, 4), np.nan, np.float32))).all()


def test_nearest_heights_at_is_the_fill_at_those_cells(numba_path):
    """nearest_heights_at == fill_nearest(height).reshape(-1)[cells] on both paths, ties included
    (lattices of valid cells tie everywhere), at every cell, at a few unsorted cells and at none."""
    from gadet.models.data.encoder import fill_nearest, nearest_heights_at

    rng = np.random.default_rng(5)
    for invalid in _masks(rng):
        height = rng.normal(-1.7, 0.3, invalid.shape).astype(np.float32)
        height[invalid] = np.nan
        ref = fill_nearest(height).reshape(-1)
        every = np.arange(invalid.size)
        np.testing.assert_array_equal(nearest_heights_at(height, every), ref)
        some = rng.choice(invalid.size, size=min(7, invalid.size), replace=False)
        np.testing.assert_array_equal(nearest_heights_at(height, some), ref[some])
        assert nearest_heights_at(height, every[:0]).shape == (0,)
    full = np.arange(12, dtype=np.float32).reshape(3, 4)
    assert nearest_heights_at(full, np.array([11, 0])).tolist() == [11.0, 0.0]
    assert np.isnan(nearest_heights_at(np.full((3, 4), np.nan, np.float32), [0, 5])).all()
    # hand-worked, on a 3 x 4 grid with valid cells (0, 0) = 2.0 and (2, 2) = 5.0: (1, 3) is
    # sqrt(10) from the first and sqrt(2) from the second; (1, 1) and (2, 0) are as far from
    # both (sqrt(2), 2), and the transform takes the one in the earlier column, (0, 0)
    hand = np.full((3, 4), np.nan, np.float32)
    hand[0, 0], hand[2, 2] = 2.0, 5.0
    got = nearest_heights_at(hand, np.array([1 * 4 + 3, 1 * 4 + 1, 2 * 4 + 0]))
    assert got.tolist() == [5.0, 2.0, 2.0]


def test_encode_equals_the_direct_composition():
    """encode (the filled heights handed on, one binning) == the stages called one by one with
    the ground model asked each time, on a frame with empty cells to fill."""
    from gadet.geometry.anchors import generate_anchors
    from gadet.geometry.bev import bev_features
    from gadet.geometry.ground import GroundSurface, estimate_ground_surface

    rng = np.random.default_rng(3)
    points, boxes, names = tiny_frame(rng, n_ground=150)
    enc = FrameEncoder(grid=TINY_GRID, classes=("Car", "Pedestrian", "Cyclist"),
                       anchor_sizes=SIZES)
    e = enc.encode(points, boxes, names)
    pts = enc.crop_points(points)
    surface = estimate_ground_surface(pts, TINY_GRID, window_m=enc.window_m)
    assert surface.valid.mean() < 0.9  # the fill has work to do
    model = GroundSurface(TINY_GRID, surface.fill(np.inf).height)
    lattice_cells = enc.lattice.lattice_cell
    assert not surface.valid.reshape(-1)[lattice_cells].all()  # some lattice cells need the fill
    np.testing.assert_array_equal(e.anchor_ground_z,
                                  model.height_grid(TINY_GRID).reshape(-1)[lattice_cells])
    np.testing.assert_array_equal(e.bev, bev_features(pts, TINY_GRID, model))
    a = generate_anchors(pts, TINY_GRID, model, enc.anchor_sizes)
    np.testing.assert_array_equal(e.anchors, a.boxes)
    np.testing.assert_array_equal(e.anchor_valid, a.keep)
    np.testing.assert_array_equal(e.anchor_class, a.class_index)
    # the batch's boxes (lattice + ground in torch) are generate_anchors's, bit for bit
    batch = collate([e])
    np.testing.assert_array_equal(batch.anchors.dense()[0].numpy(), a.boxes)
    kept = torch.nonzero(batch.anchors.valid[0]).flatten()
    np.testing.assert_array_equal(batch.anchors.boxes(0, kept).numpy(), a.boxes[a.keep])
    keep = ((points[:, 0] >= -10) & (points[:, 0] < 10) & (points[:, 1] >= -10)
            & (points[:, 1] < 10) & (points[:, 2] >= -3) & (points[:, 2] < 3))
    np.testing.assert_array_equal(e.points, points[keep])



@pytest.mark.parametrize("cell", [0.2, 0.1, 0.3])
def test_scene_ground_is_the_surface_of_the_cropped_frame(cell, kitti_training):
    """FrameEncoder.scene_ground (GT sampling's surface, without the crop where the binning
    drops what the crop drops) equals the surface of crop_points: on a KITTI sweep with points
    put on and just inside every bound, and on a frame with a NaN row (the crop drops it)."""
    from gadet.geometry.grid import BevGrid

    grid = BevGrid(x_min_m=-30.0, x_max_m=30.0, y_min_m=-20.1, y_max_m=19.8, cell_size_m=cell)
    enc = FrameEncoder(grid=grid, classes=["Car"], anchor_sizes={"Car": [3.9, 1.6, 1.56]})
    pts = np.fromfile(kitti_training / "velodyne/000002.bin", np.float32).reshape(-1, 4)
    f32 = np.float32
    edges = []
    for x in (grid.x_min_m, grid.x_max_m):
        for y in (grid.y_min_m, grid.y_max_m):
            for z in (grid.z_min_m, grid.z_max_m, -1.5):
                for d in (0.0, -1.0, 1.0):  # on the bound, one float32 step inside or outside
                    edges.append([np.nextafter(f32(v), f32(v + d)) for v in (x, y, z)] + [0.5])
    frame = np.vstack([pts, np.array(edges, np.float32)])
    # at 0.2 m the 39.9 m along y make 199.5 cells, so the grid's 200 reach 0.1 m past y_max
    # and the binning keeps points the crop drops: scene_ground crops; at 0.1 and 0.3 m the
    # cells end on the bounds and it takes the frame as it is
    assert enc._surface_drops_outside == (cell != 0.2)
    for p in (frame, np.vstack([frame, [[np.nan, 0, 0, 0]]]).astype(np.float32)):
        ref = enc.ground_model(enc.crop_points(p), filled=False)
        got = enc.scene_ground(p)
        np.testing.assert_array_equal(got.height, ref.height)
        assert np.isfinite(ref.height).sum() > 1000
