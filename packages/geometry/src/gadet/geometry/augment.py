"""Training augmentation: GT sampling onto free ground, flip, global rotation and global scale
(paper, section 3.5; the GT database idea is OpenPCDet's, the ground test is the paper's).

OpenPCDet pastes database objects onto one road plane, so on a hill they float or sink. Here a
candidate placement is accepted only where the *local* ground model says the ground is free:

1. **Azimuth, not translation.** A database object keeps its range from the sensor and is turned
   about the sensor's z axis to a new azimuth (its yaw turns with it). The sensor then still sees
   the side of the object that was lit when it was recorded, and its point density still fits
   its range, which an arbitrary translation would break.
2. **Ground under the whole footprint.** The footprint is sampled every ``footprint_step_m``
   (edges included); every sample must have a ground height (a valid surface cell: observed
   ground, not an occlusion shadow) and the heights must span at most ``max_ground_range_m``
   (flat enough that the box rests on it).
3. **Nothing there.** BEV IoU 0 with every existing box and every box placed before it, and no
   scene point that is *not* ground (``ground.is_ground(..., tolerance_m)``) inside the box.
4. **z from the local ground.** The box bottom is the local ground height at the footprint's
   centre: the median z of the scene's ground points over the footprint (grown by 0.25 m a
   side, within 0.5 m of the model's height there). Fewer than 3 such points (ground not
   observed), or a 10-90 % height spread above ``max_ground_range_m`` (a curb or a bank that
   the min-filtered surface smooths away), rejects the placement. On a planar slope the median
   over a symmetric footprint is the height at its centre, and it reads the ground as measured
   rather than the min-filtered surface, which sits a few cm low on slopes and reads the road
   beside a raised sidewalk. A bottom at the centre height is how KITTI and its tracklets label
   boxes (the bottom centre on the ground), so pasted boxes look like labelled ones; on a slope
   one end dips into the ground and the other lifts by at most half the footprint's height
   range, which steps 2 and 4 bound. Taking the maximum over the footprint instead would float
   every object on a slope by that much.
5. The scene's ground points inside the pasted box (the ground the object now hides) are removed,
   and the object's points are added.

Quotas follow OpenPCDet: ``quotas={"Car": 15}`` tops a scene up to 15 cars, so a frame with 4
cars gets at most 11 more. Every function takes an ``rng``, never changes its inputs, and returns
the parameters it drew as a frozen dataclass, so that a run can be logged and replayed.

Speed (issue 5). Most candidates fail the footprint test (step 2), which only reads the ground
model at the footprint samples. So the database objects of a class are tested a chunk at a time
(their azimuths drawn together, the rng rewound to the draws actually used, every footprint read
in one ``height_at``), and the scene's ground labels and a coarse spatial index of its points
(:class:`_PointIndex`) are built only when a first candidate gets past step 2 and step 3's
overlap test; every later point test (step 3's blockers, step 4's ground points, step 5's
removal) then reads the points of a few index cells instead of the whole frame. The footprint's
sample grid is cached per object size. The overlap test clips polygons only for boxes within
1 mm of touching (:func:`_overlaps`), and the bottom height's percentiles are NumPy's arithmetic
without its per-call overhead (:func:`_percentiles`). Placements, points and draws are those of
the direct computation, bit for bit (tests/geometry/test_augment.py keeps it as a reference).
Where numba is installed the placement is compiled (:mod:`gadet.geometry._augment_kernels`,
the same results): one call per chunk runs every try in order (its footprint test when the loop
reaches it, the overlap test, the bottom height, the occupancy test) and marks the points a
placed box replaces, handing back to Python only the first point test (to build the scene) and
boxes within 1 mm of touching (the exact IoU). The point queries label the points they read
instead of the whole frame, the ring-gap bridge (``bridge_cells``) is read cell by cell where a
footprint touches it, and the pasted frame is left in parts (:class:`PastedScene`) for
:func:`flip_rotate_scale`, the three global transforms in one pass (the same arrays), to write
once. Each class tries at most ``objects_per_slot`` objects per missing one, and its pool is
indexed once per database, so the work follows the quotas, not the database's size. On the 9
KITTI sweeps at 0.2 m (a 24-object database) ``sample_ground_truth`` takes about 7 ms per frame;
with a 20k-object database, which fills the quotas (26 objects pasted per frame), about 14.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from gadet.geometry._jit import numba_enabled
from gadet.geometry.boxes import (
    flip_y,
    half_extents_bev,
    iou_bev,
    points_in_boxes,
    rotate_z,
    scale,
    separation_bev,
    wrap_angle,
)
from gadet.geometry.grid import BevGrid
from gadet.geometry.ground import GroundSurface

DEFAULT_FOOTPRINT_STEP_M = 0.2
DEFAULT_MAX_GROUND_RANGE_M = 0.25
DEFAULT_GROUND_TOLERANCE_M = 0.2
DEFAULT_TRIES_PER_OBJECT = 8
#: Four objects per slot: on the 9 KITTI sweeps about a third of the drawn objects fit
#: somewhere, so four draws fill a slot most of the time.
DEFAULT_OBJECTS_PER_SLOT = 4
MIN_GROUND_POINTS = 3
MAX_BOTTOM_SEARCH_M = 0.5
FOOTPRINT_MARGIN_M = 0.25


@dataclass(frozen=True)
class SampledObjects:
    """What :func:`sample_ground_truth` pasted; arrays have length K (objects placed).

    Attributes
    ----------
    database_index : ndarray of shape (K,), int64
        Which database entries were placed, in placement order.
    boxes : ndarray of shape (K, 7), float32
        Their boxes in the scene, lidar frame.
    names : tuple of str
    rotation_rad : ndarray of shape (K,), float64
        The turn about the sensor's z axis that took each object to its new azimuth.
    ground_height_m : ndarray of shape (K,), float64
        The local ground height under each box centre (the box bottom).
    n_points_added : int
    n_points_removed : int
        Scene (ground) points removed from inside the pasted boxes.
    n_tries : int
        Candidate placements tested in all.
    n_rejected : dict of str to int
        Why the others failed: ``"ground"`` (footprint not all ground, or too uneven),
        ``"overlap"`` (BEV IoU > 0 with a box) and ``"occupied"`` (a non-ground point inside).
    """

    database_index: np.ndarray
    boxes: np.ndarray
    names: tuple[str, ...]
    rotation_rad: np.ndarray
    ground_height_m: np.ndarray
    n_points_added: int
    n_points_removed: int
    n_tries: int
    n_rejected: dict


@dataclass(frozen=True)
class FlipParams:
    """Whether :func:`random_flip` mirrored the scene across the x-z plane (``y -> -y``)."""

    flipped: bool


@dataclass(frozen=True)
class RotationParams:
    """The angle :func:`random_rotation` turned the scene by, CCW about +z, radians."""

    angle_rad: float


@dataclass(frozen=True)
class ScaleParams:
    """The factor :func:`random_scale` scaled the scene by, about the sensor origin."""

    factor: float


def _check_scene(points, boxes) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points)
    b = np.asarray(boxes)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"points must be (N, >=3), got {p.shape}")
    if b.ndim != 2 or b.shape[1] != 7:
        raise ValueError(f"boxes must be (M, 7), got {b.shape}")
    return p, b


def _near_mask(x: np.ndarray, y: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(N,) bool: points within the BEV square circumscribing the box (a cheap prefilter)."""
    r = _square_radius(box)
    return (np.abs(x - np.float32(box[0])) <= r) & (np.abs(y - np.float32(box[1])) <= r)


def _square_radius(box: np.ndarray) -> float:
    """Half the edge of the BEV square circumscribing ``box`` (its half-diagonal, plus 1 mm)."""
    return 0.5 * float(np.hypot(box[3], box[4])) + 1e-3


def footprint_samples(boxes: np.ndarray, step_m: float) -> np.ndarray:
    """BEV sample positions over box footprints, every <= ``step_m`` with the edges included.

    Parameters
    ----------
    boxes : ndarray of shape (T, 7)
        Boxes of one size (the same l and w), e.g. one object at several azimuths.

    Returns
    -------
    ndarray of shape (T, S, 2)
    """
    x, y = _footprint_xy(boxes, step_m)
    return np.stack([x, y], axis=2)


