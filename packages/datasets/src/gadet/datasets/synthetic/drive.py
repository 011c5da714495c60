"""Drives through the synthetic world: ego motion, per-frame scans, tracked labels.

The ego car drives along its lane at a constant speed; at every 10 Hz frame the HDL-64E of
:mod:`gadet.datasets.synthetic.sensor` takes one turn from 1.73 m above the road under it. The
lidar frame is kept level (roll = pitch = 0) with x along the ego heading, so labels need no
pitch (a world style, :mod:`gadet.datasets.synthetic.style`, lets the lidar sway with the
car and draws its own sensor). Objects are tracked across the frames of a drive: each keeps
its instance id, and it is labelled from the first to the last frame in which the sensor sees
at least one of its points (KITTI tracklets are contiguous in the same way).

With a rig (:mod:`gadet.datasets.synthetic.rig`) the same world is drawn from the same seed
and frame count, whatever the rig: the world's draws come first and the sensors draw only their
noise, so every rig renders the same scene for like-for-like comparisons. Its frames are in
the vehicle frame (KITTI's level lidar frame, whatever the sensors), and they carry each
point's laser, firing time and sensor id in ``extras``.

KITTI's per-object fields are computed through a virtual KITTI camera (the real calibration of
the 2011_09_26 drives): the 2D box and truncation from the projected box corners, and the
occlusion state from the rays that meet the object against those whose first hit it is.
"""

from __future__ import annotations

import warnings

import numpy as np

from gadet.datasets.frame import Frame, ObjectMeta
from gadet.datasets.kitti.calib import KittiCalib
from gadet.datasets.kitti.convert import boxes_lidar_to_camera, project_to_image
from gadet.datasets.synthetic.calibration import kitti_2011_09_26
from gadet.datasets.synthetic.rig import Rig, instance_points, render
from gadet.datasets.synthetic.roadside import KERB_STREAM, narrow_kerb_sidewalks
from gadet.datasets.synthetic.scene import World, actor_poses, actor_primitives, make_world
from gadet.datasets.synthetic.sensor import INSTANCE_SHIFT, Hdl64e, Primitives, cast, hdl64e
from gadet.datasets.synthetic.style import DriveStyle, WorldStyle, draw_drive_style, tilt_matrix
from gadet.datasets.synthetic.terrain import TERRAINS, make_terrain
from gadet.geometry.boxes import corners_3d, wrap_angle

TERRAIN_CHOICES = (*TERRAINS, "mixed")
DATE = "2030_01_01"
IMAGE_SIZE = (1242, 375)
#: ``Frame.extras`` keys of a rig's per-point fields, each (N,): laser (uint16), firing time
#: after the frame's start (float32, s) and sensor id (uint8, the rig's order).
POINT_FIELDS = ("point_ring", "point_time_s", "point_sensor")


def kitti_calib() -> KittiCalib:
    """The calibration of KITTI's 2011_09_26 drives, every key of the devkit's three files
    (:func:`gadet.datasets.synthetic.calibration.kitti_2011_09_26`)."""
    return kitti_2011_09_26()


def check_counts(*, n_frames: int, azimuth_steps: int) -> None:
    """Raise ``ValueError`` on a frame count below 1 or fewer than 8 azimuth steps."""
    if isinstance(n_frames, bool) or not isinstance(n_frames, int | np.integer) or n_frames < 1:
        raise ValueError(f"n_frames must be a positive integer, got {n_frames!r}")
    if (isinstance(azimuth_steps, bool) or not isinstance(azimuth_steps, int | np.integer)
            or azimuth_steps < 8):
        raise ValueError(f"azimuth_steps must be an integer >= 8, got {azimuth_steps!r}")


