"""Tests of the prediction writer's 2D boxes: clipped to each frame's own image size.

KITTI images are not all 1242 x 375 (training frame 000076 is 1238 x 374). The calibration here
is :func:`default_calib` of 1242 x 375 (f = cx = 621, cy = 187.5, the camera at the lidar looking
along +x), so the 2D box of a lidar box is worked out by hand: for a box at x in [8, 12],
y in [-11, -9], z in [-1.75, -0.25], u = 621 + 621 * (-y) / x and v = 187.5 + 621 * (-z) / x
span u in [1086.75, 1474.875] and v in [200.4375, 323.34375]: it crosses the right edge.
"""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from gadet.datasets.frame import Frame, ObjectMeta
from gadet.datasets.kitti.calib import read_calib
from gadet.datasets.kitti.labels import read_label
from gadet.datasets.shards import frame_to_sample, sample_to_frame
from gadet.models.batch import FrameInfo
from gadet.models.cli import KittiPredictionWriter, default_calib, frame_image_size
from gadet.models.data.encoder import frame_info
from gadet.models.detector import Detections

BOX = [10.0, -10.0, -1.0, 4.0, 2.0, 1.5, 0.0]  # x in [8, 12], y in [-11, -9], z in [-1.75, -0.25]
LEFT, TOP, BOTTOM = 621 + 621 * 9 / 12, 187.5 + 621 * 0.25 / 12, 187.5 + 621 * 1.75 / 8


def _info(image_size, calib) -> FrameInfo:
    return FrameInfo(
        source="kitti-object", fov="camera", calib=calib, image_size=image_size,
        boxes=np.zeros((0, 7), np.float32), names=(), truncation=np.zeros(0, np.float32),
        occlusion=np.zeros(0, np.int8), alpha_rad=np.zeros(0, np.float32),
        bbox_2d=np.zeros((0, 4), np.float32), dontcare_2d=np.zeros((0, 4), np.float32),
    )


def _write(tmp_path, info, **writer_args):
    writer = KittiPredictionWriter(output_dir=str(tmp_path), **writer_args)
    det = Detections(boxes=torch.tensor([BOX]), scores=torch.tensor([0.9]),
                     labels=torch.tensor([0]))
    batch = SimpleNamespace(frame_ids=["kitti-object//000076"], info=(info,))
    module = SimpleNamespace(classes=["Car"])
    writer.write_on_batch_end(None, module, [det], None, batch, 0, 0)
    (label,) = writer.written
    (obj,) = read_label(label)
    return obj, label.parent.parent


def test_a_box_across_the_right_edge_is_clipped_to_the_frames_own_width(tmp_path):
    calib = default_calib((1242, 375))
    obj, folder = _write(tmp_path, _info((1238, 374), calib))
    # clipped to [0, W - 1] of 1238, not of the writer's default 1242
    np.testing.assert_allclose(obj.bbox, [LEFT, TOP, 1237.0, BOTTOM], rtol=1e-9)
    # the frame's own calibration is the one used, and written beside the labels
    written = read_calib(folder / "calib" / "000076.txt")
    np.testing.assert_allclose(written.P2, calib.P2)


def test_a_frame_without_a_size_takes_the_writers_default(tmp_path):
    calib = default_calib((1242, 375))
    obj, _ = _write(tmp_path, _info(None, calib), image_size=[1200, 300])
    np.testing.assert_allclose(obj.bbox, [LEFT, TOP, 1199.0, 299.0], rtol=1e-9)


def test_a_batch_without_frame_info_keeps_the_default_size(tmp_path):
    writer = KittiPredictionWriter(output_dir=str(tmp_path))
    det = Detections(boxes=torch.tensor([BOX]), scores=torch.tensor([0.9]),
                     labels=torch.tensor([0]))
    batch = SimpleNamespace(frame_ids=["synthetic/toy/000001"], info=())
    writer.write_on_batch_end(None, SimpleNamespace(classes=["Car"]),
                              [det], None, batch, 0, 0)
    (obj,) = read_label(writer.written[0])
    # the identity-like default calib of 1242 x 375 is the one of the hand-worked values
    np.testing.assert_allclose(obj.bbox, [LEFT, TOP, 1241.0, BOTTOM], rtol=1e-9)


@pytest.mark.parametrize("size, expected", [((1238, 374), (1238, 374)), (None, (1242, 375))])
def test_frame_image_size(size, expected):
    assert frame_image_size(_info(size, None), (1242, 375)) == expected
    assert frame_image_size(None, (1242, 375)) == (1242, 375)


def test_the_image_size_survives_the_shard_and_reaches_the_frame_info():
    calib = default_calib((1238, 374))
    names = ("Car", "DontCare")
    meta = ObjectMeta.empty(2)
    meta.bbox_2d[:] = [[100.0, 150.0, 220.0, 240.0], [900.0, 160.0, 1000.0, 200.0]]
    frame = Frame(
        points=np.zeros((0, 4), np.float32),
        boxes=np.array([[10, 2, -1, 3.9, 1.6, 1.56, 0.0], [-1000, -1000, -1000, -1, -1, -1, 0]],
                       np.float32),
        names=names, meta=meta, source="kitti-object", drive="", frame_id="000076",
        fov="camera", calib=calib, extras={"image_size": (1238, 374)},
    )
    info = frame_info(sample_to_frame(frame_to_sample(frame)))
    assert info.image_size == (1238, 374)
    np.testing.assert_allclose(info.calib.P2, calib.P2)
    # a DontCare row among the objects (an older shard) becomes a DontCare region, not a box
    assert info.names == ("Car",) and info.boxes.shape == (1, 7)
    np.testing.assert_array_equal(info.dontcare_2d, [[900.0, 160.0, 1000.0, 200.0]])


def _camera_frame(calib) -> Frame:
    return Frame(points=np.zeros((0, 4), np.float32), boxes=np.zeros((0, 7), np.float32),
                 names=(), meta=ObjectMeta.empty(0), source="kitti-object", drive="",
                 frame_id="000000", fov="camera", calib=calib,
                 extras={"image_size": (1242, 375)})


def test_a_box_cut_by_the_image_border_stays_in_the_camera_view():
    from gadet.models.kitti_predict import camera_view_mask

    frame = _camera_frame(default_calib((1242, 375)))
    boxes = np.array([
        BOX,  # centre u = 621 + 621 * 10 / 10 = 1242: outside; corner (12, -9) u = 1086.75: in
        [10.0, 0.0, -1.0, 4.0, 2.0, 1.5, 0.0],  # centre u = 621: in
        [10.0, -20.0, -1.0, 4.0, 2.0, 1.5, 0.0],  # nearest corner (12, -19): u = 1604.25, out
        [-10.0, 0.0, -1.0, 4.0, 2.0, 1.5, 0.0],  # behind the camera
    ])
    np.testing.assert_array_equal(camera_view_mask(boxes, frame), [True, True, False, False])
    # without a calibration: every box ahead
    no_calib = _camera_frame(None)
    np.testing.assert_array_equal(camera_view_mask(boxes, no_calib), [True, True, True, False])