@functools.lru_cache(maxsize=4096)
def _footprint_grid(l_m: float, w_m: float, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(1, S) box-frame offsets ``u`` (along l) and ``v`` (across) of the footprint samples."""
    nx = max(2, int(np.ceil(l_m / step_m)) + 1)
    ny = max(2, int(np.ceil(w_m / step_m)) + 1)
    u, v = np.meshgrid(
        np.linspace(-l_m / 2, l_m / 2, nx), np.linspace(-w_m / 2, w_m / 2, ny), indexing="ij"
    )
    u, v = u.ravel()[None], v.ravel()[None]
    u.setflags(write=False)
    v.setflags(write=False)
    return u, v


def _footprint_xy(boxes: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(T, S) x and y of :func:`footprint_samples`."""
    x, y = _footprints_xy(boxes[None], step_m)
    return x[0], y[0]


def _object_grids(cands: np.ndarray, step_m: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`_footprint_grid` of each object of ``cands`` (C, T, 7), its tries sharing a size."""
    return [_footprint_grid(float(b[0, 3]), float(b[0, 4]), float(step_m)) for b in cands]


def _footprints_xy(cands: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(C, T, S) x and y of the footprint samples of objects ``cands`` (C, T, 7), each object's
    tries sharing one size. Objects with fewer samples than the largest (S) repeat their own
    first one, which changes no footprint's max, min or finiteness."""
    grids = _object_grids(cands, step_m)
    n_s = max(u.shape[1] for u, _ in grids)
    u = np.empty((len(cands), 1, n_s))
    v = np.empty((len(cands), 1, n_s))
    for k, (uk, vk) in enumerate(grids):
        u[k, 0, : uk.shape[1]], u[k, 0, uk.shape[1] :] = uk[0], uk[0, 0]
        v[k, 0, : vk.shape[1]], v[k, 0, vk.shape[1] :] = vk[0], vk[0, 0]
    c, s = np.cos(cands[:, :, 6:7]), np.sin(cands[:, :, 6:7])
    x = cands[:, :, 0:1] + c * u - s * v
    y = cands[:, :, 1:2] + s * u + c * v
    return x, y


def _local_ground(ground, boxes: np.ndarray, *, step_m: float, max_range_m: float) -> np.ndarray:
    """(T,) ground height at each box centre where its whole footprint is ground and flat
    enough, NaN elsewhere."""
    x, y = _footprint_xy(boxes, step_m)
    t, n = x.shape
    xy = np.empty((t * n + t, 2))  # the footprint samples, then the centres
    xy[: t * n, 0] = x.reshape(-1)
    xy[: t * n, 1] = y.reshape(-1)
    xy[t * n :] = boxes[:, :2]
    h = np.asarray(ground.height_at(xy), np.float64)
    foot, centre = h[: t * n].reshape(t, n), h[t * n :]
    with np.errstate(invalid="ignore"):
        ok = np.all(np.isfinite(foot), axis=1) & np.isfinite(centre)
        ok &= (np.max(foot, axis=1) - np.min(foot, axis=1)) <= max_range_m
    return np.where(ok, centre, np.nan)


#: The compiled crop's ``skip`` for "no row skipped".
_NO_SKIP = np.zeros(0, bool)

#: Fewest database objects tested together (see sample_ground_truth's loop).
_MIN_CHUNK = 4


def _rotate_boxes_many(boxes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(C, T, 7): each of ``boxes`` (C, 7) turned about the sensor's z axis by its ``angles``
    (C, T); row ``k`` is ``_rotate_boxes(boxes[k], angles[k])`` bit for bit."""
    b = boxes.astype(np.float64)
    out = np.repeat(b[:, None, :], angles.shape[1], axis=1)
    c, s = np.cos(angles), np.sin(angles)
    out[..., 0] = c * b[:, 0:1] - s * b[:, 1:2]
    out[..., 1] = s * b[:, 0:1] + c * b[:, 1:2]
    out[..., 6] = wrap_angle(b[:, 6:7] + angles)
    return out


@dataclass(frozen=True)
class _Bridge:
    """The footprint test's reading of a surface grown ``sqrt(k2)`` cells into its empty cells,
    cell by cell (:func:`gadet.geometry._augment_kernels.bridged_height`): ``reach = floor(k)``,
    and the cells answered so far (``known``) with their heights (``memo``)."""

    reach: int
    k2: float
    known: np.ndarray
    memo: np.ndarray

    @staticmethod
    def of(surface: GroundSurface, k_cells: float) -> _Bridge:
        return _Bridge(int(math.floor(k_cells)), float(k_cells) ** 2,
                       np.zeros(surface.height.shape, bool),
                       np.empty(surface.height.shape, np.float32))

    def arguments(self) -> tuple:
        return self.reach, self.k2, self.known, self.memo


#: The bridge arguments of footprint_ground for "the surface as it is".
_NO_BRIDGE = (-1, 0.0, np.zeros((1, 1), bool), np.zeros((1, 1), np.float32))
#: place_chunk's footprint arguments when it is given the heights (never read).
_NO_FOOTPRINT = (np.zeros(1), np.zeros(1), np.zeros(2, np.int64),
                 (np.float32(0), np.float32(0), np.float32(1), np.uint32(0), np.uint32(0),
                  np.zeros((1, 1), np.float32), *_NO_BRIDGE))


def _footprint_ground(ground, bridge_cells: float) -> tuple[object, _Bridge | None]:
    """What the footprint test reads: ``ground`` grown ``bridge_cells`` into its empty cells.

    A :class:`~gadet.geometry.ground.GroundSurface` with the compiled look-up is read through a
    :class:`_Bridge` (only the cells that footprints touch are worked out); another surface is
    filled (:meth:`GroundSurface.fill`, the same heights). Other models come back as they are.
    """
    if not bridge_cells > 0 or not isinstance(ground, GroundSurface):
        return ground, None
    if numba_enabled() and type(ground) is GroundSurface and ground._compiled_lookup():
        return ground, _Bridge.of(ground, bridge_cells)
    return ground.fill(bridge_cells), None


@dataclass(frozen=True)
class _FootprintArgs:
    """What the compiled footprint test reads for a chunk of candidates (C, T, 7): ``np.cos``
    and ``np.sin`` of their yaws (C, T), every object's box-frame sample offsets ``u``, ``v``
    one after another (object ``k``'s: ``starts[k] : starts[k + 1]``), and ``surface``, the
    ground's compiled look-up and the bridge's arguments (``_augment_kernels.footprint_height``).
    """

    cos: np.ndarray
    sin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    starts: np.ndarray
    surface: tuple

    @staticmethod
    def of(ground, cands: np.ndarray, step_m: float,
           bridge: _Bridge | None) -> _FootprintArgs | None:
        """The arguments, or None where the compiled test does not take ``ground`` (numba off,
        not exactly a :class:`~gadet.geometry.ground.GroundSurface`, not float32)."""
        n_obj = len(cands)
        if not (numba_enabled() and type(ground) is GroundSurface and n_obj):
            return None
        lookup = ground._compiled_lookup()
        if lookup is None:
            return None
        x0, y0, inv_cell, n_x, n_y, height = lookup
        grids = _object_grids(cands, step_m)
        starts = np.zeros(n_obj + 1, np.int64)
        np.cumsum([g[0].shape[1] for g in grids], out=starts[1:])
        bits = (np.float32(n_x).view(np.uint32), np.float32(n_y).view(np.uint32))
        return _FootprintArgs(
            # the very calls of _footprints_xy (NumPy's SIMD cos may round otherwise on other
            # strides)
            cos=np.cos(cands[:, :, 6:7])[..., 0], sin=np.sin(cands[:, :, 6:7])[..., 0],
            u=np.concatenate([g[0][0] for g in grids]),
            v=np.concatenate([g[1][0] for g in grids]),
            starts=starts,
            surface=(x0, y0, inv_cell, *bits, height,
                     *(_NO_BRIDGE if bridge is None else bridge.arguments())),
        )


def _local_ground_many(
    ground, cands: np.ndarray, *, step_m: float, max_range_m: float,
    bridge: _Bridge | None = None,
) -> np.ndarray:
    """(C, T): :func:`_local_ground` of each object's candidates ``cands[k]`` (T, 7), every
    footprint of every object read in one ``height_at``.

    The footprint test per candidate is ``isfinite(centre) and max - min <= max_range_m`` over
    its samples: NaN (and an infinite height) in a footprint makes ``max - min`` NaN or
    infinite, so this is :func:`_local_ground`'s "all finite and flat enough". On a
    :class:`~gadet.geometry.ground.GroundSurface` with numba, one compiled loop reads the samples
    without building them (:func:`gadet.geometry._augment_kernels.footprint_ground`, the same
    heights and tests), through ``bridge`` when given (:func:`_footprint_ground`).
    """
    n_obj, n_try = cands.shape[:2]
    args = _FootprintArgs.of(ground, cands, step_m, bridge)
    if args is not None:
        from gadet.geometry import _augment_kernels  # imports numba

        out = np.empty((n_obj, n_try))
        _augment_kernels.footprint_ground(
            np.ascontiguousarray(cands[:, :, 0]), np.ascontiguousarray(cands[:, :, 1]),
            args.cos, args.sin, args.u, args.v, args.starts, float(max_range_m), args.surface,
            out,
        )
        return out
    assert bridge is None, "a _Bridge is made only for the compiled look-up"
    x, y = _footprints_xy(cands, step_m)  # (C, T, S)
    n_s = x.shape[2]
    n_samples = x.size
    xy = np.empty((n_samples + n_obj * n_try, 2))  # all footprint samples, then the centres
    xy[:n_samples, 0] = x.reshape(-1)
    xy[:n_samples, 1] = y.reshape(-1)
    xy[n_samples:] = cands[:, :, :2].reshape(-1, 2)
    h = np.asarray(ground.height_at(xy), np.float64)
    foot, centre = h[:n_samples].reshape(n_obj * n_try, n_s), h[n_samples:]
    with np.errstate(invalid="ignore"):
        spread = np.max(foot, axis=1) - np.min(foot, axis=1)
        ok = np.isfinite(centre) & (spread <= max_range_m)
    return np.where(ok, centre, np.nan).reshape(n_obj, n_try)


def _bottom_height(
    scene: _Scene,
    box: np.ndarray,
    model_z: float,
    *,
    max_range_m: float,
) -> float:
    """The box bottom from the ground points measured under the footprint, or NaN.

    The footprint is grown by ``FOOTPRINT_MARGIN_M`` on each side (so that a pedestrian's small
    footprint still holds a few lidar returns), and only ground points within
    ``MAX_BOTTOM_SEARCH_M`` of the model's height ``model_z`` count. NaN (reject) when fewer than
    ``MIN_GROUND_POINTS`` remain (the ground there is not observed) or when their 10th to 90th
    percentile heights span more than ``max_range_m`` (too steep or stepped: a curb, a bank).
    """
    column = box.copy()
    column[3] += 2 * FOOTPRINT_MARGIN_M
    column[4] += 2 * FOOTPRINT_MARGIN_M
    column[2], column[5] = model_z, 2.0 * MAX_BOTTOM_SEARCH_M
    z = scene.z_inside(column, ground=True)
    if len(z) < MIN_GROUND_POINTS:
        return float("nan")
    lo, mid, hi = _percentiles(z, (10, 50, 90))
    return mid if hi - lo <= max_range_m else float("nan")


def _percentiles(z: np.ndarray, q: tuple[float, ...]) -> tuple[float, ...]:
    """``np.percentile(z, q)`` (its default "linear" method) of finite float32 ``z``, bit for bit.

    NumPy's call costs about 250 us of overhead on a few hundred values, more than the rest of
    a placement test; this is its arithmetic on the sorted values: the virtual index
    ``v = (n - 1) * q / 100`` in float64, its floor ``i`` and ``g = v - i``, then with
    ``a, b = z[i], z[i + 1]`` and ``d = b - a`` in float32, ``a + d * g`` in float64 (or
    ``b - d * (1 - g)`` when ``g >= 0.5``); the last value where ``v >= n - 1``.
    tests/geometry/test_augment.py compares it with NumPy.

    Parameters
    ----------
    z : ndarray of shape (n,), float32, n >= 1
        Finite values (NumPy would return NaN for a NaN; callers pass points inside a box).
    q : tuple of float
        Percentiles in [0, 100].

    Returns
    -------
    tuple of float
    """
    zs = np.sort(z)
    n = len(zs)
    out = []
    for p in q:
        v = (n - 1) * (p / 100)
        if v >= n - 1:
            out.append(float(zs[-1]))
            continue
        i = math.floor(v)
        g = v - i
        a, b = zs[i], zs[i + 1]
        d = float(b - a)  # float32 difference, as NumPy's lerp takes it
        out.append(float(b) - d * (1 - g) if g >= 0.5 else float(a) + d * g)
    return tuple(out)


#: Cells of :class:`_PointIndex` hold keys in uint16 (numpy's radix sort): at most 65535 cells.
_INDEX_MAX_CELLS = 65535
#: How far past a query's rectangle the index cells it reads must reach, metres: far above the
#: float32 rounding of a point's cell key (about 1e-5 m at 100 m from the index's corner), so
#: that the cells read hold every point the exact test takes.
_SPAN_MARGIN_M = 1e-3
#: Edge of an index cell, metres (larger when the scene's extent needs it). A query reads the
#: cells under the box's axis-aligned extent; 1 m cells made GT sampling's placement path about
#: 1.35x faster than 2 m on the 9 KITTI sweeps, and 0.5 m is slower again (17.2 against 12.1 ms
#: per frame: four times the cells to count and to walk). The same placements either way.
_INDEX_CELL_M = 1.0
#: :meth:`_Scene.compiled_arrays` before the scene is prepared: arrays of the right types that
#: the kernel never reads.
_NO_LABELLER = (*(np.float32(0),) * 5, *(np.uint32(0),) * 3, np.zeros((1, 1), np.float32),
                np.float32(0))
_NO_MARK = np.zeros(0, bool)
_NO_SCENE = (np.zeros(0, np.int64), np.zeros(2, np.int64), 0.0, 0.0, 1.0, 1, 1, _SPAN_MARGIN_M,
             np.zeros((0, 3), np.float32), np.zeros(0, bool), _NO_LABELLER,
             np.zeros(0, np.float32))


@dataclass(frozen=True)
class _PointIndex:
    """The scene's points grouped by coarse BEV cell, for :func:`_near_mask` queries.

    Cell ``(a, b)`` holds the points with ``clip(floor((x - x0) / cell_m), 0, n_a - 1) == a``
    (and the same along y); ``order[starts[a * n_b + b] : starts[a * n_b + b + 1]]`` are their
    indices. A query reads the cells that its rectangle, grown by ``_SPAN_MARGIN_M``, touches,
    so that float rounding can never leave out a point the exact test would take.
    """

    order: np.ndarray  # (N,) int64
    starts: np.ndarray  # (n_a * n_b + 1,) int64
    x0: float
    y0: float
    cell_m: float
    n_a: int
    n_b: int

    @staticmethod
    def build(
        x: np.ndarray, y: np.ndarray, region: tuple[float, float, float, float] | None = None
    ) -> _PointIndex:
        """Index points by their (finite) coordinates ``x``, ``y`` (N,).

        ``region`` ``(x_lo, y_lo, x_hi, y_hi)``, metres: the cells cover it instead of the
        points' bounds (which then need no pass over the points). Points outside lie in the edge
        cells, as every point beyond the cells does, so a query anywhere still reads every point
        it may take; a region where the queries fall only keeps the edge cells light.
        """
        compiled = numba_enabled() and x.dtype == y.dtype == np.float32
        if compiled:
            from gadet.geometry import _augment_kernels  # imports numba
        if region is not None:
            found = True
            x_lo, y_lo, x_hi, y_hi = (float(v) for v in region)
        elif compiled:
            found, *bounds = _augment_kernels.finite_bounds(x, y)
            x_lo, y_lo, x_hi, y_hi = (float(v) for v in bounds)
        else:
            finite = np.isfinite(x) & np.isfinite(y)
            found = finite.any()
            if found:
                x_lo, y_lo = float(x[finite].min()), float(y[finite].min())
                x_hi, y_hi = float(x[finite].max()), float(y[finite].max())
        if not found:
            x0 = y0 = 0.0
            extent = 1.0
        else:
            x0, y0 = x_lo, y_lo
            extent = max(x_hi - x0, y_hi - y0, 1.0)
        cell_m = _INDEX_CELL_M
        while (int(extent / cell_m) + 1) ** 2 > _INDEX_MAX_CELLS:
            cell_m *= 2.0
        # a power of two: the compiled key multiplies by its exact inverse (index_order)
        assert math.frexp(cell_m)[0] == 0.5, cell_m
        n_a = n_b = int(extent / cell_m) + 1
        if compiled:
            order = np.empty(len(x), np.int64)
            starts = np.empty(n_a * n_b + 1, np.int64)
            _augment_kernels.index_order(
                x, y, np.float32(x0), np.float32(y0), np.float32(cell_m), n_a, n_b, order, starts
            )
            return _PointIndex(order, starts, x0, y0, cell_m, n_a, n_b)
        with np.errstate(invalid="ignore"):
            a = np.clip(np.floor((x - x0) / cell_m), 0, n_a - 1)
            b = np.clip(np.floor((y - y0) / cell_m), 0, n_b - 1)
        # NaN coordinates (never near anything) go to cell 0, where the exact test drops them
        key = np.nan_to_num(a * n_b + b, nan=0.0).astype(np.uint16)
        order = np.argsort(key, kind="stable")
        starts = np.zeros(n_a * n_b + 1, np.int64)
        np.cumsum(np.bincount(key, minlength=n_a * n_b), out=starts[1:])
        return _PointIndex(order, starts, x0, y0, cell_m, n_a, n_b)

    def cell_spans(
        self, cx: float, cy: float, rx: float, ry: float
    ) -> tuple[int, int, int, int]:
        """``(a0, a1, b0, b1)``: the index cells (inclusive) that a query of the rectangle
        ``|x - cx| <= rx, |y - cy| <= ry`` reads."""
        a0, a1 = self._span(cx - rx, cx + rx, self.x0, self.n_a)
        b0, b1 = self._span(cy - ry, cy + ry, self.y0, self.n_b)
        return a0, a1, b0, b1

    def candidates(self, cx: float, cy: float, r: float) -> np.ndarray:
        """Indices (a superset) of the points within the square ``|x - cx|, |y - cy| <= r``."""
        a0, a1, b0, b1 = self.cell_spans(cx, cy, r, r)
        rows = [self.order[self.starts[a * self.n_b + b0] : self.starts[a * self.n_b + b1 + 1]]
                for a in range(a0, a1 + 1)]
        return rows[0] if len(rows) == 1 else np.concatenate(rows)

    def _span(self, lo: float, hi: float, origin: float, n: int) -> tuple[int, int]:
        # Python floats are IEEE doubles, so this is np.floor / np.clip on float64 (the same
        # cells) at a tenth of the cost of numpy's scalar calls.
        a0 = min(max(math.floor((lo - _SPAN_MARGIN_M - origin) / self.cell_m), 0), n - 1)
        a1 = min(max(math.floor((hi + _SPAN_MARGIN_M - origin) / self.cell_m), 0), n - 1)
        return a0, a1


def _query_region(ground) -> tuple[float, float, float, float] | None:
    """Where GT sampling's point queries fall on ``ground``, or None for anywhere: on a
    :class:`~gadet.geometry.ground.GroundSurface`, a box's footprint samples (its edges
    included) must all lie in the surface's grid, so every query (the box, or its footprint grown
    by ``FOOTPRINT_MARGIN_M``) lies within the grid grown by that margin; 1 m is taken."""
    if not isinstance(ground, GroundSurface):
        return None
    g = ground.grid
    return g.x_min_m - 1.0, g.y_min_m - 1.0, g.x_max_m + 1.0, g.y_max_m + 1.0


class _Scene:
    """The scene's point tests of :func:`sample_ground_truth`, prepared at the first use.

    ``near_xyz(box, ground=...)`` is ``pts[_near_mask(x, y, box)]`` over the scene's ground (or
    non-ground) points as float32 ``(n, 3)``, and ``near_index(box)`` the indices of all scene
    points in the box's square in the points' own dtype; only the order of the rows differs from
    a pass over the whole frame, and no caller depends on it.
    """

    def __init__(self, points: np.ndarray, ground, tolerance_m: float) -> None:
        self._points = points
        self._ground = ground
        self._tolerance_m = tolerance_m
        self._labels = None
        self._ready = False

    @property
    def ready(self) -> bool:
        """Whether the labels and the point index are built."""
        return self._ready

    def prepare(self) -> None:
        """Build the labels and the point index (done at the first query otherwise)."""
        if not self._ready:
            self._prepare()

    def compiled_arrays(self) -> tuple:
        """The scene's arguments of :func:`_augment_kernels.place_chunk`: ``(order, starts,
        x0, y0, cell_m, n_a, n_b, span_margin, xyz, is_ground, labeller, z_buf)``; empty ones
        of the same types before :meth:`prepare` (the kernel reads none of them then)."""
        if not self._ready:
            return _NO_SCENE
        ix = self.index
        return (ix.order, ix.starts, float(ix.x0), float(ix.y0), float(ix.cell_m), ix.n_a,
                ix.n_b, _SPAN_MARGIN_M, self.xyz, self.kernel_labels, self.labeller,
                self._z_buffer)

    def _prepare(self) -> None:
        p = self._points
        ground = self._ground
        labeller = (ground._compiled_labeller(self._tolerance_m)
                    if numba_enabled() and type(ground) is GroundSurface else None)
        if labeller is None:
            self.kernel_labels, self.labeller = self.labels(), _NO_LABELLER
        else:
            # the compiled queries label the points they take (the same test): no whole-frame
            # pass of is_ground, only the few thousand points under the boxes tested
            self.kernel_labels, self.labeller = np.zeros(0, bool), labeller
        if p.dtype == np.float32:
            self.xyz = p  # read in place: the queries and the index take columns 0 to 2
        else:
            self.xyz = np.ascontiguousarray(p[:, :3], dtype=np.float32)
        self.x32, self.y32 = self.xyz[:, 0], self.xyz[:, 1]
        self.index = _PointIndex.build(self.x32, self.y32, _query_region(self._ground))
        self._z_buffer = np.empty(len(p), np.float32)  # the compiled queries' output
        self._ready = True

    def labels(self) -> np.ndarray:
        """(N,) bool: ``ground.is_ground`` of every scene point (made at the first call)."""
        if self._labels is None:
            self._labels = np.asarray(
                self._ground.is_ground(self._points, tolerance_m=self._tolerance_m), bool)
        return self._labels

    def _square(self, box: np.ndarray) -> np.ndarray:
        if not self._ready:
            self._prepare()
        return self.index.candidates(float(box[0]), float(box[1]), _square_radius(box))

    def near_xyz(self, box: np.ndarray, *, ground: bool) -> np.ndarray:
        """(n, 3) float32: the ground (or non-ground) points within the box's BEV square."""
        idx = self._square(box)
        idx = idx[self.labels()[idx] == ground]
        idx = idx[_near_mask(self.x32[idx], self.y32[idx], box)]
        return self.xyz[idx, :3]

    def z_inside(self, box: np.ndarray, *, ground: bool, first_only: bool = False) -> np.ndarray:
        """z (float32) of the ground (or non-ground) points inside ``box``; with ``first_only``
        at most one (an occupancy test). The compiled query where numba is installed, else
        ``near_xyz`` + ``points_in_boxes``; the same points either way. With numba the
        placement loop calls the same kernel itself (``place_chunk``): this compiled branch is
        its one-query form, which tests/geometry/test_augment_kernels.py compares with the
        numpy code."""
        if not numba_enabled():
            near = self.near_xyz(box, ground=ground)
            if not len(near):
                return near[:, 2]
            z = near[points_in_boxes(near, box[None])[:, 0], 2]
            return z[:1] if first_only else z
        from gadet.geometry import _augment_kernels  # imports numba

        cells, square = self._kernel_query(box)
        out = self._z_buffer
        n = _augment_kernels.box_points(
            *cells, self.xyz, self.kernel_labels, self.labeller, ground, *square, first_only, out
        )
        return out[:n].copy()

    def _kernel_query(self, box: np.ndarray) -> tuple[tuple, tuple]:
        """The compiled queries' arguments for ``box``: the index cells they read
        ``(order, starts, n_b, a0, a1, b0, b1)`` and the box ``(cx, cy, r, box, cos, sin)``
        (float32 square prefilter, float64 box, ``np.cos`` and ``np.sin`` of its yaw)."""
        if not self._ready:
            self._prepare()
        ix = self.index
        r = _square_radius(box)
        b = np.asarray(box, np.float64)
        cos, sin = float(np.cos(b[6])), float(np.sin(b[6]))
        # the cells under the box's axis-aligned extent: every point inside lies there
        rx = 0.5 * (b[3] * abs(cos) + b[4] * abs(sin))
        ry = 0.5 * (b[3] * abs(sin) + b[4] * abs(cos))
        cells = (ix.order, ix.starts, ix.n_b, *ix.cell_spans(float(b[0]), float(b[1]), rx, ry))
        square = (np.float32(b[0]), np.float32(b[1]), np.float32(r), b, cos, sin)
        return cells, square

    def mark_inside(self, box: np.ndarray, mark: np.ndarray) -> None:
        """``mark[k] = True`` for the scene's points inside ``box``: ``near_index`` and
        ``points_in_boxes``, or their compiled twin for float32 points (the same points). With
        numba, ``sample_ground_truth_parts`` marks float32 scenes inside ``place_chunk`` as it
        places each box; this compiled branch is the kernel's one-box form (tested against
        the numpy code)."""
        p = self._points
        if not (numba_enabled() and p.dtype == np.float32):
            idx = self.near_index(box)
            if len(idx):
                mark[idx[points_in_boxes(p[idx, :3], box[None])[:, 0]]] = True
            return
        from gadet.geometry import _augment_kernels  # imports numba

        cells, square = self._kernel_query(box)
        _augment_kernels.mark_box_points(*cells, self.xyz, *square, mark)

    def near_index(self, box: np.ndarray) -> np.ndarray:
        """Indices of the scene's points within the box's BEV square (their own dtype's test)."""
        idx = self._square(box)
        p = self._points
        return idx[_near_mask(p[idx, 0], p[idx, 1], box)]


