"""The ``kitti`` world style: wedges, car profiles, glass, the sensor response, the HDL-64E's
blocks, randomisation, crossing traffic and the ego's sway; and the default world unchanged."""

from __future__ import annotations

import hashlib
import json
import sys

import numpy as np
import pytest

from gadet.datasets.synthetic import make_terrain, simulate_drive
from gadet.datasets.synthetic.intersect import (
    BOX,
    WEDGE_BACK,
    WEDGE_FRONT,
    primitive_incidence,
    unit_intervals,
)
from gadet.datasets.synthetic.kitti_shapes import GLASS_RETURN, kitti_car_shape
from gadet.datasets.synthetic.response import SensorResponse, intensity, keep_probability
from gadet.datasets.synthetic.scene import actor_poses, make_world
from gadet.datasets.synthetic.sensor import (
    Primitives,
    RotatingLidar,
    cast,
    kitti_block_elevations_rad,
)
from gadet.datasets.synthetic.style import (
    Randomisation,
    WorldStyle,
    draw_drive_style,
    kitti_style,
    make_style,
    tilt_matrix,
)
from gadet.geometry.boxes import iou_bev, points_in_boxes

CAR = {"l": 3.9, "w": 1.6, "h": 1.5}


@pytest.fixture(scope="module")
def kitti_drive():
    return simulate_drive(terrain="urban", n_frames=3, seed=21, azimuth_steps=600,
                          style=kitti_style(randomise=True))


# -- wedges -----------------------------------------------------------------------------------

def test_wedge_intervals_worked_by_hand():
    o = np.array([[0.0, 0.0, 5.0], [0.5, 0.0, 5.0], [5.0, 0.0, 0.5], [-5.0, 0.0, 0.5],
                  [0.5, 0.0, 5.0]])
    d = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [1.0, 0.0, 0.0],
                  [0.0, 0.0, -1.0]])
    kind = np.array([WEDGE_FRONT, WEDGE_FRONT, WEDGE_FRONT, WEDGE_FRONT, WEDGE_BACK])
    t_in, t_out = unit_intervals(o, d, kind)
    # x + z <= 0: straight down at x = 0 enters at z = 0, at x = 0.5 at z = -0.5
    np.testing.assert_allclose(t_in[:2], [5.0, 5.5])
    np.testing.assert_allclose(t_out[:2], [6.0, 6.0])
    # level at z = 0.5: only x <= -0.5 is inside, from either side
    np.testing.assert_allclose([t_in[2], t_out[2]], [5.5, 6.0])
    np.testing.assert_allclose([t_in[3], t_out[3]], [4.0, 4.5])
    # -x + z <= 0 (the back wedge) at x = 0.5: inside below z = 0.5
    np.testing.assert_allclose([t_in[4], t_out[4]], [4.5, 6.0])


def test_wedge_misses_above_its_slope_and_box_unchanged():
    o = np.array([[0.9, 0.0, 5.0], [0.9, 0.0, 5.0]])
    d = np.array([[-0.2, 0.0, -1.0], [-0.2, 0.0, -1.0]])
    t_in, t_out = unit_intervals(o, d, np.array([WEDGE_FRONT, BOX]))
    # the box is entered at its top (z = 1, t = 4); the wedge's slope lies lower there
    assert t_in[1] == pytest.approx(4.0) and t_out[1] == pytest.approx(6.0)
    x_hit = 0.9 - 0.2 * t_in[0]
    z_hit = 5.0 - t_in[0]
    assert x_hit + z_hit == pytest.approx(0.0) and t_in[0] > 4.0


def test_wedge_slope_normal():
    # straight down onto a 45 degree slope (half extents 1, 1, 1): |cos| = 1 / sqrt(2)
    prims = Primitives(kind=np.array([WEDGE_FRONT], np.int8), center=np.zeros((1, 3)),
                       half=np.ones((1, 3)), yaw=np.zeros(1), reflectivity=np.ones(1),
                       label=np.zeros(1, np.uint32))
    cos = primitive_incidence(prims, np.array([0]), np.array([[0.2, 0.0, -0.2]]),
                              np.array([[0.0, 0.0, -1.0]]))
    assert cos[0] == pytest.approx(1 / np.sqrt(2))


