"""Tests of gadet.models.ops: box codes, BEV IoU and NMS against gadet.geometry.boxes, crops."""

import math

import numpy as np
import torch

from gadet.geometry import boxes as gboxes
from gadet.models import ops


def _random_boxes(rng: np.random.Generator, n: int) -> np.ndarray:
    xy = rng.uniform(-4, 4, (n, 2))
    z = rng.uniform(-1, 1, (n, 1))
    lwh = rng.uniform(0.5, 4.0, (n, 3))
    yaw = rng.uniform(-math.pi, math.pi, (n, 1))
    return np.concatenate([xy, z, lwh, yaw], axis=1).astype(np.float32)


def test_rotated_iou_matches_numpy_geometry():
    rng = np.random.default_rng(0)
    a, b = _random_boxes(rng, 40), _random_boxes(rng, 30)
    ours = ops.iou_bev_rotated(torch.from_numpy(a).double(), torch.from_numpy(b).double()).numpy()
    ref = gboxes.iou_bev(a, b)
    assert ours.shape == (40, 30)
    assert (ref > 0).sum() > 50  # the sample really overlaps
    np.testing.assert_allclose(ours, ref, atol=1e-5)


def test_rotated_iou_hand_values_and_empty():
    a = torch.tensor([[0, 0, 0, 2, 2, 1, 0.0]])
    b = torch.tensor(
        [[1, 0, 0, 2, 2, 1, 0.0], [0, 0, 0, 2, 2, 1, math.pi / 4], [9, 9, 0, 1, 1, 1, 0]]
    )
    iou = ops.iou_bev_rotated(a, b)[0]
    # half overlap: 2 / (4 + 4 - 2); square vs its 45-degree turn: octagon 8(sqrt2 - 1)
    octagon = 8 * (math.sqrt(2) - 1)
    torch.testing.assert_close(iou, torch.tensor([2 / 6, octagon / (8 - octagon), 0.0]))
    assert ops.iou_bev_rotated(a, torch.zeros(0, 7)).shape == (1, 0)


def test_axis_aligned_iou_equals_rotated_for_snapped_boxes():
    rng = np.random.default_rng(1)
    a = torch.from_numpy(_random_boxes(rng, 20)).double()
    b = torch.from_numpy(_random_boxes(rng, 20)).double()
    aa, ab = ops.boxes_to_axis_aligned(a), ops.boxes_to_axis_aligned(b)
    rot = ops.iou_bev_rotated(ops.axis_aligned_to_boxes(aa), ops.axis_aligned_to_boxes(ab))
    torch.testing.assert_close(ops.iou_axis_aligned_bev(aa, ab), rot, atol=1e-6, rtol=0)


def test_snap_swaps_length_and_width_at_quarter_turns():
    boxes = torch.tensor(
        [[0, 0, 0, 4, 2, 1, 0.1], [0, 0, 0, 4, 2, 1, 1.5], [0, 0, 0, 4, 2, 1, -3.0]]
    )
    aa = ops.boxes_to_axis_aligned(boxes)
    torch.testing.assert_close(aa[:, 3:5], torch.tensor([[4.0, 2.0], [2.0, 4.0], [4.0, 2.0]]))


def test_nms_matches_numpy_geometry():
    rng = np.random.default_rng(2)
    boxes = _random_boxes(rng, 80)
    boxes[:, :2] *= 0.5  # crowd them
    scores = rng.uniform(0, 1, 80).astype(np.float32)
    ours = ops.nms_bev_torch(torch.from_numpy(boxes), torch.from_numpy(scores), iou_threshold=0.3)
    ref = gboxes.nms_bev(boxes, scores, iou_threshold=0.3)
    assert 1 < len(ref) < 80
    np.testing.assert_array_equal(ours.numpy(), ref)
    assert ops.nms_bev_torch(torch.zeros(0, 7), torch.zeros(0), iou_threshold=0.5).shape == (0,)


def test_greedy_fixed_point_handles_chains():
    # a suppresses b, b would suppress c, but b is gone: greedy keeps a and c
    iou = torch.tensor([[1.0, 0.6, 0.0], [0.6, 1.0, 0.6], [0.0, 0.6, 1.0]])
    assert ops.greedy_nms_from_iou(iou, 0.5).tolist() == [True, False, True]


def test_axis_aligned_code_round_trip():
    rng = np.random.default_rng(3)
    gt = ops.boxes_to_axis_aligned(torch.from_numpy(_random_boxes(rng, 10)).double())
    anchors = ops.boxes_to_axis_aligned(torch.from_numpy(_random_boxes(rng, 10)).double())
    back = ops.decode_axis_aligned(ops.encode_axis_aligned(gt, anchors), anchors)
    torch.testing.assert_close(back, gt)
    zero = ops.encode_axis_aligned(anchors, anchors)
    torch.testing.assert_close(zero, torch.zeros_like(zero))