def simulate_drive(
    *,
    terrain: str,
    n_frames: int,
    seed: int,
    azimuth_steps: int = 2000,
    drive_index: int = 1,
    density: float = 1.0,
    rig: Rig | None = None,
    style: WorldStyle | None = None,
) -> list[Frame]:
    """Simulate one drive of ``n_frames`` frames at 10 Hz.

    Parameters
    ----------
    terrain : {"flat", "hilly", "urban", "mixed"}
        ``mixed`` draws one of the other three from the seed.
    n_frames : int
        At least 1.
    seed : int
        Everything is drawn from it: the same seed gives the same frames.
    azimuth_steps : int
        Firings per laser per turn (2,000 for KITTI; fewer for fast tests).
    drive_index : int
        Names the drive ``2030_01_01_drive_<nnnn>_sync``.
    density : float
        Scales how many objects are placed.
    rig : Rig, optional
        The sensors; ``None`` is the KITTI HDL-64E alone with ``azimuth_steps`` firings (the
        default, whose frames carry no per-point fields). A rig's own firing counts hold and
        ``azimuth_steps`` is not used.
    style : WorldStyle, optional
        ``None``: the first world, bit for bit. A style (:mod:`gadet.datasets.synthetic.style`)
        shapes the world and, without a rig, the sensor after KITTI; its per-drive draws come
        from ``seed`` and are listed in ``extras["style_draw"]``. With a rig, the style's
        objects and surfaces hold, and the rig's sensors stay as they are.

    Returns
    -------
    list of Frame
        ``source="synthetic"``, ``fov="360"``, ``point_labels`` set (SemanticKITTI ids,
        instance in the upper 16 bits), ``calib`` the KITTI calibration, boxes in the lidar
        frame, ``meta.track_id`` the instance ids. ``extras`` holds ``T_world_lidar`` (4, 4),
        ``terrain`` (the kind drawn), ``ego_speed_mps`` and ``n_points`` (per box); with a
        rig also ``rig`` (its name) and the :data:`POINT_FIELDS`; with a style ``style`` (its
        name) and ``style_draw``, and with ``style.kerb_walls`` also ``kerb_walls`` (which
        sides, right then left, have kerb walls). A style's ego sway makes ``T_world_lidar``
        pitch and roll.
    """
    if terrain not in TERRAIN_CHOICES:
        raise ValueError(f"terrain must be one of {TERRAIN_CHOICES}, got {terrain!r}")
    check_counts(n_frames=n_frames, azimuth_steps=azimuth_steps)
    if not 1 <= drive_index <= 9999:
        raise ValueError(f"drive_index must be in 1..9999, got {drive_index}")
    rng = np.random.default_rng(seed)
    kind = str(rng.choice(TERRAINS)) if terrain == "mixed" else terrain
    sensor = hdl64e(azimuth_steps=azimuth_steps)
    drive_style = None
    if style is not None:
        drive_style = draw_drive_style(style, seed=seed, azimuth_steps=azimuth_steps)
        density = density * drive_style.density
        if rig is None:
            sensor = drive_style.sensor
    if rig is not None and rig.rate_hz != sensor.rate_hz:
        raise ValueError(f"rig {rig.name!r} runs at {rig.rate_hz} Hz; drives are at "
                         f"{sensor.rate_hz} Hz")
    duration = n_frames / sensor.rate_hz
    ground = make_terrain(kind, s_min_m=-450.0, s_max_m=14.0 * duration + 450.0, rng=rng)
    kerb_sides = None
    if style is not None and style.kerb_walls > 0:
        ground, kerb_sides = narrow_kerb_sidewalks(
            ground, style.kerb_walls, np.random.default_rng([int(seed) % 2**63, KERB_STREAM]))
    world = make_world(ground, duration_s=duration, rng=rng, density=density, style=style,
                       kerb_sides=kerb_sides)
    calib = kitti_calib()
    drive = f"{DATE}_drive_{drive_index:04d}_sync"
    sway = drive_style if rig is None else None
    raw = [
        _simulate_frame(sensor, world, i, rng=np.random.default_rng([seed, i]), rig=rig,
                        sway=sway)
        for i in range(n_frames)
    ]
    styled = ({} if style is None else
              {"style": style.name, "style_draw": drive_style.summary()})
    if kerb_sides is not None:
        styled["kerb_walls"] = [bool(v) for v in kerb_sides]
    # label each actor from its first to its last frame with points
    counts = np.stack([r["n_points"] for r in raw])  # (F, A)
    seen = counts > 0
    any_seen = seen.any(0)
    first = np.where(any_seen, seen.argmax(0), n_frames)
    last = np.where(any_seen, n_frames - 1 - seen[::-1].argmax(0), -1)
    frames = []
    for i, r in enumerate(raw):
        keep = np.flatnonzero((first <= i) & (i <= last))
        boxes = r["boxes_lidar"][keep].astype(np.float32)
        meta = _camera_meta(boxes, calib, r["visible"][keep], r["unoccluded"][keep],
                            track_ids=np.array([world.actors[k].track_id for k in keep]))
        frames.append(
            Frame(
                points=r["points"], boxes=boxes,
                names=tuple(world.actors[k].name for k in keep), meta=meta,
                source="synthetic", drive=drive, frame_id=f"{i:010d}",
                timestamp_s=i / sensor.rate_hz, fov="360", calib=calib,
                point_labels=r["labels"],
                extras={"T_world_lidar": r["T_world_lidar"], "terrain": kind,
                        "ego_speed_mps": world.ego_speed_mps, "n_points": counts[i, keep],
                        **r.get("fields", {}), **styled},
            )
        )
    return frames


