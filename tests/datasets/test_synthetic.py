"""The synthetic world: sensor, terrain, objects, labels, determinism (small frames, fast)."""

from __future__ import annotations

import numpy as np
import pytest

from gadet.datasets.synthetic import hdl64e, make_terrain, simulate_drive
from gadet.datasets.synthetic.scene import (
    SEMANTIC,
    actor_poses,
    car_shape,
    make_world,
    pedestrian_shape,
)
from gadet.datasets.synthetic.sensor import BOX, Primitives, cast
from gadet.geometry.boxes import points_in_boxes
from gadet.geometry.plane import fit_ransac_plane

GROUND = (40, 44, 48, 49, 72)
KNOWN = {10, 11, 18, 20, 30, 31, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81}
THINGS = {10, 11, 18, 20, 30, 31}
CLASS_LABELS = {"Car": {10}, "Van": {20}, "Truck": {18}, "Pedestrian": {30}, "Cyclist": {31, 11}}


@pytest.fixture(scope="module")
def hilly_drive():
    return simulate_drive(terrain="hilly", n_frames=3, seed=11, azimuth_steps=600)


@pytest.fixture(scope="module")
def urban_drive():
    return simulate_drive(terrain="urban", n_frames=3, seed=12, azimuth_steps=600)


def test_hdl64e_beams():
    sensor = hdl64e()
    el = np.rad2deg(sensor.elevation_rad)
    assert sensor.n_beams == 64 and sensor.azimuth_steps == 2000
    assert el[-1] == pytest.approx(2.0) and el[0] == pytest.approx(-24.8)
    assert np.all(np.diff(el) > 0)
    assert sensor.height_m == 1.73 and sensor.rate_hz == 10.0 and sensor.max_range_m == 120.0
    d = sensor.directions()
    assert d.shape == (128_000, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)


def _flat_scan(primitives, seed=0, steps=720):
    terrain = make_terrain("flat", s_min_m=-200, s_max_m=200, rng=np.random.default_rng(seed))
    sensor = hdl64e(azimuth_steps=steps)
    return cast(sensor, terrain, primitives, origin_world=np.array([0.0, -1.75, 1.73]),
                yaw_rad=0.0, rng=np.random.default_rng(seed))


def test_flat_ground_ring_worked_by_hand():
    # the lowest beam (-24.8 deg) from 1.73 m meets flat road at 1.73 / tan(24.8 deg) = 3.746 m
    scan = _flat_scan(Primitives.empty())
    rho = np.hypot(scan.points[:, 0], scan.points[:, 1])
    assert rho.min() == pytest.approx(1.73 / np.tan(np.deg2rad(24.8)), abs=0.08)
    assert np.abs(scan.points[:, 2] + 1.73).max() < 0.05
    assert set(np.unique(scan.labels)) <= set(GROUND)


def test_box_first_hit_and_shadow():
    # a 2 m cube, its near face at x = 10 m: its points lie on that face, nothing hides behind it
    box = Primitives(
        kind=np.array([BOX], np.int8), center=np.array([[11.0, -1.75, 1.0]]),
        half=np.array([[1.0, 1.0, 1.0]]), yaw=np.zeros(1), reflectivity=np.array([0.5]),
        label=np.array([50], np.uint32),
    )
    scan = _flat_scan(box)
    on_box = scan.labels == 50
    assert on_box.sum() > 100
    np.testing.assert_allclose(scan.points[on_box, 0], 10.0, atol=0.1)
    behind = (scan.points[:, 0] > 10.2) & (np.abs(scan.points[:, 1]) < 0.9 * 10.2 / 11.0)
    behind &= scan.points[:, 2] > -1.73 + 0.02 - 1.0  # rays that pass over the box go on
    lowest_over = np.arctan2(2.0 - 1.73, 12.0)  # rays above the box's far top edge
    el = np.arctan2(scan.points[:, 2], np.hypot(scan.points[:, 0], scan.points[:, 1]))
    assert not (behind & (el < lowest_over - 0.01)).any()
    assert scan.instance_ids.size == 0  # stuff, not things


def test_occlusion_counts_a_hidden_object():
    near = Primitives(
        kind=np.array([BOX, BOX], np.int8),
        center=np.array([[8.0, -1.75, 1.5], [20.0, -1.75, 0.75]]),
        half=np.array([[0.5, 2.0, 1.5], [1.0, 1.0, 0.75]]), yaw=np.zeros(2),
        reflectivity=np.full(2, 0.5), label=np.array([10 | 1 << 16, 10 | 2 << 16], np.uint32),
    )
    scan = _flat_scan(near)
    ids = scan.instance_ids.tolist()
    assert ids == [1, 2]
    # the far car stands wholly in the 3 m wall's shadow: rays meet it, none sees it first
    assert scan.rays_unoccluded[1] > 0 and scan.rays_visible[1] == 0
    assert scan.rays_visible[0] == scan.rays_unoccluded[0]