#: Pairs whose separating-axis gap (:func:`~gadet.geometry.boxes.separation_bev`) is within this
#: of zero, metres, get the exact IoU in :func:`_overlaps`. Beyond it the sign of the gap decides:
#: rectangles that overlap by 1 mm along every axis share an area of the order of 1e-6 m^2,
#: far above the clipping's rounding (~1e-14 m^2 at these coordinates), so its IoU is positive.
_SEPARATION_MARGIN_M = 1e-3


def _overlaps(cand: np.ndarray, taken: np.ndarray, hx: np.ndarray, hy: np.ndarray) -> bool:
    """``iou_bev(cand[None], taken).max() > 0``, without the exact IoU where a cheaper test is
    sure (``hx, hy``: :func:`half_extents_bev` of ``taken``).

    1. Boxes whose axis-aligned extents do not overlap ``cand``'s have IoU 0: that is the
       candidate test inside ``iou_bev`` itself, in the same float64 operations.
    2. Of the others, a separating-axis gap beyond ``_SEPARATION_MARGIN_M`` decides either
       way; only pairs within it of touching get the polygon clipping, whose fixed cost
       (about 1.4 ms for one pair) is most of a placement test.
    So the answer is the same as the exact IoU's.
    """
    if not len(taken):
        return False
    chx, chy = half_extents_bev(cand[None])
    near = np.abs(cand[0] - taken[:, 0]) < chx + hx
    near &= np.abs(cand[1] - taken[:, 1]) < chy + hy
    if not near.any():
        return False
    near_boxes = taken[near]
    gap = separation_bev(cand, near_boxes)
    if (gap < -_SEPARATION_MARGIN_M).any():
        return True
    unsure = gap <= _SEPARATION_MARGIN_M
    return bool(unsure.any()) and bool(iou_bev(cand[None], near_boxes[unsure]).max() > 0.0)