def ego_pose(world: World, time_s: float, sensor: Hdl64e) -> np.ndarray:
    """``T_world_lidar`` (4, 4) of the level lidar at ``time_s``."""
    s = world.ego_speed_mps * time_s
    x, y = world.terrain.world_xy(np.array(s), np.array(world.ego_d_m))
    yaw = float(world.terrain.heading_at(np.array(s)))
    z = float(world.terrain.height(x, y)) + sensor.height_m
    c, sn = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -sn], [sn, c]]
    T[:3, 3] = [float(x), float(y), z]
    return T


def _simulate_frame(sensor: Hdl64e, world: World, index: int, *, rng: np.random.Generator,
                    rig: Rig | None = None, sway: DriveStyle | None = None):
    t = index / sensor.rate_hz
    T = ego_pose(world, t, sensor)
    yaw = float(np.arctan2(T[1, 0], T[0, 0]))
    boxes_world, poses = actor_poses(world, t)
    prims = Primitives.concatenate([world.static, actor_primitives(world, poses)])
    n_actors = len(world.actors)
    fields = {}
    if rig is None:
        scan = cast(sensor, world.terrain, prims, origin_world=T[:3, 3], yaw_rad=yaw, rng=rng)
        inst = (scan.labels >> INSTANCE_SHIFT).astype(np.int64)
        n_points = np.bincount(inst, minlength=n_actors + 1)[1 : n_actors + 1]
        visible = np.zeros(n_actors, np.int64)
        unoccluded = np.zeros(n_actors, np.int64)
        ids = scan.instance_ids
        ok = (ids >= 1) & (ids <= n_actors)
        visible[ids[ok] - 1] = scan.rays_visible[ok]
        unoccluded[ids[ok] - 1] = scan.rays_unoccluded[ok]
    else:
        scan = render(rig, world.terrain, prims, T_world_vehicle=T, frame_index=index,
                      n_instances=n_actors, rng=rng)
        n_points = instance_points(scan.labels, n_actors)
        visible, unoccluded = scan.rays_visible[1:], scan.rays_unoccluded[1:]
        fields = {"rig": rig.name, **dict(zip(POINT_FIELDS, (scan.ring, scan.time_s,
                                                              scan.sensor_id), strict=True))}
    # boxes into the lidar frame
    rel = boxes_world[:, :3] - T[:3, 3]
    c, s = np.cos(yaw), np.sin(yaw)
    boxes = boxes_world.copy()
    boxes[:, 0] = c * rel[:, 0] + s * rel[:, 1]
    boxes[:, 1] = -s * rel[:, 0] + c * rel[:, 1]
    boxes[:, 2] = rel[:, 2]
    boxes[:, 6] = wrap_angle(boxes_world[:, 6] - yaw)
    points = scan.points
    if sway is not None:
        # the level scan and boxes, seen from the pitched and rolled lidar (p_lidar = R^T p)
        R = tilt_matrix(*sway.pitch_roll_rad(t))
        points = np.concatenate([(points[:, :3].astype(np.float64) @ R).astype(np.float32),
                                 points[:, 3:]], axis=1)
        boxes[:, :3] = boxes[:, :3] @ R
        T = T.copy()
        T[:3, :3] = T[:3, :3] @ R
    return {
        "points": points, "labels": scan.labels, "boxes_lidar": boxes,
        "n_points": n_points, "visible": visible, "unoccluded": unoccluded, "T_world_lidar": T,
        "fields": fields,
    }


