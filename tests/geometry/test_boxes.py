import numpy as np
import pytest

from gadet.geometry.boxes import (
    corners_3d,
    corners_bev,
    count_points_in_boxes,
    flip_y,
    iou_3d,
    iou_bev,
    nms_bev,
    points_in_boxes,
    rotate_z,
    scale,
    translate,
    wrap_angle,
)


def random_boxes(rng, m, spread=6.0):
    b = np.zeros((m, 7), dtype=np.float32)
    b[:, :2] = rng.uniform(-spread, spread, (m, 2))
    b[:, 2] = rng.uniform(-1, 1, m)
    b[:, 3:6] = rng.uniform(0.5, 4.5, (m, 3))
    b[:, 6] = rng.uniform(-np.pi, np.pi, m)
    return b


def unit_box(x=0.0, y=0.0, z=0.0, yaw=0.0, l=1.0, w=1.0, h=1.0):
    return np.array([[x, y, z, l, w, h, yaw]], dtype=np.float64)


# --- wrap_angle -------------------------------------------------------------------------------


def test_wrap_angle_half_open_interval():
    a = np.array([np.pi, -np.pi, 3 * np.pi, 0.5, -7.0], dtype=np.float64)
    w = wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(w[:2], [-np.pi, -np.pi])
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    w32 = wrap_angle(np.array([np.pi], dtype=np.float32))
    assert w32.dtype == np.float32 and w32[0] < np.float32(np.pi)
    assert isinstance(wrap_angle(4.0), float)


# --- corners ----------------------------------------------------------------------------------


def test_corners_bev_hand_worked_and_ccw():
    c = corners_bev(np.array([[1.0, 2.0, 0.0, 4.0, 2.0, 1.5, np.pi / 2]]))
    assert c.shape == (1, 4, 2)
    # heading +y: front-left corner is at (x - w/2, y + l/2)
    np.testing.assert_allclose(c[0], [[0, 4], [0, 0], [2, 0], [2, 4]], atol=1e-12)
    rng = np.random.default_rng(0)
    c = corners_bev(random_boxes(rng, 50)).astype(np.float64)
    x, y = c[..., 0], c[..., 1]
    signed = 0.5 * (x * np.roll(y, -1, 1) - np.roll(x, -1, 1) * y).sum(1)
    assert np.all(signed > 0)  # counter-clockwise


def test_corners_3d_shape_and_faces():
    b = np.array([[0.0, 0.0, 1.0, 4.0, 2.0, 1.5, 0.3]], dtype=np.float32)
    c = corners_3d(b)
    assert c.shape == (1, 8, 3) and c.dtype == np.float32
    np.testing.assert_allclose(c[0, :4, 2], 0.25)
    np.testing.assert_allclose(c[0, 4:, 2], 1.75)
    np.testing.assert_allclose(c[0, :4, :2], c[0, 4:, :2])
    assert corners_3d(np.zeros((0, 7))).shape == (0, 8, 3)


# --- points in boxes --------------------------------------------------------------------------


def test_points_in_boxes_hand_worked():
    boxes = np.array([[0, 0, 0, 4, 2, 2, np.pi / 2], [10, 0, 0, 2, 2, 2, 0]], dtype=np.float32)
    pts = np.array(
        [
            [0.0, 1.9, 0.0, 0.0],  # inside box 0 (along its length, which runs along y)
            [1.9, 0.0, 0.0, 0.0],  # outside box 0 (across it only 1 m)
            [10.0, 0.0, 0.99, 0.0],  # inside box 1
            [10.0, 0.0, 1.01, 0.0],  # above box 1
        ],
        dtype=np.float32,
    )
    m = points_in_boxes(pts, boxes)
    assert m.shape == (4, 2) and m.dtype == bool
    assert m.tolist() == [[True, False], [False, False], [False, True], [False, False]]
    assert count_points_in_boxes(pts, boxes).tolist() == [1, 1]
    assert count_points_in_boxes(pts, boxes).dtype == np.int64


def test_points_in_boxes_empty():
    assert points_in_boxes(np.zeros((0, 4), np.float32), unit_box()).shape == (0, 1)
    assert points_in_boxes(np.zeros((5, 4), np.float32), np.zeros((0, 7))).shape == (5, 0)
    assert count_points_in_boxes(np.zeros((0, 4)), np.zeros((0, 7))).shape == (0,)