def _test_try(
    scene: _Scene, cand: np.ndarray, z0: float, taken: _Taken, *, max_range_m: float,
) -> tuple[str | None, float]:
    """Why one try fails (``"ground"``, ``"overlap"`` or ``"occupied"``, module docstring steps
    2 to 4), or ``None`` and the bottom height where it fits. ``cand`` (7,) has no z yet and is
    only read."""
    if not np.isfinite(z0):
        return "ground", float("nan")
    if taken.overlaps(cand):
        return "overlap", float("nan")
    bottom = _bottom_height(scene, cand, float(z0), max_range_m=max_range_m)
    if not np.isfinite(bottom):
        return "ground", float("nan")
    if len(scene.z_inside(_standing(cand, bottom), ground=False, first_only=True)):
        return "occupied", float("nan")
    return None, bottom


def _place_object(
    scene: _Scene, cands: np.ndarray, z0: np.ndarray, taken: _Taken, rejected: dict, *,
    max_range_m: float,
) -> tuple[int, float, int]:
    """The first of one object's tries ``cands`` (T, 7), with footprint heights ``z0`` (T,),
    that fits (:func:`_test_try`): ``(t, bottom, tries tested)``, ``t = -1`` when none does;
    ``rejected`` counts the reasons of the others."""
    for t in range(len(cands)):
        reason, bottom = _test_try(scene, cands[t], z0[t], taken, max_range_m=max_range_m)
        if reason is None:
            return t, bottom, t + 1
        rejected[reason] += 1
    return -1, float("nan"), len(cands)