def test_box_code_round_trip_keeps_heading():
    rng = np.random.default_rng(4)
    gt = torch.from_numpy(_random_boxes(rng, 50)).double()
    gt[:5, 6] = torch.tensor(
        [0.0, math.pi / 2, -math.pi / 2, -math.pi, math.pi / 4 + 0.01]
    ).double()
    props = ops.boxes_to_axis_aligned(torch.from_numpy(_random_boxes(rng, 50)).double())
    deltas, direction = ops.encode_boxes(gt, props)
    logits = torch.nn.functional.one_hot(direction, 2).double()
    back = ops.decode_boxes(deltas, logits, props)
    torch.testing.assert_close(back[:, :6], gt[:, :6])
    dyaw = ops.wrap_angle_torch(back[:, 6] - gt[:, 6])
    torch.testing.assert_close(dyaw, torch.zeros_like(dyaw), atol=1e-6, rtol=0)
    # a heading and its reverse share the yaw code and differ in the direction bin only
    rev = gt.clone()
    rev[:, 6] = ops.wrap_angle_torch(gt[:, 6] + math.pi)
    d2, dir2 = ops.encode_boxes(rev, props)
    torch.testing.assert_close(d2, deltas)
    assert torch.all(dir2 != direction)


def test_crop_reads_the_box_footprint_in_its_own_frame():
    # a feature map whose channel 0 is the cell-centre x and channel 1 the cell-centre y
    cell = 0.5
    xs = -5 + (torch.arange(20) + 0.5) * cell
    ys = -5 + (torch.arange(20) + 0.5) * cell
    fmap = torch.stack(torch.meshgrid(xs, ys, indexing="ij"))[None].contiguous(
        memory_format=torch.channels_last
    )
    box = torch.tensor([[1.0, -1.0, 0.0, 2.8, 1.4, 1.0, math.pi / 2]])
    crop = ops.crop_bev(fmap, box, origin_xy_m=(-5.0, -5.0), cell_size_m=cell, size=7)
    crop = crop.reshape(2, 7, 7).permute(1, 2, 0)
    expected = ops.crop_sample_points(box, 7)[0]  # bilinear reproduces a linear field exactly
    torch.testing.assert_close(crop, expected, atol=1e-5, rtol=0)
    # rows run along the heading (+y here): the first row is behind, the last in front
    assert crop[0, 3, 1] < crop[6, 3, 1]
    # columns run to the left of the heading (-x here)
    assert crop[3, 0, 0] > crop[3, 6, 0]


def test_crop_outside_the_map_is_zero_and_empty_works():
    fmap = torch.ones(1, 3, 10, 10)
    far = torch.tensor([[100.0, 100.0, 0, 2, 2, 1, 0]])
    assert torch.all(ops.crop_bev(fmap, far, origin_xy_m=(0, 0), cell_size_m=1.0) == 0)
    empty = ops.crop_bev(fmap, torch.zeros(0, 7), origin_xy_m=(0, 0), cell_size_m=1.0)
    assert empty.shape == (0, 3 * 7 * 7)


def test_axis_aligned_crop_equals_the_general_crop_bit_for_bit():
    gen = torch.Generator().manual_seed(0)
    fmap = torch.randn(1, 5, 30, 20, generator=gen).contiguous(memory_format=torch.channels_last)
    k = 257
    boxes_aa = torch.cat(
        [
            torch.rand(k, 2, generator=gen) * torch.tensor([16.0, 11.0]) - torch.tensor([3.0, 2.0]),
            torch.zeros(k, 1),
            torch.rand(k, 3, generator=gen) * 4 + 0.3,
        ],
        dim=1,
    )  # some boxes reach past the map's edges
    geometry = {"origin_xy_m": (-1.0, 0.5), "cell_size_m": 0.4, "size": 7}
    fast = ops.crop_bev_axis_aligned(fmap, boxes_aa, **geometry)
    general = ops.crop_bev(fmap, ops.axis_aligned_to_boxes(boxes_aa), **geometry)
    assert fast.shape == (k, 5 * 49)
    assert torch.equal(fast, general)
    assert ops.crop_bev_axis_aligned(fmap, boxes_aa[:0], **geometry).shape == (0, 5 * 49)
    # split across batch entries (one per thread): the same values, padding included (257 = 2 *
    # 128 + 1 and 3 * 86 - 1), and fewer boxes than parts falls back to one call
    for parts in (2, 3, 300):
        split = ops.crop_bev_axis_aligned_parts(fmap, boxes_aa, parts=parts, **geometry)
        assert len(split) == (parts if parts < k else 1)
        assert torch.equal(torch.cat(split), general)