# -- car profile ------------------------------------------------------------------------------

def _top_profile(shape, xs, y=0.0):
    """Height of the shape's top at ``(x, y)``: straight-down rays through the caster's maths."""
    z = np.full(len(xs), -np.inf)
    for k in range(len(shape.kind)):
        o = (np.stack([xs, np.full(len(xs), y), np.full(len(xs), 10.0)], 1)
             - shape.center[k]) / shape.half[k]
        d = np.tile([0.0, 0.0, -1.0], (len(xs), 1)) / shape.half[k]
        t_in, t_out = unit_intervals(o, d, np.full(len(xs), shape.kind[k]))
        hit = t_in <= t_out
        z = np.where(hit, np.maximum(z, 10.0 - t_in), z)
    return z


def _side_hit(shape, x, z):
    """|y| where a ray coming in from the left at ``(x, z)`` first meets the shape."""
    best = np.inf
    for k in range(len(shape.kind)):
        o = (np.array([[x, 10.0, z]]) - shape.center[k]) / shape.half[k]
        d = np.array([[0.0, -1.0, 0.0]]) / shape.half[k]
        t_in, t_out = unit_intervals(o, d, np.array([shape.kind[k]]))
        if t_in[0] <= t_out[0]:
            best = min(best, t_in[0])
    return 10.0 - best


def test_car_profile_bonnet_windscreen_roof_rear_window_boot():
    l, w, h = CAR["l"], CAR["w"], CAR["h"]
    shape = kitti_car_shape(l, w, h, paint=0.3, semantic=10)
    z_belt, z_deck, nose, x_ws, x_rb, x_rw = 0.56 * h, 0.64 * h, l / 2 - 0.015, 0.2 * l, \
        -0.2 * l, -0.33 * l
    xs = np.array([1.5, 0.39, -0.39, -1.0, -1.6])
    expected = [
        z_belt + (z_deck - z_belt) * (nose - 1.5) / (nose - x_ws),  # bonnet falls forward
        z_deck + (h - z_deck) * (x_ws - 0.39) / x_ws,  # windscreen
        h,  # roof
        z_deck + (h - z_deck) * (-1.0 - x_rw) / (x_rb - x_rw),  # rear window
        z_deck - 0.03,  # boot lid
    ]
    np.testing.assert_allclose(_top_profile(shape, xs), expected, atol=1e-9)
    # the cabin is narrower than the body: beside it, only the shoulder at z_deck
    assert _top_profile(shape, np.array([-0.39]), y=0.93 * (w / 2 - 0.07))[0] == pytest.approx(
        z_deck)
    # a hatchback's rear window runs on down to 0.44 l behind the middle: no boot
    hatch = kitti_car_shape(l, w, h, paint=0.3, semantic=10, hatchback=True)
    assert _top_profile(hatch, np.array([-1.6]))[0] == pytest.approx(
        z_deck + (h - z_deck) * (-1.6 + 0.44 * l) / (x_rb + 0.44 * l))


def test_car_wheels_in_arches_and_mirrors():
    l, w, h = CAR["l"], CAR["w"], CAR["h"]
    shape = kitti_car_shape(l, w, h, paint=0.3, semantic=10)
    lo, hi = shape.bounds()
    np.testing.assert_allclose(hi - lo, [l, w, h])
    r = 0.21 * h
    axle = 0.5 * l - max(0.7, 0.21 * l)
    body_w = w / 2 - 0.07
    # at the axle, at the wheel's centre height the ray meets the tyre set in from the body
    assert _side_hit(shape, axle, r) == pytest.approx(body_w - 0.02)
    # just above the tyre, below the arch, it passes under the body (the arch is open)
    assert _side_hit(shape, axle, 2 * r + 0.02) == -np.inf
    # between the arches the body side; at the windscreen's base the mirror stands out
    assert _side_hit(shape, 0.0, 0.5) == pytest.approx(body_w)
    assert _side_hit(shape, 0.2 * l - 0.06, 0.56 * h + 0.08) == pytest.approx(w / 2)


# -- surfaces and the response ------------------------------------------------------------------