@dataclass(frozen=True)
class _DatabaseIndex:
    """The database's point counts ``sizes`` (D,) and each class's entries, in order."""

    sizes: np.ndarray
    by_class: dict

    @staticmethod
    def of(points: Sequence[np.ndarray], names: Sequence[str]) -> _DatabaseIndex:
        sizes = np.fromiter((len(x) for x in points), np.int64, len(points))
        by_class: dict[str, list[int]] = {}
        for i, n in enumerate(names):
            by_class.setdefault(n, []).append(i)
        return _DatabaseIndex(sizes, {n: np.array(v, np.int64) for n, v in by_class.items()})

    def pool(self, cls: str, min_points: int) -> np.ndarray:
        """(P,) int64: the entries of class ``cls`` with at least ``min_points`` points."""
        idx = self.by_class.get(cls, np.zeros(0, np.int64))
        return idx[self.sizes[idx] >= min_points]


#: The last databases' indexes, by the identity of their names and points tuples (held here,
#: so that an id is not reused while cached).
_DATABASE_INDEXES: dict[int, tuple[tuple, tuple, _DatabaseIndex]] = {}


def _database_index(points: Sequence[np.ndarray], names: tuple[str, ...]) -> _DatabaseIndex:
    """:meth:`_DatabaseIndex.of`, made once per database given as tuples (``GtDatabase``'s
    fields): a pass over every entry per frame costs milliseconds for a full KITTI database
    (about 20k objects). Lists, which may change between calls, are indexed every call."""
    if not (isinstance(points, tuple) and isinstance(names, tuple)):
        return _DatabaseIndex.of(points, names)
    hit = _DATABASE_INDEXES.get(id(names))
    if hit is not None and hit[0] is names and hit[1] is points:
        return hit[2]
    index = _DatabaseIndex.of(points, names)
    if len(_DATABASE_INDEXES) >= 4:
        _DATABASE_INDEXES.pop(next(iter(_DATABASE_INDEXES)))
    _DATABASE_INDEXES[id(names)] = (names, points, index)
    return index


class _Taken:
    """The boxes a candidate may not overlap (the scene's, then each placed one), with what the
    overlap test reads of them, in arrays of a fixed capacity filled in place.

    ``cos``, ``sin``: NumPy's of the yaws; ``hx``, ``hy``: :func:`half_extents_bev`.
    """

    def __init__(self, boxes: np.ndarray, capacity: int) -> None:
        n = len(boxes)
        cap = n + max(int(capacity), 0)
        self.boxes = np.zeros((cap, 7))
        self.cos, self.sin = np.zeros(cap), np.zeros(cap)
        self.hx, self.hy = np.zeros(cap), np.zeros(cap)
        self.n = 0
        self._put(np.asarray(boxes, np.float64).reshape(-1, 7))

    def _put(self, rows: np.ndarray) -> None:
        at, n = self.n, len(rows)
        self.boxes[at : at + n] = rows
        self.cos[at : at + n], self.sin[at : at + n] = np.cos(rows[:, 6]), np.sin(rows[:, 6])
        self.hx[at : at + n], self.hy[at : at + n] = half_extents_bev(rows)
        self.n = at + n

    def add(self, box: np.ndarray) -> None:
        """Append one placed box (7,)."""
        self._put(box[None])

    def overlaps(self, cand: np.ndarray) -> bool:
        """:func:`_overlaps` of ``cand`` (7,) with every box so far."""
        n = self.n
        return _overlaps(cand, self.boxes[:n], self.hx[:n], self.hy[:n])


def _place_chunk_compiled(
    scene: _Scene, cands: np.ndarray, z0: np.ndarray | None, need: int, taken: _Taken,
    rejected: dict, *, max_range_m: float, foot: _FootprintArgs | None = None,
    remove: np.ndarray | None = None,
) -> tuple[int, int, np.ndarray, np.ndarray]:
    """The placement loop of one chunk of objects (:func:`_place_object` per object until
    ``need`` are placed) in one compiled call, :func:`_augment_kernels.place_chunk`; the same
    tests in the same order, so the same placements.

    The kernel hands two things back to Python: the first point test (the scene's labels and
    index are then built, as lazily as before) and a pair of boxes within 1 mm of touching
    (:func:`_overlaps` decides it with the exact IoU). Placed boxes are added to ``taken``.
    ``z0`` None: the kernel runs each try's footprint test (``foot``) when it reaches it.
    ``remove`` (N,) bool: the scene points inside each placed box are marked there (float32
    scenes, as :meth:`_Scene.mark_inside`).

    Returns
    -------
    used : int
        Objects of the chunk visited.
    n_tries : int
    fit_t, fit_bottom : ndarray of shape (C,)
        The try each object placed (-1 for none) and its box bottom.
    """
    from gadet.geometry import _augment_kernels as kernels  # imports numba

    if foot is None:
        cos, sin = np.cos(cands[:, :, 6:7])[..., 0], np.sin(cands[:, :, 6:7])[..., 0]
        footprint = (z0, True, *_NO_FOOTPRINT)
    else:
        cos, sin = foot.cos, foot.sin
        footprint = (np.empty(cands.shape[:2]), False, foot.u, foot.v, foot.starts, foot.surface)
    fit_t = np.full(len(cands), -1, np.int64)
    fit_bottom = np.full(len(cands), np.nan)
    counts = np.zeros(4, np.int64)
    column, box = np.empty(7), np.empty(7)
    k = t = placed = 0
    clear = False
    while True:
        ready = scene.ready
        status, k, t, placed, taken.n = kernels.place_chunk(
            cands, *footprint, cos, sin, k, t, clear, need, placed, taken.boxes, taken.cos,
            taken.sin,
            taken.hx, taken.hy, taken.n, ready, *scene.compiled_arrays(), float(max_range_m),
            _SEPARATION_MARGIN_M, column, box, fit_t, fit_bottom, counts,
            _NO_MARK if remove is None else remove,
        )
        if status == kernels.PLACE_DONE:
            break
        if status == kernels.PLACE_NEED_SCENE:
            scene.prepare()
            clear = True  # (k, t) passed the overlap test
        elif taken.overlaps(cands[k, t]):  # PLACE_UNSURE: the exact IoU decides
            counts[1] += 1
            counts[3] += 1
            t, clear = t + 1, False
        else:
            clear = True
    for key, c in zip(("ground", "overlap", "occupied"), counts[:3], strict=True):
        rejected[key] += int(c)
    return k, int(counts[3]), fit_t, fit_bottom


