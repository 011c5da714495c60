"""GT sampling on the 9 real KITTI frames (full sweeps), through the data module's augmentation:
the lidar's ring gaps must be bridged for anything to be pasted (AugmentSettings.gt_ground_gap_m).
"""

import numpy as np
import pytest

from gadet.datasets.kitti.object import KittiObjectDataset
from gadet.datasets.shards import read_gt_database, write_shards
from gadet.geometry.boxes import iou_bev
from gadet.geometry.grid import BevGrid
from gadet.geometry.ground import GroundSurface, estimate_ground_surface
from gadet.models.data import FrameEncoder
from gadet.models.data.augment import AugmentSettings, augment_frame, bridge_ring_gaps
from gadet.models.data.encoder import fill_within

SIZES = {"Car": [3.9, 1.6, 1.56], "Pedestrian": [0.8, 0.6, 1.73], "Cyclist": [1.76, 0.6, 1.73]}
QUOTAS = {"Car": 15, "Pedestrian": 10, "Cyclist": 10}


@pytest.fixture(scope="module")
def kitti(tmp_path_factory, kitti_object):
    frames = list(KittiObjectDataset(kitti_object, crop_fov=False))
    out = tmp_path_factory.mktemp("gt_db")
    write_shards(frames, out, split="train")
    return frames, read_gt_database(out / "gt_database.parquet", split="train")


def _encoder(cell_size_m):
    grid = BevGrid(cell_size_m=cell_size_m)
    return FrameEncoder(grid=grid, classes=list(SIZES), anchor_sizes=SIZES)


def _pasted(frames, db, encoder, gap_m):
    settings = AugmentSettings(gt_samples=QUOTAS, gt_ground_gap_m=gap_m, flip_p=0.0,
                               rotation_max_rad=0.0, scale_range=(1.0, 1.0))
    out = []
    for k, f in enumerate(frames):
        _, boxes, names, params = augment_frame(
            f.points, f.boxes, f.names, settings=settings, encoder=encoder, gt_database=db,
            rng=np.random.default_rng(k),
        )
        out.append((f, boxes, names, params.sampled))
    return out


@pytest.mark.parametrize("compiled", [False, True])
def test_fill_within_is_the_surface_fill(compiled, monkeypatch, kitti_training):
    from gadet.geometry import _kernels as _jit

    monkeypatch.setenv("GADET_NUMBA", "1" if compiled else "0")
    _jit.numba_enabled.cache_clear()
    try:
        pts = np.fromfile(kitti_training / "velodyne/000003.bin", np.float32).reshape(-1, 4)
        s = estimate_ground_surface(pts, BevGrid(cell_size_m=0.2))
        for k in (0, 1, 2.5, 3, 5, 12, 32, 32.5, 40):  # the scan up to 32, the transform above
            np.testing.assert_array_equal(fill_within(s.height, k), s.fill(k).height)
    finally:
        monkeypatch.delenv("GADET_NUMBA")
        _jit.numba_enabled.cache_clear()


def test_bridge_leaves_planes_and_zero_gaps_alone():
    s = GroundSurface(BevGrid(cell_size_m=0.5), np.full(BevGrid(cell_size_m=0.5).shape, np.nan,
                                                         np.float32))
    assert bridge_ring_gaps(s, 0.0) is s
    plane = object()
    assert bridge_ring_gaps(plane, 1.0) is plane
    with pytest.raises(ValueError, match="gt_ground_gap_m"):
        AugmentSettings(gt_ground_gap_m=-1.0)


