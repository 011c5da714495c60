"""Roadside clutter (the ``kitti`` style's hard negatives): hedges, porous shrubs, undergrowth
and kerb-side objects; off the sidewalk, clear of the label boxes, and the world without it
unchanged. Kerb walls: facades, walls, fences and hedges at the back of narrow sidewalks."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from gadet.datasets.synthetic import make_terrain, simulate_drive
from gadet.datasets.synthetic.intersect import ELLIPSOID
from gadet.datasets.synthetic.roadside import (
    BUILDING,
    CLUMP_RADIUS_M,
    FENCE,
    KERB_SIDEWALK_M,
    LEAF_RETURN,
    OTHER_OBJECT,
    VEGETATION,
    _Collector,
    foliage,
    kerb_walls,
    narrow_kerb_sidewalks,
    roadside_clutter,
)
from gadet.datasets.synthetic.scene import make_world
from gadet.datasets.synthetic.sensor import RotatingLidar, cast
from gadet.datasets.synthetic.style import kitti_style, make_style
from gadet.datasets.synthetic.terrain import ROAD_EDGE_M
from gadet.geometry.boxes import points_in_boxes


@pytest.fixture(scope="module", params=["urban", "hilly"])
def terrain(request):
    return make_terrain(request.param, s_min_m=-300, s_max_m=300, rng=np.random.default_rng(7))


def test_clutter_off_leaves_the_world_draw_for_draw(terrain):
    plain = make_world(terrain, duration_s=4.0, rng=np.random.default_rng(3), style=kitti_style())
    busy = make_world(terrain, duration_s=4.0, rng=np.random.default_rng(3),
                      style=kitti_style(roadside_clutter=True))
    assert [(a.name, a.s0_m, a.d_m) for a in plain.actors] == [
        (a.name, a.s0_m, a.d_m) for a in busy.actors]
    n = len(plain.static)
    assert len(busy.static) > n + 500
    for f in ("kind", "center", "half", "yaw", "reflectivity", "label"):
        np.testing.assert_array_equal(getattr(busy.static, f)[:n], getattr(plain.static, f))
    # the plain clutter returns every hit; the leaves only some
    np.testing.assert_array_equal(busy.static.return_probability[:n], 1.0)


def test_clutter_stays_beyond_the_sidewalk(terrain):
    prims = roadside_clutter(terrain, -100.0, 100.0, np.random.default_rng(1))
    labels = set(np.unique(prims.label).tolist())
    assert {VEGETATION, OTHER_OBJECT} <= labels <= {VEGETATION, OTHER_OBJECT, 50}
    walk_end, _ = terrain.outer_edges()
    _, d = terrain.road_coordinates(prims.center[:, 0], prims.center[:, 1])
    side = (d > 0).astype(int)  # outer_edges: [right, left]
    inner = np.abs(d) - prims.half[:, 1]
    # 2 cm for the road's curvature within one primitive
    assert (inner >= walk_end[side] - 0.02).all()
    leaves = (prims.label == VEGETATION) & (prims.kind == ELLIPSOID)
    assert (prims.half[leaves] <= CLUMP_RADIUS_M[1] + 1e-12).all()
    ret = prims.return_probability[leaves]
    assert ret.min() >= LEAF_RETURN[0] and ret.max() <= LEAF_RETURN[1]
    np.testing.assert_array_equal(prims.return_probability[~leaves], 1.0)


def _hedge_scan(terrain, fill: float):
    out = _Collector(terrain, np.zeros(0))
    foliage(out, np.random.default_rng(0), 20.0, 8.0, (3.0, 0.6, 0.9), fill=fill,
            ellipsoid=False)
    prims = out.primitives()
    lidar = RotatingLidar(elevation_rad=np.deg2rad(np.linspace(-24.0, 2.0, 64)),
                          azimuth_steps=1800, height_m=1.73, range_noise_m=0.0, dropout=0.0)
    origin = np.array([0.0, 0.0, float(terrain.height(np.array(0.0), np.array(0.0))) + 1.73])
    scan = cast(lidar, terrain, prims, origin_world=origin, yaw_rad=0.0,
                rng=np.random.default_rng(1))
    return scan.points[(scan.labels & 0xFFFF) == VEGETATION]


def test_hedges_are_porous():
    terrain = make_terrain("flat", s_min_m=-100, s_max_m=100, rng=np.random.default_rng(0))
    dense, sparse = _hedge_scan(terrain, 0.45), _hedge_scan(terrain, 0.1)
    assert len(dense) > 200 and len(sparse) > 50
    # the hedge spans y 7.4..8.6: rays pass between the clumps and return from inside it,
    # the more so the sparser the foliage
    depth = lambda p: np.percentile(p[:, 1], 90) - np.percentile(p[:, 1], 10)  # noqa: E731
    assert 0.2 < depth(dense) < depth(sparse) <= 1.2 + 2 * CLUMP_RADIUS_M[1]


def test_clutter_keeps_the_label_boxes_pure():
    frames = simulate_drive(terrain="urban", n_frames=2, seed=5, azimuth_steps=900,
                            style=kitti_style(roadside_clutter=True))
    sem = np.concatenate([f.point_labels & 0xFFFF for f in frames])
    assert (sem == VEGETATION).sum() > 1000 and (sem == OTHER_OBJECT).sum() > 50
    for f in frames:
        inside = points_in_boxes(f.points, f.boxes).any(1)
        clutter = np.isin(f.point_labels & 0xFFFF, [VEGETATION, OTHER_OBJECT])
        assert (inside & clutter).sum() <= 0.01 * inside.sum()


def test_default_style_refuses_clutter():
    with pytest.raises(ValueError, match="roadside clutter needs a world style"):
        make_style("default", roadside_clutter=True)
    assert make_style("kitti", roadside_clutter=True).roadside_clutter


def test_simulate_pipeline_flag(tmp_path, capsys):
    from pipelines import chain, simulate

    args = ["--drives", "1", "--frames", "1", "--terrain", "flat", "--seed", "1",
            "--azimuth-steps", "100"]
    assert simulate.main(["--out", str(tmp_path / "k"), *args, "--style", "kitti",
                          "--roadside-clutter"]) == 0
    manifest = json.loads((tmp_path / "k" / "synthetic.json").read_text())
    assert manifest["style"]["roadside_clutter"] is True
    assert simulate.main(["--out", str(tmp_path / "d"), *args, "--roadside-clutter"]) == 2
    assert "roadside clutter needs a world style" in capsys.readouterr().err
    cmd = chain.simulate_cmd(tmp_path, drives=1, frames=1, seed=0, style="kitti",
                             roadside_clutter=True)
    assert cmd[-3:] == ["--style", "kitti", "--roadside-clutter"]


# -- kerb walls --------------------------------------------------------------------------------


def _narrowed(terrain, sides):
    """``terrain`` with 0.5 m kerb-wall sidewalks and no verge on ``sides`` (right, left)."""
    return dataclasses.replace(terrain, sidewalk_width=np.where(sides, 0.5, terrain.sidewalk_width),
                               verge_width=np.where(sides, 0.0, terrain.verge_width))


def test_narrow_kerb_sidewalks_draws_each_side(terrain):
    none, sides = narrow_kerb_sidewalks(terrain, 0.0, np.random.default_rng(1))
    assert not sides.any()
    np.testing.assert_array_equal(none.sidewalk_width, terrain.sidewalk_width)
    np.testing.assert_array_equal(none.verge_width, terrain.verge_width)
    both, sides = narrow_kerb_sidewalks(terrain, 1.0, np.random.default_rng(1))
    assert sides.all()
    assert (both.sidewalk_width >= KERB_SIDEWALK_M[0]).all()
    assert (both.sidewalk_width <= KERB_SIDEWALK_M[1]).all()
    np.testing.assert_array_equal(both.verge_width, 0.0)
    # the default sidewalks are wider than any kerb-wall one: nothing else reads as one
    assert (terrain.sidewalk_width > KERB_SIDEWALK_M[1]).all()
    with pytest.raises(ValueError, match=r"kerb-wall probability must be in \[0, 1\], got 1.5"):
        narrow_kerb_sidewalks(terrain, 1.5, np.random.default_rng(1))


def test_kerb_walls_line_the_back_of_the_sidewalk(terrain):
    narrow = _narrowed(terrain, (True, True))
    prims = kerb_walls(narrow, np.array([True, True]), -100.0, 100.0, np.random.default_rng(0))
    assert set(np.unique(prims.label).tolist()) == {BUILDING, FENCE, VEGETATION}
    walk_end, _ = narrow.outer_edges()
    _, d = narrow.road_coordinates(prims.center[:, 0], prims.center[:, 1])
    side = (d > 0).astype(int)
    assert set(side.tolist()) == {0, 1}
    # nothing on the sidewalk (2 cm for the road's curvature within one primitive)
    assert (np.abs(d) - prims.half[:, 1] >= walk_end[side] - 0.02).all()
    # a row, not a scatter: along each side, pieces that face the sidewalk cover most stations
    facing = np.abs(d) - prims.half[:, 1] <= walk_end[side] + 0.7
    stations = np.arange(-100.0, 100.0, 0.5)
    for k in (0, 1):
        m = facing & (side == k)
        lo, hi = prims.center[m, 0] - prims.half[m, 0], prims.center[m, 0] + prims.half[m, 0]
        covered = ((stations[:, None] >= lo) & (stations[:, None] <= hi)).any(1)
        assert covered.mean() > 0.6
    none = kerb_walls(narrow, np.array([False, False]), -100.0, 100.0, np.random.default_rng(2))
    assert len(none) == 0


def test_kerb_walls_come_after_the_rest_of_the_world(terrain):
    narrow = _narrowed(terrain, (True, False))
    style = kitti_style(roadside_clutter=True)
    plain = make_world(narrow, duration_s=4.0, rng=np.random.default_rng(3), style=style)
    walled = make_world(narrow, duration_s=4.0, rng=np.random.default_rng(3), style=style,
                        kerb_sides=np.array([True, False]))
    assert [(a.name, a.s0_m, a.d_m) for a in walled.actors] == [
        (a.name, a.s0_m, a.d_m) for a in plain.actors]
    n = len(plain.static)
    assert len(walled.static) > n
    for f in ("kind", "center", "half", "yaw", "reflectivity", "label"):
        np.testing.assert_array_equal(getattr(walled.static, f)[:n], getattr(plain.static, f))


def test_narrow_sidewalks_hold_only_what_fits(terrain):
    """A 0.5 m sidewalk has no walking strip, pole or tree pit; the wide one across the road
    keeps its own."""
    style = kitti_style(roadside_clutter=True)
    narrow = _narrowed(terrain, (True, False))
    for t in (terrain, narrow):
        world = make_world(t, duration_s=4.0, rng=np.random.default_rng(3), style=style)
        walkers = np.array([a.d_m for a in world.actors if a.name == "Pedestrian"])
        _, d = t.road_coordinates(world.static.center[:, 0], world.static.center[:, 1])
        walk_end = t.outer_edges()[0]
        on_walk = (np.abs(d) < walk_end[(d > 0).astype(int)]) & (np.abs(d) > ROAD_EDGE_M)
        pits = on_walk & np.isin(world.static.label, [71, 80, 81])  # trunks, poles, signs
        narrowed = t is narrow
        assert (walkers < -ROAD_EDGE_M).any() != narrowed
        assert (walkers > ROAD_EDGE_M).any()
        assert (pits & (d < 0)).any() != narrowed
        assert (pits & (d > 0)).any()


def test_kerb_walls_keep_the_label_boxes_pure():
    frames = simulate_drive(terrain="urban", n_frames=2, seed=5, azimuth_steps=900,
                            style=kitti_style(roadside_clutter=True, kerb_walls=1.0))
    assert frames[0].extras["kerb_walls"] == [True, True]
    near_wall = 0
    for f in frames:
        inside = points_in_boxes(f.points, f.boxes).any(1)
        sem = f.point_labels & 0xFFFF
        clutter = np.isin(sem, [BUILDING, FENCE, VEGETATION, OTHER_OBJECT])
        assert (inside & clutter).sum() <= 0.01 * inside.sum()
        # parked cars stand 0.55 to 1.45 m from the walls behind them (their label boxes 5 cm
        # less): no wall within 0.45 m of a box's side, some within 1.5 m
        cars = f.boxes[[n == "Car" for n in f.names]]
        walls = f.points[np.isin(sem, [BUILDING, FENCE])]
        near, far = cars.copy(), cars.copy()
        near[:, 4] += 2 * 0.45
        far[:, 4] += 2 * 1.5
        assert not points_in_boxes(walls, near).any()
        near_wall += int(points_in_boxes(walls, far).any(0).sum())
    assert near_wall >= 2
    plain = simulate_drive(terrain="urban", n_frames=1, seed=5, azimuth_steps=900,
                           style=kitti_style(roadside_clutter=True))
    assert "kerb_walls" not in plain[0].extras


def test_kerb_walls_need_a_style_and_a_probability(tmp_path, capsys):
    from pipelines import chain, simulate

    with pytest.raises(ValueError, match=r"kerb_walls is a probability per side"):
        kitti_style(kerb_walls=1.5)
    with pytest.raises(ValueError, match="kerb walls need a world style"):
        make_style("default", kerb_walls=0.3)
    args = ["--drives", "1", "--frames", "1", "--terrain", "flat", "--seed", "1",
            "--azimuth-steps", "100", "--style", "kitti"]
    assert simulate.main(["--out", str(tmp_path / "k"), *args, "--kerb-walls", "0.3"]) == 0
    manifest = json.loads((tmp_path / "k" / "synthetic.json").read_text())
    assert manifest["style"]["kerb_walls"] == 0.3
    with pytest.raises(SystemExit) as exit_:
        simulate.main(["--out", str(tmp_path / "b"), *args, "--kerb-walls", "2"])
    assert exit_.value.code == 2
    assert "expected a probability in [0, 1], got 2.0" in capsys.readouterr().err
    cmd = chain.simulate_cmd(tmp_path, drives=1, frames=1, seed=0, style="kitti", kerb_walls=0.3)
    assert cmd[-2:] == ["--kerb-walls", "0.3"]