def _standing(cand: np.ndarray, bottom: float) -> np.ndarray:
    """A copy of the box ``cand`` (7,) with its bottom at ``bottom``."""
    box = cand.copy()
    box[2] = bottom + cand[5] / 2
    return box


@dataclass(frozen=True)
class PastedScene:
    """The points of a scene after GT sampling, not yet in one array.

    ``assemble()`` is the frame: the rows of ``scene`` not ``removed``, in order, then ``added``.
    :func:`flip_rotate_scale` takes it as it is and writes the transformed frame in its own pass,
    which saves the frame-sized copy of assembling it first (0.45 ms of a KITTI sweep).

    Attributes
    ----------
    scene : ndarray of shape (N, C)
        The scene's points, the caller's array (not copied, never written).
    removed : ndarray of shape (N,), bool, or None
        The scene points that pasted objects replace; None for none.
    added : ndarray of shape (K, C), float32
        The pasted objects' points in the scene, one object after another.
    """

    scene: np.ndarray
    removed: np.ndarray | None
    added: np.ndarray

    def __len__(self) -> int:
        n_removed = 0 if self.removed is None else int(self.removed.sum())
        return len(self.scene) - n_removed + len(self.added)

    def assemble(self, *, copy: bool = True) -> np.ndarray:
        """(N - removed + K, C) float32: the frame. With nothing pasted and ``copy=False``,
        float32 ``scene`` itself."""
        p = self.scene
        if self.removed is None and not len(self.added):
            return p.astype(np.float32, copy=copy)
        keep = np.ones(len(p), bool) if self.removed is None else ~self.removed
        n_kept = int(np.count_nonzero(keep))
        out = np.empty((n_kept + len(self.added), p.shape[1]), np.float32)
        if numba_enabled() and p.dtype == np.float32 and p.shape[1] == 4 and len(p):
            from gadet.geometry import _augment_kernels  # imports numba

            _augment_kernels.copy_unmarked(p, ~keep, out)
        elif p.dtype == np.float32:
            # take with mode="clip" (the indices are in range) writes into ``out`` directly;
            # compress or take with out= and the default mode="raise" go through a buffer,
            # 2.4x slower (0.9 against 0.38 ms for a 120k-point sweep)
            np.take(p, np.flatnonzero(keep), axis=0, out=out[:n_kept], mode="clip")
        else:
            out[:n_kept] = np.compress(keep, p, axis=0)
        out[n_kept:] = self.added
        return out


def _objects_in_scene(
    objects: list[np.ndarray], boxes: list[np.ndarray], n_columns: int
) -> np.ndarray:
    """(K, n_columns) float32: each object's box-frame points :func:`_to_scene` in its box, one
    after another (:func:`_augment_kernels.to_scene_rows` for 4 columns where numba is
    installed, the same values)."""
    out = np.empty((sum(len(x) for x in objects), n_columns), np.float32)
    compiled = numba_enabled() and n_columns == 4
    if compiled:
        from gadet.geometry import _augment_kernels  # imports numba
    at = 0
    for obj, box in zip(objects, boxes, strict=True):
        rows = np.ascontiguousarray(obj, np.float32)
        dst = out[at : at + len(rows)]
        if compiled and rows.shape[1] == 4:
            _augment_kernels.to_scene_rows(rows, float(box[0]), float(box[1]), float(box[2]),
                                           float(np.cos(box[6])), float(np.sin(box[6])), dst)
        else:
            _to_scene(rows, box, out=dst)
        at += len(rows)
    return out


def _rotate_boxes(box: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(T, 7): ``box`` (7,) turned about the sensor's z axis by each angle."""
    out = np.repeat(box[None].astype(np.float64), len(angles), axis=0)
    c, s = np.cos(angles), np.sin(angles)
    out[:, 0] = c * box[0] - s * box[1]
    out[:, 1] = s * box[0] + c * box[1]
    out[:, 6] = wrap_angle(box[6] + angles)
    return out


def _to_scene(
    points_box: np.ndarray, box: np.ndarray, out: np.ndarray | None = None
) -> np.ndarray:
    """Box-frame points (n, 4) -> lidar frame of ``box`` (rotate by yaw, then translate), into
    ``out`` (n, 4) float32 when given (e.g. rows of the frame being assembled)."""
    if out is None:
        out = np.array(points_box, dtype=np.float32, copy=True)
    else:
        out[:] = points_box
    c, s = np.cos(box[6]), np.sin(box[6])
    x, y = points_box[:, 0].astype(np.float64), points_box[:, 1].astype(np.float64)
    out[:, 0] = box[0] + c * x - s * y
    out[:, 1] = box[1] + s * x + c * y
    out[:, 2] = box[2] + points_box[:, 2]
    return out


def sample_ground_truth(
    points: np.ndarray,
    boxes: np.ndarray,
    names: Sequence[str],
    ground,
    database_points: Sequence[np.ndarray],
    database_boxes: np.ndarray,
    database_names: Sequence[str],
    *,
    copy: bool = True,
    **settings,
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...], SampledObjects]:
    """Paste database objects onto free local ground (see the module docstring).

    :func:`sample_ground_truth_parts`, then :meth:`PastedScene.assemble` of its points.

    Parameters
    ----------
    points, boxes, names, ground, database_points, database_boxes, database_names :
        As :func:`sample_ground_truth_parts`.
    copy : bool
        When nothing is pasted, return a copy of the points (default) or, when False and they
        are float32 already, the input array itself: for a caller that only reads the result.
    **settings
        The keyword arguments of :func:`sample_ground_truth_parts` (``quotas``, ``min_points``
        and ``rng`` are required).

    Returns
    -------
    points : ndarray of shape (N - removed + added, 4), float32
        The scene's points minus the ground inside pasted boxes, then the pasted objects' points.
    boxes : ndarray of shape (M + K, 7), float32
        The scene's boxes, then the pasted ones.
    names : tuple of str, length M + K
    params : SampledObjects
    """
    pasted, out_boxes, out_names, params = sample_ground_truth_parts(
        points, boxes, names, ground, database_points, database_boxes, database_names,
        **settings)
    return pasted.assemble(copy=copy), out_boxes, out_names, params