def _car_points(return_probability, steps=1200):
    shape = kitti_car_shape(CAR["l"], CAR["w"], CAR["h"], paint=0.3, semantic=10)
    terrain = make_terrain("flat", s_min_m=-100, s_max_m=100, rng=np.random.default_rng(0))
    centre = shape.center + np.array([8.0, 4.0, 0.0])  # beside the sensor, side and front on
    prims = Primitives(kind=shape.kind, center=centre, half=shape.half,
                       yaw=np.full(len(shape.kind), 2.6), reflectivity=shape.reflectivity,
                       label=np.full(len(shape.kind), 10 | 1 << 16, np.uint32),
                       return_probability=return_probability(shape))
    sensor = RotatingLidar(elevation_rad=kitti_block_elevations_rad(), azimuth_steps=steps,
                           response=SensorResponse())
    scan = cast(sensor, terrain, prims, origin_world=np.array([0.0, 0.0, 1.73]), yaw_rad=0.0,
                rng=np.random.default_rng(1))
    return scan.points[(scan.labels >> 16) == 1]


def _window_band(p):
    """Points at the windows' height (above the shoulder, below the roof)."""
    z = p[:, 2] + 1.73
    return (z > 0.64 * CAR["h"] + 0.05) & (z < CAR["h"] - 0.1)


def test_glass_returns_few_points():
    with_glass = _car_points(lambda s: s.return_probability)
    no_glass = _car_points(lambda s: np.ones(len(s.kind)))
    n_glass, n_clear = _window_band(with_glass).sum(), _window_band(no_glass).sum()
    assert n_clear > 100
    # the windows return GLASS_RETURN of their hits; the B-pillar between them all of its own
    assert n_glass < 0.35 * n_clear and n_glass > 0.5 * GLASS_RETURN * n_clear
    # the lower body is paint: the same points either way
    low_glass = (with_glass[:, 2] + 1.73 < 0.5 * CAR["h"]).sum()
    low_clear = (no_glass[:, 2] + 1.73 < 0.5 * CAR["h"]).sum()
    assert low_glass == pytest.approx(low_clear, rel=0.1)


def test_response_worked_by_hand():
    r = SensorResponse()
    t = np.array([0.0, 0.0, 0.0, 0.0, 120.0])
    refl = np.array([0.0, 0.3, 0.3, 0.05, 0.3])
    cos = np.array([1.0, 1.0, 0.1, 1.0, 1.0])
    # lost: base 0.02; dark 0.3 * (1 - r / 0.1); grazing 0.6 * (1 - cos / 0.2); range 0.25 at
    # the maximum range
    np.testing.assert_allclose(keep_probability(r, t, 120.0, refl, cos),
                               [1 - 0.32, 0.98, 1 - 0.32, 1 - 0.17, 1 - 0.27])
    np.testing.assert_allclose(keep_probability(r, t, 120.0, refl, cos, np.full(5, 0.5)),
                               0.5 * keep_probability(r, t, 120.0, refl, cos))
    # Lambert-like in the incidence (weight 0.6), half at the 35 m knee
    np.testing.assert_allclose(intensity(r, np.array([0.0, 0.0, 35.0, 70.0]), np.full(4, 0.5),
                                         np.array([1.0, 0.0, 1.0, 1.0])),
                               [0.5, 0.5 * 0.4, 0.25, 0.5 / 17])


def test_intensity_falls_with_range_and_incidence():
    r = SensorResponse()
    t = np.linspace(0, 120, 50)
    assert np.all(np.diff(intensity(r, t, np.full(50, 0.4), np.ones(50))) < 0)
    cos = np.linspace(0, 1, 50)
    assert np.all(np.diff(intensity(r, np.full(50, 10.0), np.full(50, 0.4), cos)) > 0)
    with pytest.raises(ValueError, match="dropout"):
        SensorResponse(dropout=1.5)


def test_dark_paint_reads_low(kitti_drive):
    # nearly half of the cars are dark: their points read 0, as do 4 in 10 on real KITTI cars
    sem = np.concatenate([f.point_labels & 0xFFFF for f in kitti_drive])
    value = np.concatenate([f.points[:, 3] for f in kitti_drive])
    car = value[sem == 10]
    assert len(car) > 500
    assert 0.05 < np.mean(car < 0.01) < 0.6
    assert 0.05 < np.median(car) < 0.3
    assert value.min() >= 0.0 and value.max() < 1.0
    np.testing.assert_allclose(value * 100, np.round(value * 100), atol=1e-3)  # hundredths