def _camera_meta(
    boxes: np.ndarray, calib: KittiCalib, visible: np.ndarray, unoccluded: np.ndarray, *,
    track_ids: np.ndarray,
) -> ObjectMeta:
    """KITTI truncation, occlusion, alpha and 2D boxes of lidar boxes through the camera."""
    m = len(boxes)
    meta = ObjectMeta.empty(m)
    bbox = np.full((m, 4), -1.0, np.float32)
    truncation = np.ones(m, np.float32)
    alpha = np.full(m, -10.0, np.float32)
    if m:
        bbox[:], truncation[:], in_image = image_boxes(boxes, calib)
        location, _, rotation_y = boxes_lidar_to_camera(boxes, calib)
        a = wrap_angle(rotation_y - np.arctan2(location[:, 0], location[:, 2]))
        alpha = np.where(in_image, a, -10.0).astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(unoccluded > 0, visible / np.maximum(unoccluded, 1), np.nan)
    occlusion = np.where(np.isnan(frac), 3, np.where(frac >= 0.8, 0, np.where(frac >= 0.4, 1, 2)))
    return ObjectMeta(
        truncation=truncation, occlusion=occlusion.astype(np.int8), alpha_rad=alpha,
        bbox_2d=bbox, score=meta.score, track_id=np.asarray(track_ids, np.int32),
    )


def image_boxes(
    boxes: np.ndarray, calib: KittiCalib, image_size: tuple[int, int] = IMAGE_SIZE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """2D boxes, truncation and an in-image flag of lidar boxes in the left colour camera.

    Returns
    -------
    bbox : ndarray of shape (M, 4)
        ``[left, top, right, bottom]`` clipped to the image; ``-1`` rows where not in the image.
    truncation : ndarray of shape (M,)
        Fraction of the projected box outside the image (1 where not in the image).
    in_image : ndarray of shape (M,), bool
        The box centre lies in front of the camera and its clipped 2D box is not empty.
    """
    width, height = image_size
    m = len(boxes)
    corners = corners_3d(np.asarray(boxes, np.float64)).reshape(-1, 3)
    uv, depth = project_to_image(corners, calib)
    uv, depth = uv.reshape(m, 8, 2), depth.reshape(m, 8)
    _, centre_depth = project_to_image(np.asarray(boxes, np.float64)[:, :3], calib)
    front = depth > 0.1
    big = 1e5
    u = np.where(front, np.clip(uv[..., 0], -big, big), np.nan)
    v = np.where(front, np.clip(uv[..., 1], -big, big), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # rows with every corner behind
        lo = np.stack([np.nanmin(u, 1), np.nanmin(v, 1)], 1)
        hi = np.stack([np.nanmax(u, 1), np.nanmax(v, 1)], 1)
    # a corner behind the camera: the box reaches out of the image on that side
    behind = ~front.all(1)
    lo_c = np.clip(lo, 0, [width - 1, height - 1])
    hi_c = np.clip(hi, 0, [width - 1, height - 1])
    area = np.prod(np.maximum(hi - lo, 0), 1)
    area_c = np.prod(np.maximum(hi_c - lo_c, 0), 1)
    in_image = (centre_depth > 0) & front.any(1) & (area_c > 0)
    in_image &= np.isfinite(lo).all(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        trunc = np.where(area > 0, 1.0 - area_c / area, 1.0)
    trunc = np.where(behind, np.maximum(trunc, 0.5), trunc)
    trunc = np.where(in_image, np.clip(trunc, 0.0, 1.0), 1.0)
    bbox = np.where(in_image[:, None], np.hstack([lo_c, hi_c]), -1.0)
    return bbox, trunc, in_image


__all__ = ["DATE", "IMAGE_SIZE", "POINT_FIELDS", "TERRAIN_CHOICES", "ego_pose", "image_boxes",
           "kitti_calib", "simulate_drive"]