def test_points_in_boxes_bad_shapes():
    with pytest.raises(ValueError, match=r"\(M, 7\)"):
        points_in_boxes(np.zeros((3, 4)), np.zeros((2, 6)))
    with pytest.raises(ValueError, match=r"\(N, >=3\)"):
        points_in_boxes(np.zeros((3, 2)), np.zeros((2, 7)))


# --- IoU --------------------------------------------------------------------------------------


def test_iou_bev_hand_worked():
    a = unit_box()
    # offset by half a side: intersection 0.5, union 1.5
    assert iou_bev(a, unit_box(x=0.5))[0, 0] == pytest.approx(1 / 3, abs=1e-12)
    # a unit square and its 45 degree turn: a regular octagon of area 2(sqrt2 - 1),
    # so IoU = 2(sqrt2 - 1) / (2 - 2(sqrt2 - 1)) = 1 / sqrt2
    assert iou_bev(a, unit_box(yaw=np.pi / 4))[0, 0] == pytest.approx(1 / np.sqrt(2), abs=1e-12)
    # nested: a 2x2 around a 1x1
    assert iou_bev(a, unit_box(l=2, w=2))[0, 0] == pytest.approx(0.25, abs=1e-12)
    # disjoint and corner-touching
    assert iou_bev(a, unit_box(x=3))[0, 0] == 0.0
    assert iou_bev(a, unit_box(x=1, y=1))[0, 0] == 0.0


def test_half_extents_bev_hand_worked():
    from gadet.geometry.boxes import half_extents_bev

    b = np.array([[0, 0, 0, 4, 2, 1, 0.0], [0, 0, 0, 4, 2, 1, np.pi / 2],
                  [0, 0, 0, 4, 2, 1, np.pi / 4], [0, 0, 0, 4, 2, 1, -np.pi]])
    hx, hy = half_extents_bev(b)
    np.testing.assert_allclose(hx, [2, 1, 3 / np.sqrt(2), 2], atol=1e-12)
    np.testing.assert_allclose(hy, [1, 2, 3 / np.sqrt(2), 1], atol=1e-12)


def test_separation_bev_hand_worked_and_against_iou():
    from gadet.geometry.boxes import separation_bev

    a = np.array([0, 0, 0, 2, 2, 1, 0.0])  # the square [-1, 1]^2
    b = np.array([[3, 0, 0, 2, 2, 1, 0], [1.5, 0, 0, 2, 2, 1, 0], [0, 0, 0, 1, 1, 1, 0.3],
                  [1 + np.sqrt(2) - 0.1, 0, 0, 2, 2, 1, np.pi / 4]])
    # 1 m apart; 0.5 m overlap; inside (overlap 1.5 on a's axes: the smaller square's
    # 0.5 cos 0.3 + 0.5 sin 0.3 half-extent plus a's 1); a diamond's corner 0.1 m deep
    np.testing.assert_allclose(
        separation_bev(a, b),
        [1.0, -0.5, -(1 + 0.5 * (np.cos(0.3) + np.sin(0.3))), -0.1], atol=1e-12)
    rng = np.random.default_rng(0)
    boxes = np.c_[rng.uniform(-4, 4, (2000, 2)), np.zeros(2000), rng.uniform(0.3, 5, (2000, 2)),
                  np.ones(2000), rng.uniform(-np.pi, np.pi, 2000)]
    gap = separation_bev(boxes[0], boxes[1:])
    iou = iou_bev(boxes[:1], boxes[1:])[0]
    clear = np.abs(gap) > 1e-9
    assert clear.sum() > 1900 and (gap < 0).sum() > 100 and (gap > 0).sum() > 100
    np.testing.assert_array_equal((gap < 0)[clear], (iou > 0)[clear])


def test_iou_3d_hand_worked():
    a = unit_box()
    # same BEV, z offset by half the height: volume overlap 0.5, union 1.5
    assert iou_3d(a, unit_box(z=0.5))[0, 0] == pytest.approx(1 / 3, abs=1e-12)
    # BEV 1/3 and z 1/2 overlap: inter 0.25, union 1.75
    assert iou_3d(a, unit_box(x=0.5, z=0.5))[0, 0] == pytest.approx(0.25 / 1.75, abs=1e-12)
    assert iou_3d(a, unit_box(z=1.5))[0, 0] == 0.0
    assert iou_bev(a, unit_box(z=1.5))[0, 0] == pytest.approx(1.0)