def sample_ground_truth_parts(
    points: np.ndarray,
    boxes: np.ndarray,
    names: Sequence[str],
    ground,
    database_points: Sequence[np.ndarray],
    database_boxes: np.ndarray,
    database_names: Sequence[str],
    *,
    quotas: Mapping[str, int],
    min_points: int | Mapping[str, int],
    rng: np.random.Generator,
    tries_per_object: int = DEFAULT_TRIES_PER_OBJECT,
    objects_per_slot: int = DEFAULT_OBJECTS_PER_SLOT,
    footprint_step_m: float = DEFAULT_FOOTPRINT_STEP_M,
    max_ground_range_m: float = DEFAULT_MAX_GROUND_RANGE_M,
    ground_tolerance_m: float = DEFAULT_GROUND_TOLERANCE_M,
    azimuth_range_rad: tuple[float, float] = (-np.pi, np.pi),
    bridge_cells: float = 0.0,
) -> tuple[PastedScene, np.ndarray, tuple[str, ...], SampledObjects]:
    """Paste database objects onto free local ground (see the module docstring), the frame's
    points left in parts (:class:`PastedScene`) for a caller that transforms them next.

    Parameters
    ----------
    points : ndarray of shape (N, 4), float32
        The scene, lidar frame.
    boxes : ndarray of shape (M, 7)
        The scene's boxes (DontCare included: nothing is pasted over them either).
    names : sequence of str, length M
    ground : GroundModel
        ``height_at(xy)`` (NaN where unknown) and ``is_ground(points, tolerance_m=...)``, estimated
        on this scene (a :class:`~gadet.geometry.ground.GroundSurface` or a plane).
    database_points : sequence of D ndarrays of shape (n_i, 4)
        Each database object's points in its box frame (translated by -centre, rotated by -yaw).
    database_boxes : ndarray of shape (D, 7)
        The database boxes in their source frames: the range ``hypot(x, y)`` is kept.
    database_names : sequence of str, length D
    quotas : mapping of class name to int
        Target number of objects of each class in the scene (existing ones count).
    min_points : int or mapping of class name to int
        Database objects with fewer points are never drawn.
    rng : numpy.random.Generator
    tries_per_object : int
        New azimuths tried per drawn database object before giving it up.
    objects_per_slot : int
        Database objects drawn per missing object of a class, at most (``>= 1``): a class short
        of ``need`` objects tries at most ``objects_per_slot * need`` of its pool, each at
        ``tries_per_object`` azimuths, so that the work per frame does not grow with the
        database (OpenPCDet draws ``need`` objects and keeps those that fit).
    footprint_step_m, max_ground_range_m, ground_tolerance_m : float
        The free-ground test (module docstring, steps 2 and 3).
    azimuth_range_rad : (float, float)
        Where new azimuths are drawn (e.g. the camera's field of view for KITTI object frames).
    bridge_cells : float
        On a :class:`~gadet.geometry.ground.GroundSurface`: the footprint test (step 2) reads
        the surface grown this many cells into its empty cells (``ground.fill(bridge_cells)``'s
        heights), across the empty rings between a spinning lidar's beams; 0 reads it as it is.
        The point tests (steps 3 to 5) read ``ground`` as given: on a surface of the scene's own
        points they only read cells that hold points, where the two agree. With numba only the
        cells that footprints touch are worked out (:class:`_Bridge`), not the whole grid.

    Returns
    -------
    points : PastedScene
        The scene's points minus the ground inside pasted boxes, then the pasted objects'
        points (``.assemble()``: one array).
    boxes : ndarray of shape (M + K, 7), float32
        The scene's boxes, then the pasted ones.
    names : tuple of str, length M + K
    params : SampledObjects
    """
    p, b = _check_scene(points, boxes)
    names = tuple(names)
    if len(names) != len(b):
        raise ValueError(f"{len(b)} boxes but {len(names)} names")
    db_boxes = np.asarray(database_boxes, np.float64).reshape(-1, 7)
    db_names = tuple(database_names)
    if not (len(database_points) == len(db_boxes) == len(db_names)):
        raise ValueError(
            f"database: {len(database_points)} point sets, {len(db_boxes)} boxes and "
            f"{len(db_names)} names; they must match"
        )
    if int(objects_per_slot) < 1:
        raise ValueError(f"objects_per_slot must be >= 1, got {objects_per_slot}")
    objects_per_slot = int(objects_per_slot)
    lo, hi = azimuth_range_rad
    if not hi > lo:
        raise ValueError(
            f"azimuth_range_rad must be (lo, hi) with hi > lo, got {azimuth_range_rad}"
        )

    scene = _Scene(p, ground, ground_tolerance_m)  # labels and index at the first use
    foot_ground, bridge = _footprint_ground(ground, bridge_cells)
    placed_boxes: list[np.ndarray] = []
    placed_index: list[int] = []
    rotations: list[float] = []
    heights: list[float] = []
    compiled = numba_enabled()
    taken = _Taken(b, sum(max(int(v), 0) for v in quotas.values()))
    # the compiled loop marks the points each placed box replaces (float32 scenes)
    remove = np.zeros(len(p), bool) if compiled and p.dtype == np.float32 else None
    n_tries = 0
    rejected = {"ground": 0, "overlap": 0, "occupied": 0}
    db_index = _database_index(database_points, db_names)

    for cls in sorted(quotas):
        need = int(quotas[cls]) - sum(n == cls for n in names)
        floor_pts = min_points.get(cls, 0) if isinstance(min_points, Mapping) else int(min_points)
        pool = db_index.pool(cls, floor_pts)
        if need <= 0 or len(pool) == 0:
            continue
        placed_cls = 0
        order = rng.permutation(pool)
        # at most objects_per_slot objects per slot of the quota: without a bound a frame with
        # little free ground tried the whole pool (16k cars of a full KITTI database)
        limit = min(len(order), objects_per_slot * need)
        pos = 0  # objects of ``order`` visited so far
        while pos < limit and placed_cls < need:
            # The objects are tested a chunk at a time: their azimuths are drawn together (the
            # same numbers as one draw per object) and their footprints read in one look-up.
            chunk = order[pos : min(limit, pos + max(_MIN_CHUNK, 2 * (need - placed_cls)))]
            before = rng.bit_generator.state
            # every try's azimuth is drawn up front, so the draws do not depend on the scene
            azimuths = rng.uniform(lo, hi, (len(chunk), tries_per_object))
            srcs = db_boxes[chunk]
            angles = wrap_angle(azimuths - np.arctan2(srcs[:, 1:2], srcs[:, 0:1]))
            all_cands = _rotate_boxes_many(srcs, angles)
            foot = _FootprintArgs.of(foot_ground, all_cands, footprint_step_m, bridge) if (
                compiled) else None
            # with the compiled footprint test, each try's is made when the loop reaches it
            all_z0 = None if foot is not None else _local_ground_many(
                foot_ground, all_cands, step_m=footprint_step_m, max_range_m=max_ground_range_m,
                bridge=bridge,
            )
            if compiled:
                used, tested, fit_t, fit_bottom = _place_chunk_compiled(
                    scene, all_cands, all_z0, need - placed_cls, taken, rejected,
                    max_range_m=max_ground_range_m, foot=foot, remove=remove)
                n_tries += tested
                fits = [(k, int(fit_t[k]), float(fit_bottom[k]))
                        for k in np.flatnonzero(fit_t[:used] >= 0)]
            else:
                used, fits = 0, []
                for k in range(len(chunk)):
                    if placed_cls + len(fits) >= need:
                        break
                    used += 1
                    t, bottom, tested = _place_object(
                        scene, all_cands[k], all_z0[k], taken, rejected,
                        max_range_m=max_ground_range_m)
                    n_tries += tested
                    if t >= 0:
                        fits.append((k, t, bottom))
                        taken.add(_standing(all_cands[k, t], bottom))
            for k, t, bottom in fits:
                placed_boxes.append(_standing(all_cands[k, t], bottom))
                placed_index.append(int(chunk[k]))
                rotations.append(float(angles[k, t]))
                heights.append(bottom)
            placed_cls += len(fits)
            pos += used
            if used < len(chunk):
                # the quota filled inside the chunk: draw again only what was used, so that the
                # rng leaves here exactly as after one draw per visited object
                rng.bit_generator.state = before
                rng.uniform(lo, hi, (used, tries_per_object))

    k = len(placed_boxes)
    new_boxes = np.array(placed_boxes, np.float32).reshape(k, 7)
    if k:
        if remove is None:
            remove = np.zeros(len(p), bool)
            for box in np.asarray(placed_boxes):
                scene.mark_inside(box, remove)
        objects = [np.asarray(database_points[i], np.float32) for i in placed_index]
        pasted = PastedScene(p, remove, _objects_in_scene(objects, placed_boxes, p.shape[1]))
        n_removed, n_added = int(remove.sum()), len(pasted.added)
    else:
        pasted = PastedScene(p, None, np.zeros((0, p.shape[1]), np.float32))
        n_removed = n_added = 0
    out_boxes = np.vstack([b.astype(np.float32), new_boxes])
    out_names = names + tuple(db_names[i] for i in placed_index)
    params = SampledObjects(
        database_index=np.array(placed_index, np.int64),
        boxes=new_boxes,
        names=tuple(db_names[i] for i in placed_index),
        rotation_rad=np.array(rotations, np.float64),
        ground_height_m=np.array(heights, np.float64),
        n_points_added=n_added,
        n_points_removed=n_removed,
        n_tries=n_tries,
        n_rejected=rejected,
    )
    return pasted, out_boxes, out_names, params


def random_flip(
    points: np.ndarray, boxes: np.ndarray, *, rng: np.random.Generator, p: float = 0.5
) -> tuple[np.ndarray, np.ndarray, FlipParams]:
    """Mirror the scene across the x-z plane (``y -> -y``, ``yaw -> -yaw``) with probability p.

    Returns new arrays (copies even when nothing is flipped) and :class:`FlipParams`.
    """
    pts, bxs = _check_scene(points, boxes)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"random_flip: p must be in [0, 1], got {p}")
    flipped = bool(rng.random() < p)
    if flipped:
        pts, bxs = flip_y(pts, bxs)
    else:
        pts, bxs = pts.copy(), bxs.copy()
    return pts, bxs, FlipParams(flipped)


def random_rotation(
    points: np.ndarray, boxes: np.ndarray, *, rng: np.random.Generator, max_angle_rad: float
) -> tuple[np.ndarray, np.ndarray, RotationParams]:
    """Turn the scene about the sensor's z axis by an angle uniform in [-max, max] radians."""
    pts, bxs = _check_scene(points, boxes)
    if not max_angle_rad >= 0:
        raise ValueError(f"random_rotation: max_angle_rad must be >= 0, got {max_angle_rad}")
    angle = float(rng.uniform(-max_angle_rad, max_angle_rad))
    pts, bxs = rotate_z(pts, bxs, angle)
    return pts, bxs, RotationParams(angle)


