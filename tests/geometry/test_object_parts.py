"""Tests of gadet.geometry.augment.parts: the object-part dropout and thinning (SE-SSD)."""

import math

import numpy as np
import pytest

from gadet.geometry.augment import PART_NAMES, box_parts, drop_object_parts
from gadet.geometry.boxes import points_in_boxes

BOX = np.array([10.0, 0.0, -0.9, 4.0, 2.0, 1.6, 0.0])  # l 4, w 2, h 1.6, bottom at -1.7


def test_box_parts_hand_worked():
    # box-frame offsets from the centre, over the half extents (2, 1, 0.8):
    pts = np.array([
        [11.5, 0.0, -0.9],   # x 0.75            -> front
        [8.5, 0.2, -0.9],    # x -0.75, y 0.2    -> back
        [10.5, 0.9, -0.9],   # x 0.25, y 0.9     -> left
        [10.0, -0.9, -0.9],  # y -0.9            -> right
        [10.0, 0.0, -0.15],  # z 0.75 / 0.8      -> top
        [10.2, 0.1, -1.6],   # z -0.7 / 0.8      -> bottom
        [12.0, 1.0, -0.9],   # x 1, y 1: a tie goes to x -> front
    ])
    assert [PART_NAMES[k] for k in box_parts(pts, BOX)] == [
        "front", "back", "left", "right", "top", "bottom", "front"]
    turned = BOX.copy()
    turned[6] = math.pi / 2  # the box's +x is the lidar's +y
    assert PART_NAMES[box_parts(np.array([[10.0, 1.5, -0.9]]), turned)[0]] == "front"
    assert PART_NAMES[box_parts(np.array([[11.9, 0.0, -0.9]]), turned)[0]] == "right"


def scene(rng, n_in=3000, n_out=500):
    u = rng.uniform(-0.5, 0.5, (n_in, 3)) * BOX[3:6] + BOX[:3]
    out = rng.uniform(-5, 5, (n_out, 3)) + [30.0, 0.0, 0.0]
    pts = np.concatenate([u, out])
    return np.concatenate([pts, rng.random((len(pts), 1))], axis=1).astype(np.float32)


def test_drop_removes_exactly_one_part_and_nothing_outside():
    rng = np.random.default_rng(0)
    pts = scene(rng)
    parts_before = box_parts(pts[:3000], BOX)
    kept, params = drop_object_parts(pts, BOX[None], rng=np.random.default_rng(1), drop_p=1.0,
                                     sparsify_p=0.0)
    d = int(params.dropped[0])
    assert 0 <= d < 6 and params.thinned[0] == -1 and params.keep[0] == 1.0
    expected = np.concatenate([pts[:3000][parts_before != d], pts[3000:]])
    np.testing.assert_array_equal(kept, expected)  # the other rows, in their order
    assert params.removed[0] == np.count_nonzero(parts_before == d) > 0


def test_sparsify_keeps_the_drawn_share_of_one_part():
    pts = scene(np.random.default_rng(2), n_in=20000)
    kept, params = drop_object_parts(pts, BOX[None], rng=np.random.default_rng(3), drop_p=0.0,
                                     sparsify_p=1.0, keep_range=(0.5, 0.5))
    t = int(params.thinned[0])
    assert params.dropped[0] == -1 and params.keep[0] == 0.5
    n_part = np.count_nonzero(box_parts(pts[:20000], BOX) == t)
    after = np.count_nonzero(box_parts(kept[points_in_boxes(kept, BOX[None])[:, 0]], BOX) == t)
    # binomial(n_part, 0.5): within 5 standard deviations
    assert abs(after - n_part / 2) < 5 * math.sqrt(n_part / 4)
    assert params.removed[0] == n_part - after


def test_a_change_that_would_leave_too_few_points_is_skipped():
    # six points, all in the front part (0): dropping or emptying it would leave none
    pts = np.array([[11.5, 0.0, -0.9, 0.5]] * 6, dtype=np.float32)
    drawn_front = 0
    for seed in range(20):
        draws = np.random.default_rng(seed).random(5)  # the box's first five draws
        d, t = int(draws[1] * 6), int(draws[3] * 6)
        kept, params = drop_object_parts(pts, BOX[None], rng=np.random.default_rng(seed),
                                         drop_p=1.0, sparsify_p=1.0, keep_range=(0.0, 0.0))
        assert params.dropped[0] == (-1 if d == 0 else d)
        assert params.thinned[0] == (-1 if t == 0 else t)
        np.testing.assert_array_equal(kept, pts)  # the other parts are empty
        drawn_front += (d == 0) + (t == 0)
    assert drawn_front > 0  # the skip was exercised


def test_off_changes_nothing_and_draws_six_numbers_a_box():
    pts = scene(np.random.default_rng(4))
    boxes = np.stack([BOX, BOX + [20.0, 0, 0, 0, 0, 0, 0]])  # the second box holds no point
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    kept, params = drop_object_parts(pts, boxes, rng=a, drop_p=0.0, sparsify_p=0.0)
    np.testing.assert_array_equal(kept, pts)
    assert params.removed.tolist() == [0, 0] and params.dropped.tolist() == [-1, -1]
    drop_object_parts(pts[3000:], boxes, rng=b, drop_p=1.0, sparsify_p=1.0)  # other points
    assert a.random() == b.random()  # the same draws whatever the points


@pytest.mark.parametrize("kw, match", [
    ({"drop_p": 1.5, "sparsify_p": 0.0}, "drop_p must be in"),
    ({"drop_p": 0.0, "sparsify_p": -0.1}, "sparsify_p must be in"),
    ({"drop_p": 0.0, "sparsify_p": 0.0, "keep_range": (0.8, 0.2)}, "keep_range"),
])
def test_bad_arguments_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        drop_object_parts(np.zeros((1, 4), np.float32), BOX[None],
                          rng=np.random.default_rng(0), **kw)