def test_iou_matches_monte_carlo():
    a = np.array([[0, 0, 0, 4, 2, 1, 0.3]])
    b = np.array([[1, 0.5, 0, 3, 1.5, 1, 1.1]])
    xy = np.random.default_rng(1).uniform(-3, 3, (400_000, 2))
    pts = np.c_[xy, np.zeros(len(xy))]
    ina, inb = points_in_boxes(pts, a)[:, 0], points_in_boxes(pts, b)[:, 0]
    assert iou_bev(a, b)[0, 0] == pytest.approx((ina & inb).sum() / (ina | inb).sum(), abs=5e-3)


def test_iou_properties():
    rng = np.random.default_rng(2)
    a, b = random_boxes(rng, 60), random_boxes(rng, 40)
    for f in (iou_bev, iou_3d):
        ab, ba = f(a, b), f(b, a)
        assert ab.shape == (60, 40) and ab.dtype == np.float64
        assert (ab > 0).sum() > 20  # the test really exercises overlaps
        np.testing.assert_allclose(ab, ba.T, atol=1e-9)  # symmetric
        np.testing.assert_allclose(np.diag(f(a, a)), 1.0, atol=1e-9)  # self IoU = 1
        assert np.all((ab >= 0) & (ab <= 1))
    turned = a.copy()
    turned[:, 6] = wrap_angle(turned[:, 6] + np.pi)  # a rotation by pi maps a box onto itself
    np.testing.assert_allclose(np.diag(iou_bev(a, turned)), 1.0, atol=1e-6)
    # IoU is invariant under a rigid motion of both sets
    _, ra = rotate_z(np.zeros((0, 4)), a, 0.7)
    _, rb = rotate_z(np.zeros((0, 4)), b, 0.7)
    np.testing.assert_allclose(iou_3d(ra, rb), iou_3d(a, b), atol=1e-5)


def test_iou_empty_and_bad_input():
    assert iou_bev(np.zeros((0, 7)), unit_box()).shape == (0, 1)
    assert iou_3d(unit_box(), np.zeros((0, 7))).shape == (1, 0)
    bad = unit_box()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        iou_bev(bad, unit_box())


def test_iou_many_anchors_against_few_boxes():
    # the target-assignment shape: a lattice of anchors against a handful of boxes
    xs, ys = np.meshgrid(np.arange(0, 20, 0.5), np.arange(-10, 10, 0.5), indexing="ij")
    anchors = np.zeros((xs.size, 7))
    anchors[:, 0], anchors[:, 1] = xs.ravel(), ys.ravel()
    anchors[:, 3:6] = [3.9, 1.6, 1.56]
    gt = np.array([[5.0, 0.0, 0.0, 3.9, 1.6, 1.56, 0.0], [12.2, 3.1, 0.0, 4.2, 1.7, 1.5, 0.4]])
    m = iou_bev(anchors, gt)
    assert m.shape == (len(anchors), 2)
    assert m[:, 0].max() == pytest.approx(1.0)  # one anchor sits exactly on the first box
    nz = np.nonzero(m[:, 1])[0]
    np.testing.assert_allclose(m[nz, 1], iou_bev(anchors[nz], gt[1:])[:, 0])


# --- NMS --------------------------------------------------------------------------------------


def test_nms_hand_worked():
    boxes = np.concatenate(
        [unit_box(), unit_box(x=0.1), unit_box(x=0.5), unit_box(x=5), unit_box(x=5.05, yaw=0.05)]
    )
    scores = np.array([0.9, 0.95, 0.5, 0.3, 0.8])
    keep = nms_bev(boxes, scores, iou_threshold=0.5)
    # 1 beats 0 (IoU 0.82); 2 has IoU 0.43 with box 1 and survives; 4 beats 3
    assert keep.tolist() == [1, 4, 2]
    assert keep.dtype == np.int64
    assert nms_bev(boxes, scores, iou_threshold=0.5, max_out=2).tolist() == [1, 4]
    assert nms_bev(boxes, scores, iou_threshold=0.2).tolist() == [1, 4]
    assert nms_bev(np.zeros((0, 7)), np.zeros(0), iou_threshold=0.5).shape == (0,)