# -- the sensor --------------------------------------------------------------------------------

def test_kitti_blocks():
    el = np.rad2deg(kitti_block_elevations_rad())[::-1]  # top first
    assert len(el) == 64 and np.all(np.diff(el) < 0)
    np.testing.assert_allclose(el[[0, 31, 32, 63]], [2.0, 2.0 - 31 / 3, -8.83, -24.33],
                               atol=1e-9)
    np.testing.assert_allclose(np.diff(el[:32]), -1 / 3)
    np.testing.assert_allclose(np.diff(el[32:]), -0.5)


def test_nominal_drive_sensor():
    d = draw_drive_style(kitti_style(), seed=4, azimuth_steps=2000)
    assert d.sensor.height_m == 1.73 and d.sensor.n_beams == 64
    np.testing.assert_array_equal(d.sensor.elevation_rad, kitti_block_elevations_rad())
    assert d.density == 1.0 and (d.mount_pitch_rad, d.mount_roll_rad) == (0.0, 0.0)
    pitch, roll = zip(*(d.pitch_roll_rad(t) for t in np.arange(0, 10, 0.1)), strict=True)
    assert max(np.abs(pitch)) <= np.deg2rad(0.4) and max(np.abs(roll)) <= np.deg2rad(0.4)
    assert np.std(pitch) > 0  # it sways


def test_randomisation_seeded_and_within_ranges():
    style = kitti_style(randomise=True)
    r = style.randomisation
    draws = [draw_drive_style(style, seed=s, azimuth_steps=500) for s in range(40)]
    again = draw_drive_style(style, seed=7, azimuth_steps=500)
    assert again.summary() == draws[7].summary()
    np.testing.assert_array_equal(again.sensor.elevation_rad, draws[7].sensor.elevation_rad)
    for d in draws:
        s = d.summary()
        assert r.mount_height_m[0] <= s["height_m"] <= r.mount_height_m[1]
        assert abs(s["mount_pitch_deg"]) <= r.mount_tilt_deg
        assert abs(s["mount_roll_deg"]) <= r.mount_tilt_deg
        assert round(64 * (1 - r.beams_dropped[1])) <= s["beams_kept"] <= 64
        assert r.intensity_scale[0] <= s["intensity_scale"] <= r.intensity_scale[1]
        assert r.range_noise_m[0] <= s["range_noise_m"] <= r.range_noise_m[1]
        assert r.density[0] <= s["density"] <= r.density[1]
        assert np.all(np.diff(d.sensor.elevation_rad) > 0)
    heights = [d.summary()["height_m"] for d in draws]
    assert len(set(heights)) == 40 and np.std(heights) > 0.05
    with pytest.raises(ValueError, match="beams_dropped"):
        Randomisation(beams_dropped=(0.0, 1.0))
    with pytest.raises(ValueError, match="randomisation needs"):
        make_style("default", randomise=True)
    assert make_style("default") is None and make_style("kitti") == WorldStyle()


# -- the world ---------------------------------------------------------------------------------

def test_kitti_drive_labels_stay_pure_and_hold_their_points(kitti_drive):
    classes = {"Car": {10}, "Van": {20}, "Truck": {18}, "Pedestrian": {30}, "Cyclist": {31, 11}}
    inside_total, pure, total, kept = 0, 0, 0, 0
    for f in kitti_drive:
        inside = points_in_boxes(f.points, f.boxes)
        sem, inst = f.point_labels & 0xFFFF, f.point_labels >> 16
        for k, tid in enumerate(f.meta.track_id):
            m = inside[:, k]
            inside_total += int(m.sum())
            pure += int((m & (inst == tid) & np.isin(sem, list(classes[f.names[k]]))).sum())
            mine = inst == tid
            total += int(mine.sum())
            kept += int(inside[mine, k].sum())
    # the ego's sway rotates points and boxes together: the points stay in their boxes
    assert inside_total > 1000 and pure / inside_total >= 0.99
    assert kept / total >= 0.98