def test_unbridged_ring_gaps_paste_nothing_bridged_ones_paste_free_objects(kitti):
    frames, db = kitti
    encoder = _encoder(0.2)
    none = _pasted(frames, db, encoder, gap_m=0.0)
    assert sum(len(s.names) for *_, s in none) == 0  # the failure this setting exists for
    runs = _pasted(frames, db, encoder, gap_m=1.0)
    counts = [len(s.names) for *_, s in runs]
    assert np.mean(counts) >= 5 and min(counts) >= 3
    for f, boxes, names, sampled in runs:
        n_old = len(f.boxes)
        assert len(boxes) == len(names) == n_old + len(sampled.names)
        np.testing.assert_array_equal(boxes[n_old:], sampled.boxes)
        # nothing collides: the pasted boxes overlap neither the frame's boxes nor each other
        iou = iou_bev(sampled.boxes.astype(np.float64), boxes.astype(np.float64))
        iou[np.arange(len(sampled.boxes)), n_old + np.arange(len(sampled.boxes))] = 0.0
        assert (iou == 0).all()
        # each stands on the frame's observed ground: its bottom within 0.1 m of the median
        # ground point under its footprint (the surface's own height there sits a bit low)
        surface = encoder.ground_model(encoder.crop_points(f.points), filled=False)
        ground = f.points[surface.is_ground(f.points, tolerance_m=0.2)]
        for box in sampled.boxes:
            near = np.hypot(ground[:, 0] - box[0], ground[:, 1] - box[1]) < 1.0
            assert near.sum() >= 3
            assert abs(box[2] - box[5] / 2 - np.median(ground[near, 2])) <= 0.1


def test_cropped_augmentation_encodes_as_the_encoders_crop(kitti):
    """augment_frame(crop=True) + encode(cropped=True), as the stream calls them, gives the
    encoding of augment_frame + encode on two real sweeps with GT sampling, flip, rotation and
    scale: the fused crop is the encoder's."""
    frames, db = kitti
    encoder = _encoder(0.2)
    settings = AugmentSettings(gt_samples=QUOTAS, flip_p=0.5)
    for k, f in enumerate(frames[:2]):
        runs, sizes = [], []
        for crop in (False, True):
            p, b, n, _ = augment_frame(f.points, f.boxes, f.names, settings=settings,
                                       encoder=encoder, gt_database=db,
                                       rng=np.random.default_rng(k), crop=crop)
            runs.append(encoder.encode(p, b, n, cropped=crop))
            sizes.append(len(p))
        full, fused = runs
        assert sizes[1] == len(fused.points) < sizes[0]  # the crop dropped points
        for name in ("points", "bev", "anchor_ground_z", "anchors", "anchor_valid", "gt_boxes",
                     "gt_classes"):
            np.testing.assert_array_equal(getattr(fused, name), getattr(full, name))


def test_object_parts_thin_the_frames_own_objects_first(kitti):
    """With part dropout on, the real frames' own labelled objects lose points before the GT
    sampling; the labels stay; off (the default) removes nothing."""
    frames, db = kitti
    encoder = _encoder(0.2)
    fixed = {"gt_samples": {}, "flip_p": 0.0, "rotation_max_rad": 0.0, "scale_range": (1.0, 1.0)}
    removed = 0
    for k, f in enumerate(frames):
        p0, b0, _, params0 = augment_frame(f.points, f.boxes, f.names,
                                           settings=AugmentSettings(**fixed), encoder=encoder,
                                           gt_database=db, rng=np.random.default_rng(k))
        assert params0.parts is None and len(p0) == len(f.points)
        p1, b1, _, params1 = augment_frame(f.points, f.boxes, f.names,
                                           settings=AugmentSettings(**fixed, part_drop_p=1.0),
                                           encoder=encoder, gt_database=db,
                                           rng=np.random.default_rng(k))
        np.testing.assert_array_equal(b1, b0)
        assert len(f.points) - len(p1) == params1.parts.removed.sum()
        removed += params1.parts.removed.sum()
    assert removed > 0
    with pytest.raises(ValueError, match="part_drop_p must be in"):
        AugmentSettings(part_drop_p=2.0)
    with pytest.raises(ValueError, match="part_keep_range"):
        AugmentSettings(part_keep_range=(0.9, 0.1))