def test_nms_property_kept_boxes_do_not_overlap():
    rng = np.random.default_rng(3)
    b = random_boxes(rng, 300, spread=10)
    s = rng.random(300)
    keep = nms_bev(b, s, iou_threshold=0.3)
    assert np.all(np.diff(s[keep]) <= 0)
    iou = iou_bev(b[keep], b[keep])
    np.fill_diagonal(iou, 0)
    assert iou.max() <= 0.3
    # every dropped box overlaps a kept, higher-scoring one
    dropped = np.setdiff1d(np.arange(300), keep)
    over = iou_bev(b[dropped], b[keep]) > 0.3
    higher = s[keep][None, :] >= s[dropped][:, None]
    assert np.all((over & higher).any(1))


# --- transforms -------------------------------------------------------------------------------


def test_transforms_hand_worked():
    pts = np.array([[1.0, 2.0, 0.5, 0.7]], dtype=np.float32)
    box = np.array([[1.0, 2.0, 0.5, 4, 2, 1.5, 0.3]], dtype=np.float32)
    p, b = flip_y(pts, box)
    assert p.tolist() == [[1.0, -2.0, 0.5, pytest.approx(0.7)]]
    assert b[0, 1] == -2.0 and b[0, 6] == pytest.approx(-0.3)
    p, b = rotate_z(pts, box, np.pi / 2)
    np.testing.assert_allclose(p[0, :3], [-2.0, 1.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(b[0, [0, 1, 6]], [-2.0, 1.0, 0.3 + np.pi / 2], atol=1e-6)
    p, b = translate(pts, box, [1, -1, 0.5])
    np.testing.assert_allclose(p[0, :3], [2, 1, 1])
    np.testing.assert_allclose(b[0, :3], [2, 1, 1])
    p, b = scale(pts, box, 2.0)
    np.testing.assert_allclose(p[0], [2, 4, 1, 0.7], rtol=1e-6)
    np.testing.assert_allclose(b[0, :6], [2, 4, 1, 8, 4, 3])
    assert p.dtype == np.float32 and b.dtype == np.float32
    assert pts[0, 1] == 2.0 and box[0, 1] == 2.0  # inputs untouched


def test_transform_properties():
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(100, 4)).astype(np.float32) * 10
    boxes = random_boxes(rng, 20)
    p2, b2 = flip_y(*flip_y(pts, boxes))
    np.testing.assert_array_equal(p2, pts)
    np.testing.assert_allclose(b2, boxes, atol=1e-6)
    p3, b3 = rotate_z(pts, boxes, 2 * np.pi)
    np.testing.assert_allclose(p3, pts, atol=1e-4)
    np.testing.assert_allclose(np.cos(b3[:, 6]), np.cos(boxes[:, 6]), atol=1e-5)
    np.testing.assert_allclose(b3[:, :6], boxes[:, :6], atol=1e-4)
    # membership of points in boxes is preserved by every transform
    inside = points_in_boxes(pts, boxes)
    for p, b in (flip_y(pts, boxes), rotate_z(pts, boxes, 1.1), translate(pts, boxes, [3, 4, 5])):
        np.testing.assert_array_equal(points_in_boxes(p, b), inside)
    # the rotated boxes' corners are the rotated corners
    _, rb = rotate_z(np.zeros((0, 4)), boxes, 0.8)
    c = corners_bev(boxes).astype(np.float64)
    rot = np.array([[np.cos(0.8), -np.sin(0.8)], [np.sin(0.8), np.cos(0.8)]])
    np.testing.assert_allclose(corners_bev(rb), c @ rot.T, atol=1e-4)


def test_transforms_empty():
    for p, b in (
        flip_y(np.zeros((0, 4), np.float32), np.zeros((0, 7), np.float32)),
        rotate_z(np.zeros((0, 4), np.float32), np.zeros((0, 7), np.float32), 1.0),
        translate(np.zeros((0, 4), np.float32), np.zeros((0, 7), np.float32), [1, 2, 3]),
        scale(np.zeros((0, 4), np.float32), np.zeros((0, 7), np.float32), 1.1),
    ):
        assert p.shape == (0, 4) and b.shape == (0, 7)