@pytest.mark.parametrize("terrain", ["hilly", "urban", "flat"])
def test_full_frame_looks_like_kitti(terrain):
    frame = simulate_drive(terrain=terrain, n_frames=1, seed=3)[0]
    assert 100_000 <= len(frame.points) <= 130_000
    assert frame.points.dtype == np.float32 and frame.point_labels.dtype == np.uint32
    sem = frame.point_labels & 0xFFFF
    inst = frame.point_labels >> 16
    assert set(np.unique(sem).tolist()) <= KNOWN
    assert set(GROUND) - {49} <= set(np.unique(sem).tolist()) | ({48, 44} if terrain == "flat"
                                                                   else set())
    assert np.all(np.isin(sem[inst > 0], list(THINGS)))
    assert np.all(inst[np.isin(sem, list(THINGS))] > 0)
    assert np.linalg.norm(frame.points[:, :3], axis=1).max() <= 120.1
    assert 0.0 <= frame.points[:, 3].min() and frame.points[:, 3].max() < 1.0
    assert frame.source == "synthetic" and frame.fov == "360"
    assert set(frame.names) <= set(CLASS_LABELS)


def _purity(frames):
    inside_total, pure = 0, 0
    for f in frames:
        inside = points_in_boxes(f.points, f.boxes)
        sem = f.point_labels & 0xFFFF
        inst = f.point_labels >> 16
        for k in range(len(f.boxes)):
            m = inside[:, k]
            inside_total += int(m.sum())
            pure += int((m & (inst == f.meta.track_id[k])
                         & np.isin(sem, list(CLASS_LABELS[f.names[k]]))).sum())
    return pure / inside_total, inside_total


@pytest.mark.parametrize("name", ["hilly_drive", "urban_drive"])
def test_label_purity_inside_boxes(name, request):
    purity, n = _purity(request.getfixturevalue(name))
    assert n > 2000
    assert purity >= 0.99


def test_object_points_lie_in_their_boxes(hilly_drive):
    # boxes hug the shapes with a 5 cm margin for the 2 cm range noise: points stay inside
    total, kept = 0, 0
    for f in hilly_drive:
        inside = points_in_boxes(f.points, f.boxes)
        inst = f.point_labels >> 16
        for k, tid in enumerate(f.meta.track_id):
            mine = inst == tid
            assert mine.sum() == f.extras["n_points"][k]
            total += int(mine.sum())
            kept += int(inside[mine, k].sum())
            if mine.sum() >= 50:
                assert inside[mine, k].mean() >= 0.97
    assert kept / total >= 0.99


def _ransac_numbers(frame):
    sem = frame.point_labels & 0xFFFF
    plane = fit_ransac_plane(frame.points, rng=np.random.default_rng(0))
    ground = frame.points[np.isin(sem, GROUND)]
    in_grid = (np.abs(ground[:, 0]) < 50) & (np.abs(ground[:, 1]) < 30)
    far = ground[in_grid & (np.hypot(ground[:, 0], ground[:, 1]) > 20.0)]
    error = np.abs(far[:, 2] - plane.height_at(far[:, :2]))
    return float((error > 0.3).mean()), ground


def test_hilly_breaks_one_plane_flat_does_not():
    hilly = simulate_drive(terrain="hilly", n_frames=1, seed=21, azimuth_steps=1000)[0]
    flat = simulate_drive(terrain="flat", n_frames=1, seed=21, azimuth_steps=1000)[0]
    wrong_hilly, _ = _ransac_numbers(hilly)
    wrong_flat, ground_flat = _ransac_numbers(flat)
    assert wrong_hilly >= 0.20  # the bar; this seed gives far more (printed in -s runs)
    assert wrong_flat == 0.0
    # flat: every ground point within a few centimetres of the road plane 1.73 m down
    assert np.abs(ground_flat[:, 2] + 1.73).max() < 0.05
    print(f"hilly: {wrong_hilly:.0%} of far ground > 0.3 m off the RANSAC plane; flat: "
          f"{wrong_flat:.0%}, max |z + 1.73| = {np.abs(ground_flat[:, 2] + 1.73).max():.3f} m")