def test_sway_tilts_the_lidar_frame(kitti_drive):
    draw = kitti_drive[0].extras["style_draw"]
    assert kitti_drive[0].extras["style"] == "kitti"
    for f in kitti_drive:
        R = f.extras["T_world_lidar"][:3, :3]
        tilt = np.rad2deg(np.arccos(np.clip(R[2, 2], -1, 1)))
        bound = np.hypot(abs(draw["mount_pitch_deg"]) + 0.4, abs(draw["mount_roll_deg"]) + 0.4)
        assert 0.0 < tilt <= bound + 1e-9
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    R = tilt_matrix(0.01, 0.02)
    np.testing.assert_allclose(R @ np.array([1.0, 0, 0]), [np.cos(0.01), 0, -np.sin(0.01)])


def test_crossing_traffic_crosses_and_keeps_clear():
    terrain = make_terrain("urban", s_min_m=-450, s_max_m=600, rng=np.random.default_rng(2))
    world = make_world(terrain, duration_s=4.0, rng=np.random.default_rng(3), style=kitti_style())
    crossers = [a for a in world.actors if a.crossing]
    assert len(crossers) >= 2
    assert all(a.name in ("Car", "Van", "Truck") and abs(a.speed_mps) >= 4 for a in crossers)
    for t in np.arange(0.0, 4.0, 0.5):
        boxes, _ = actor_poses(world, t)
        ids = [i for i, a in enumerate(world.actors) if a.crossing]
        heading = terrain.heading_at(np.array([world.actors[i].s0_m for i in ids]))
        rel = np.angle(np.exp(1j * (boxes[ids, 6] - heading)))
        np.testing.assert_allclose(np.abs(rel), np.pi / 2, atol=1e-9)  # across the road
        iou = iou_bev(boxes, boxes)
        np.fill_diagonal(iou, 0.0)
        assert iou.max() == 0.0  # no two label boxes overlap
    assert not make_world(terrain, duration_s=4.0, rng=np.random.default_rng(3)).actors[-1].crossing


def test_kitti_sizes_reach_the_labels(kitti_drive):
    cars = np.concatenate([f.boxes[[n == "Car" for n in f.names]] for f in kitti_drive])
    assert len(cars) > 10
    # label boxes carry the drawn KITTI sizes (median car 3.88 x 1.63 x 1.50 m)
    np.testing.assert_allclose(np.median(cars[:, 3:6], 0), [3.88, 1.63, 1.50], atol=0.35)


# -- the default world and the command line ------------------------------------------------------

def _fingerprint(frames):
    h = hashlib.sha256()
    for f in frames:
        for a in (f.points, f.boxes, f.point_labels, f.meta.occlusion, f.meta.truncation,
                  f.meta.bbox_2d, f.extras["n_points"], f.extras["T_world_lidar"]):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr(f.names).encode())
    return h.hexdigest()[:16]


def test_default_world_unchanged():
    # recorded before the styles existed: the default world must stay bit for bit the same
    frames = simulate_drive(terrain="flat", n_frames=3, seed=5, azimuth_steps=400)
    assert _fingerprint(frames) == "3fe8e52f05c4772f"
    assert "style" not in frames[0].extras


def test_simulate_pipeline_style(tmp_path, repo_root):
    sys.path.insert(0, str(repo_root / "pipelines"))
    try:
        import simulate
    finally:
        sys.path.pop(0)
    args = ["--drives", "1", "--frames", "1", "--terrain", "flat", "--seed", "1",
            "--azimuth-steps", "100"]
    assert simulate.main(["--out", str(tmp_path / "k"), *args, "--style", "kitti",
                          "--randomise"]) == 0
    manifest = json.loads((tmp_path / "k" / "synthetic.json").read_text())
    assert manifest["style"]["name"] == "kitti" and manifest["style"]["randomisation"]
    assert simulate.main(["--out", str(tmp_path / "d"), *args]) == 0
    assert "style" not in json.loads((tmp_path / "d" / "synthetic.json").read_text())
    assert simulate.main(["--out", str(tmp_path / "e"), *args, "--randomise"]) == 2