def random_scale(
    points: np.ndarray,
    boxes: np.ndarray,
    *,
    rng: np.random.Generator,
    min_factor: float,
    max_factor: float,
) -> tuple[np.ndarray, np.ndarray, ScaleParams]:
    """Scale the scene about the sensor origin by a factor uniform in [min, max]."""
    pts, bxs = _check_scene(points, boxes)
    if not 0 < min_factor <= max_factor:
        raise ValueError(
            f"random_scale: need 0 < min_factor <= max_factor, got {min_factor}, {max_factor}"
        )
    factor = float(rng.uniform(min_factor, max_factor))
    pts, bxs = scale(pts, bxs, factor)
    return pts, bxs, ScaleParams(factor)


@dataclass(frozen=True)
class GlobalParams:
    """What :func:`flip_rotate_scale` drew: the flip, then the rotation, then the scale."""

    flip: FlipParams
    rotation: RotationParams
    scale: ScaleParams


def flip_rotate_scale(
    points: np.ndarray,
    boxes: np.ndarray,
    *,
    rng: np.random.Generator,
    flip_p: float,
    max_angle_rad: float,
    min_factor: float,
    max_factor: float,
    region: BevGrid | None = None,
) -> tuple[np.ndarray, np.ndarray, GlobalParams]:
    """:func:`random_flip`, then :func:`random_rotation`, then :func:`random_scale`, in one pass.

    The same draws from ``rng`` in the same order, and the same arrays bit for bit, as the three
    calls in a row: each point's x and y are flipped and turned in float64, rounded to the
    points' dtype, then scaled in it, as the three steps do. Only the points are written once,
    instead of three copies of the frame (by one compiled loop for float32 points where numba is
    installed, the same operations).

    Parameters
    ----------
    points : ndarray of shape (N, >=3), or PastedScene
        A :class:`PastedScene` is transformed as its ``assemble()`` (the same rows), without
        the copy: with ``region`` the compiled pass reads its parts.
    boxes : ndarray of shape (M, 7)
    rng : numpy.random.Generator
    flip_p : float
        Probability of the mirror ``y -> -y``.
    max_angle_rad : float
        The rotation is uniform in ``[-max_angle_rad, max_angle_rad]``, CCW about +z.
    min_factor, max_factor : float
        The scale is uniform in ``[min_factor, max_factor]``, about the sensor origin.
    region : BevGrid, optional
        Keep only the transformed points that ``region.contains``, in the same pass: the
        encoder's crop, fused (``FrameEncoder.crop_points`` of the result, the same rows in the
        same order; the boxes are not cropped). It saves the crop's second pass over the frame:
        0.23 ms per KITTI sweep in the training stream (augmentation and encoding 15.91 ->
        15.68 ms, interleaved, one core), where the freed frame-sized buffers are reused.

    Returns
    -------
    points : ndarray of shape (N, >=3), or (N', >=3) with ``region``
        A new array, the input's dtype (float64 for integer input).
    boxes : ndarray of shape (M, 7)
    params : GlobalParams
    """
    pasted = points if isinstance(points, PastedScene) else None
    if pasted is not None and not (
        numba_enabled() and region is not None and pasted.scene.dtype == np.float32
        and pasted.scene.ndim == 2 and pasted.scene.shape[1] == 4 and len(pasted.scene)
    ):
        points, pasted = pasted.assemble(copy=False), None  # the numpy code takes the frame
    pts, bxs = _check_scene(points if pasted is None else pasted.scene, boxes)
    if not 0.0 <= flip_p <= 1.0:
        raise ValueError(f"random_flip: p must be in [0, 1], got {flip_p}")
    flipped = bool(rng.random() < flip_p)
    if not max_angle_rad >= 0:
        raise ValueError(f"random_rotation: max_angle_rad must be >= 0, got {max_angle_rad}")
    angle = float(rng.uniform(-max_angle_rad, max_angle_rad))
    if not 0 < min_factor <= max_factor:
        raise ValueError(
            f"random_scale: need 0 < min_factor <= max_factor, got {min_factor}, {max_factor}"
        )
    factor = float(rng.uniform(min_factor, max_factor))

    # the boxes (a few rows) go through the three transforms themselves
    no_points = np.zeros((0, 3), np.float32)
    if flipped:
        _, bxs = flip_y(no_points, bxs)
    _, bxs = rotate_z(no_points, bxs, angle)
    _, bxs = scale(no_points, bxs, factor)

    if not np.issubdtype(pts.dtype, np.floating):
        pts = pts.astype(np.float64)
    # a pasted scene's objects are written after its kept rows (the compiled crop below)
    extra = 0 if pasted is None else len(pasted.added)
    out = np.empty((len(pts) + extra, pts.shape[1]), dtype=pts.dtype)
    c, s = np.cos(angle), np.sin(angle)
    drawn = GlobalParams(FlipParams(flipped), RotationParams(angle), ScaleParams(factor))
    if numba_enabled() and pts.dtype == np.float32 and len(pts):
        if region is None:
            _compiled_flip_rotate_scale()(pts, flipped, float(c), float(s), np.float32(factor),
                                          out)
            return out, bxs, drawn
        if pts.shape[1] == 4:  # x, y, z, intensity: every lidar frame of this project
            bounds = (region.x_min_m, region.x_max_m, region.y_min_m, region.y_max_m,
                      region.z_min_m, region.z_max_m)
            kernel = _compiled_flip_rotate_scale_crop()
            args = (flipped, float(c), float(s), np.float32(factor),
                    *(np.float32(v) for v in bounds))
            # a pasted scene: its kept rows, then the pasted objects' (pasted.assemble()'s rows)
            removed = None if pasted is None else pasted.removed
            n = kernel(pts, _NO_SKIP if removed is None else removed, *args, out)
            if pasted is not None:
                n += kernel(pasted.added, _NO_SKIP, *args, out[n:])
            return out[:n], bxs, drawn
    x = pts[:, 0].astype(np.float64)
    y = pts[:, 1].astype(np.float64)
    if flipped:
        np.negative(y, out=y)
    f = pts.dtype.type(factor)
    x_turned = c * x
    x_turned -= s * y
    y_turned = s * x
    y_turned += c * y
    # rounded to the points' dtype after the turn, then scaled in it, as rotate_z then scale
    np.multiply(x_turned.astype(pts.dtype), f, out=out[:, 0])
    np.multiply(y_turned.astype(pts.dtype), f, out=out[:, 1])
    np.multiply(pts[:, 2], f, out=out[:, 2])
    out[:, 3:] = pts[:, 3:]
    if region is not None:
        out = np.compress(region.contains(out), out, axis=0)
    return out, bxs, drawn


@functools.cache
def _compiled_flip_rotate_scale():
    """The numba loop of :func:`flip_rotate_scale` for float32 points: per point, ``y -> -y``
    when flipped, ``c x - s y`` and ``s x + c y`` in float64 (no fused multiply-add: numba
    compiles without fastmath), rounded to float32, times the float32 factor; z scaled, the
    other columns copied. Compiled once per machine (numba's cache)."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def kernel(p, flipped, c, s, factor, out):
        n, m = p.shape
        for k in range(n):
            x = np.float64(p[k, 0])
            y = np.float64(p[k, 1])
            if flipped:
                y = -y
            out[k, 0] = np.float32(c * x - s * y) * factor
            out[k, 1] = np.float32(s * x + c * y) * factor
            out[k, 2] = p[k, 2] * factor
            for col in range(3, m):
                out[k, col] = p[k, col]

    return kernel


@functools.cache
def _compiled_flip_rotate_scale_crop():
    """:func:`_compiled_flip_rotate_scale`'s point, then ``BevGrid.contains`` of it (float32
    bounds), with the kept rows written one after another into ``out``; returns their count.
    Rows where ``skip`` (N,) is True are left out as well (``skip`` of length 0: none).
    Every row is written and the write position advances only for a kept one, so the loop has
    no branch on the test. For points of 4 columns only, copied by name: with a loop over the
    columns after z (any column count) the pass took 1.81 instead of 1.00 ms per KITTI sweep;
    other widths take the numpy code. Compiled once per machine (numba's cache)."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def kernel(p, skip, flipped, c, s, factor, x0, x1, y0, y1, z0, z1, out):
        w = 0
        has_skip = skip.shape[0] > 0
        for k in range(p.shape[0]):
            x = np.float64(p[k, 0])
            y = np.float64(p[k, 1])
            if flipped:
                y = -y
            a = np.float32(c * x - s * y) * factor
            b = np.float32(s * x + c * y) * factor
            z = p[k, 2] * factor
            out[w, 0] = a
            out[w, 1] = b
            out[w, 2] = z
            out[w, 3] = p[k, 3]
            keep = (a >= x0) & (a < x1) & (b >= y0) & (b < y1) & (z >= z0) & (z < z1)
            if has_skip:  # the same for every row: LLVM takes the test out of the loop
                keep &= not skip[k]
            w += keep
        return w

    return kernel