def test_hilly_terrain_profile():
    rng = np.random.default_rng(5)
    terrain = make_terrain("hilly", s_min_m=-200, s_max_m=400, rng=rng)
    grade = np.gradient(terrain.elevation, terrain.s_grid)
    assert 0.06 < np.abs(grade).max() <= 0.10 + 1e-9
    # crests and dips: within any 50 m the grade changes
    step = int(50 / (terrain.s_grid[1] - terrain.s_grid[0]))
    change = np.abs(grade[step:] - grade[:-step])
    assert (change > 0.01).mean() > 0.8
    assert 0.10 <= terrain.curb_height.min() and terrain.curb_height.max() <= 0.20
    assert np.abs(terrain.banking).max() > 0.01
    # the curb: a step up from the parking lane to the sidewalk
    s = np.array([10.0, 10.0])
    x, y = terrain.world_xy(s, np.array([-7.45, -7.55]))
    if not terrain._ramp_mask(s, np.array([-7.5, -7.5])).any():
        rise = np.diff(terrain.height(x, y))[0]
        assert rise == pytest.approx(terrain.curb_height[0], abs=0.01)
    np.testing.assert_array_equal(terrain.labels(x, y), [44, 48])


def test_objects_stand_on_the_ground(hilly_drive):
    world = make_world(make_terrain("hilly", s_min_m=-300, s_max_m=300,
                                    rng=np.random.default_rng(2)),
                       duration_s=0.5, rng=np.random.default_rng(3))
    boxes, frames = actor_poses(world, 0.2)
    bottom = boxes[:, 2] - boxes[:, 5] / 2
    under_centre = world.terrain.height(boxes[:, 0], boxes[:, 1])
    lift = bottom - under_centre
    assert lift.min() >= 0.03 - 1e-9  # never below the ground under the centre
    assert np.median(lift) < 0.2  # and sitting on it, not flying
    names = {a.name for a in world.actors}
    assert {"Car", "Pedestrian", "Cyclist"} <= names


def test_composite_car_does_not_fill_its_box():
    shape = car_shape(3.9, 1.6, 1.56, paint=0.5)
    lo, hi = shape.bounds()
    np.testing.assert_allclose(hi - lo, [3.9, 1.6, 1.56])
    assert len(shape.kind) == 6  # body, cabin, four wheels
    volume = np.prod(2 * shape.half, axis=1)
    assert volume[:2].sum() < 0.8 * np.prod(hi - lo)  # cabin narrower and shorter than the body
    ped = pedestrian_shape(1.75, stride=0.4, cloth=0.4)
    assert len(ped.kind) == 6 and (ped.bounds()[1] - ped.bounds()[0])[2] == pytest.approx(1.75)


def test_tracks_keep_ids_and_sizes(hilly_drive):
    by_id = {}
    for f in hilly_drive:
        for k, tid in enumerate(f.meta.track_id.tolist()):
            by_id.setdefault(tid, []).append(f.boxes[k, 3:6])
    assert len(by_id) > 10
    for sizes in by_id.values():
        np.testing.assert_allclose(np.ptp(np.stack(sizes), axis=0), 0.0, atol=1e-6)
    # timestamps at 10 Hz, the ego moving forward along the road
    t = [f.timestamp_s for f in hilly_drive]
    np.testing.assert_allclose(np.diff(t), 0.1)
    xs = [f.extras["T_world_lidar"][0, 3] for f in hilly_drive]
    assert np.all(np.diff(xs) > 0.5)


def test_same_seed_same_bytes():
    a = simulate_drive(terrain="mixed", n_frames=2, seed=7, azimuth_steps=200)
    b = simulate_drive(terrain="mixed", n_frames=2, seed=7, azimuth_steps=200)
    c = simulate_drive(terrain="mixed", n_frames=2, seed=8, azimuth_steps=200)
    for fa, fb in zip(a, b, strict=True):
        assert fa.points.tobytes() == fb.points.tobytes()
        assert fa.point_labels.tobytes() == fb.point_labels.tobytes()
        assert fa.boxes.tobytes() == fb.boxes.tobytes()
    assert a[0].points.tobytes() != c[0].points.tobytes()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"terrain": "mountains"}, "terrain must be one of"),
        ({"n_frames": 0}, "n_frames must be a positive integer"),
        ({"n_frames": -3}, "n_frames must be a positive integer"),
        ({"azimuth_steps": 4}, "azimuth_steps must be an integer >= 8"),
    ],
)
def test_bad_input(kwargs, match):
    args = {"terrain": "flat", "n_frames": 1, "seed": 0, "azimuth_steps": 64} | kwargs
    with pytest.raises(ValueError, match=match):
        simulate_drive(**args)


def test_semantic_ids_are_semantickitti():
    assert SEMANTIC == {"Car": 10, "Van": 20, "Truck": 18, "Pedestrian": 30, "Cyclist": 31}
