"""Camera <-> lidar conversions of KITTI boxes, projection and 2D boxes."""

from __future__ import annotations

import numpy as np
import pytest

from gadet.datasets.kitti.calib import KittiCalib, read_calib
from gadet.datasets.kitti.convert import (
    box_to_2d,
    boxes_camera_to_lidar,
    boxes_lidar_to_camera,
    camera_to_lidar_boxes,
    project_to_image,
)
from gadet.datasets.kitti.labels import read_label


def _axis_calib() -> KittiCalib:
    """Identity rectification; lidar axes onto the camera's: x_cam=-y, y_cam=-z, z_cam=x."""
    p = np.array([[100.0, 0, 50, 0], [0, 100, 40, 0], [0, 0, 1, 0]])
    axes = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0]])
    return KittiCalib(p, p, p, p, np.eye(3), axes)


def test_hand_worked_box():
    # Bottom centre (x=1 right, y=1.5 down, z=10 forward), h=2 w=1.8 l=4, rotation_y=0
    # (heading along camera +x, i.e. lidar -y): centre in lidar (10, -1, -0.5), yaw -pi/2.
    boxes = camera_to_lidar_boxes([[1.0, 1.5, 10.0]], [[2.0, 1.8, 4.0]], [0.0], _axis_calib())
    np.testing.assert_allclose(boxes, [[10, -1, -0.5, 4, 1.8, 2, -np.pi / 2]], atol=1e-6)
    assert boxes.dtype == np.float32
    # rotation_y = -pi/2 heads along (cos ry, 0, -sin ry) = +z_cam, i.e. lidar +x: yaw 0.
    boxes = camera_to_lidar_boxes([[0.0, 0.0, 5.0]], [[1.0, 1.0, 1.0]], [-np.pi / 2], _axis_calib())
    assert abs(boxes[0, 6]) < 1e-6


def test_round_trip_on_real_labels(kitti_training):
    for i in range(9):
        calib = read_calib(kitti_training / "calib" / f"{i:06d}.txt")
        objects = [o for o in read_label(kitti_training / "label_2" / f"{i:06d}.txt")
                   if o.type != "DontCare"]
        boxes = boxes_camera_to_lidar(objects, calib)
        location, dims, ry = boxes_lidar_to_camera(boxes, calib)
        np.testing.assert_allclose(location, [o.location for o in objects], atol=2e-4)
        np.testing.assert_allclose(dims, [o.dimensions for o in objects], atol=1e-5)
        d = np.angle(np.exp(1j * (ry - [o.rotation_y for o in objects])))
        np.testing.assert_allclose(d, 0, atol=1e-6)
        assert (boxes[:, 6] >= -np.pi).all() and (boxes[:, 6] < np.pi).all()


def test_real_car_lies_ahead_of_the_sensor(kitti_training):
    calib = read_calib(kitti_training / "calib" / "000001.txt")
    truck = read_label(kitti_training / "label_2" / "000001.txt")[0]  # z_cam = 69.44 m ahead
    box = boxes_camera_to_lidar([truck], calib)[0]
    assert 69 < box[0] < 70.5 and abs(box[1]) < 1.5
    assert box[3] == np.float32(12.34) and box[5] == np.float32(2.85)


def test_empty_inputs():
    calib = _axis_calib()
    assert boxes_camera_to_lidar([], calib).shape == (0, 7)
    loc, dims, ry = boxes_lidar_to_camera(np.zeros((0, 7)), calib)
    assert loc.shape == (0, 3) and dims.shape == (0, 3) and ry.shape == (0,)
    uv, depth = project_to_image(np.zeros((0, 4), np.float32), calib)
    assert uv.shape == (0, 2) and depth.shape == (0,)
    assert box_to_2d(np.zeros((0, 7)), calib, (100, 80)).shape == (0, 4)


def test_projection_by_hand():
    uv, depth = project_to_image(np.array([[10.0, 1.0, -2.0, 0.5]]), _axis_calib())
    # camera (x=-1, y=2, z=10): u = 100 * -1/10 + 50 = 40, v = 100 * 2/10 + 40 = 60
    np.testing.assert_allclose(uv, [[40, 60]])
    np.testing.assert_allclose(depth, [10])


def test_box_to_2d_close_to_labelled_boxes(kitti_training):
    calib = read_calib(kitti_training / "calib" / "000001.txt")
    objects = [o for o in read_label(kitti_training / "label_2" / "000001.txt")
               if o.type != "DontCare"]
    bbox = box_to_2d(boxes_camera_to_lidar(objects, calib), calib, (1242, 375))
    # The labelled 2D boxes were drawn by hand around the visible object: a few pixels apart.
    np.testing.assert_allclose(bbox, [o.bbox for o in objects], atol=12)
    behind = np.array([[-10.0, 0, 0, 4, 2, 1.5, 0]])
    np.testing.assert_array_equal(box_to_2d(behind, calib, (1242, 375)), [[-1, -1, -1, -1]])


def test_bad_shapes_and_calib():
    with pytest.raises(ValueError, match=r"\(M, 7\)"):
        boxes_lidar_to_camera(np.zeros((3, 6)), _axis_calib())
    with pytest.raises(ValueError, match="KittiCalib"):
        project_to_image(np.zeros((3, 3)), {"P2": 1})
