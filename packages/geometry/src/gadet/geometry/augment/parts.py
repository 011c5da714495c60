"""Object-part augmentation: drop or thin the points of one part of each labelled object.

A real object at range often shows only part of itself: a car behind another, dark paint or glass
that returns nothing, a far car's few rings. The shape-aware augmentation of SE-SSD (Zheng et
al., CVPR 2021, section 3.3) imitates that on the training frame's own objects: each box is cut
into six parts, the pyramids from its centre to its six faces, and one part may lose its points
(dropout) and one may keep only a share of them (sparsify). Its third operation, swapping parts
between objects, is not done here.

A point's part is the face it lies nearest to, relative to the box's half extents: the largest of
``|x| / (l / 2)``, ``|y| / (w / 2)`` and ``|z - z_c| / (h / 2)`` in the box frame, with its sign
(:data:`PART_NAMES`). Ties go to the first axis (x, then y, then z).

Every box draws the same six numbers from ``rng`` whether or not it changes, in box order (the
last seeds the thinned points' own draws), so that one box's draws do not depend on another's
points. A change that would leave a box with fewer than ``min_points`` points is not made: the
label stays a valid target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gadet.geometry.boxes import points_in_boxes

__all__ = ["PART_NAMES", "PartParams", "box_parts", "check_part_settings", "drop_object_parts"]

#: The six parts of a box, by index: the pyramids from its centre to its faces.
PART_NAMES = ("front", "back", "left", "right", "top", "bottom")


@dataclass(frozen=True)
class PartParams:
    """What :func:`drop_object_parts` did to each box, in box order.

    Attributes
    ----------
    dropped : ndarray of shape (M,), int64
        The part dropped (an index of :data:`PART_NAMES`; drawn uniformly, so it may hold no
        point), -1 for none.
    thinned : ndarray of shape (M,), int64
        The part thinned, -1 for none.
    keep : ndarray of shape (M,), float64
        The probability with which each point of the thinned part was kept (1 where none).
    removed : ndarray of shape (M,), int64
        Points removed from each box.
    """

    dropped: np.ndarray
    thinned: np.ndarray
    keep: np.ndarray
    removed: np.ndarray


def box_parts(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """The part of one box each point lies in (see the module docstring).

    Parameters
    ----------
    points : ndarray of shape (N, >=3)
        Lidar-frame points, metres (inside the box or not: the part is defined everywhere).
    box : ndarray of shape (7,)
        ``x, y, z, l, w, h, yaw``, ``z`` the centre.

    Returns
    -------
    ndarray of shape (N,), int64
        Indices into :data:`PART_NAMES`: 0 front (+x in the box frame), 1 back, 2 left (+y),
        3 right, 4 top, 5 bottom.
    """
    b = np.asarray(box, dtype=np.float64)
    q = np.asarray(points, dtype=np.float64)[:, :3] - b[:3]
    c, s = np.cos(b[6]), np.sin(b[6])
    local = np.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1], q[:, 2]], axis=1)
    rel = local / (0.5 * b[3:6])
    axis = np.argmax(np.abs(rel), axis=1)
    negative = rel[np.arange(len(rel)), axis] < 0
    return 2 * axis + negative


def check_part_settings(drop_p: float, sparsify_p: float, keep_range: tuple[float, float], *,
                        owner: str = "drop_object_parts", prefix: str = "") -> None:
    """Refuse what :func:`drop_object_parts` refuses, before any frame is read.

    Raises
    ------
    ValueError
        For ``drop_p`` or ``sparsify_p`` outside [0, 1], or a ``keep_range`` that is not
        ``0 <= low <= high <= 1``; the message starts with ``owner`` and names each parameter
        with ``prefix`` (as the caller spells it).
    """
    for name, p in (("drop_p", drop_p), ("sparsify_p", sparsify_p)):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"{owner}: {prefix}{name} must be in [0, 1], got {p}")
    lo, hi = keep_range
    if not 0.0 <= lo <= hi <= 1.0:
        raise ValueError(f"{owner}: {prefix}keep_range must be 0 <= low <= high <= 1, "
                         f"got {keep_range}")


def drop_object_parts(
    points: np.ndarray,
    boxes: np.ndarray,
    *,
    rng: np.random.Generator,
    drop_p: float,
    sparsify_p: float,
    keep_range: tuple[float, float] = (0.2, 0.8),
    min_points: int = 5,
) -> tuple[np.ndarray, PartParams]:
    """Remove one part's points of some boxes and thin one part of others; inputs unchanged.

    Parameters
    ----------
    points : ndarray of shape (N, C)
        Lidar-frame points, ``x, y, z`` first.
    boxes : ndarray of shape (M, 7)
        The frame's labelled boxes.
    rng : numpy.random.Generator
    drop_p : float
        Probability, per box, that one part (drawn uniformly of the six) loses all its points.
    sparsify_p : float
        Probability, per box, that one part (drawn independently) keeps each of its points with
        a probability drawn uniformly in ``keep_range``.
    keep_range : (float, float)
        ``0 <= low <= high <= 1``.
    min_points : int
        A box never ends with fewer points than this through a change (a change that would is
        skipped; a box that already has fewer is left as it is).

    Returns
    -------
    points : ndarray of shape (N', C)
        The kept rows, in their order.
    params : PartParams

    Raises
    ------
    ValueError
        For a probability outside [0, 1] or a bad ``keep_range``.
    """
    check_part_settings(drop_p, sparsify_p, keep_range)
    lo, hi = keep_range
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    m = len(boxes)
    dropped = np.full(m, -1, dtype=np.int64)
    thinned = np.full(m, -1, dtype=np.int64)
    keep = np.ones(m)
    removed = np.zeros(m, dtype=np.int64)
    keep_row = np.ones(len(points), dtype=bool)
    inside = points_in_boxes(points, boxes) if m and len(points) else np.zeros((len(points), m),
                                                                                  dtype=bool)
    for k in range(m):
        u_drop, part_drop, u_thin, part_thin, share = rng.random(5)
        seed = int(rng.integers(2**63))
        idx = np.flatnonzero(inside[:, k] & keep_row)
        if len(idx) < min_points:
            continue
        part = box_parts(points[idx], boxes[k])
        gone = np.zeros(len(idx), dtype=bool)
        if u_drop < drop_p:
            d = int(part_drop * 6)
            if np.count_nonzero(part != d) >= min_points:
                gone |= part == d
                dropped[k] = d
        if u_thin < sparsify_p:
            t = int(part_thin * 6)
            p_keep = lo + share * (hi - lo)
            fate = np.random.default_rng(seed).random(len(idx))
            thin = (part == t) & (fate >= p_keep) & ~gone
            if len(idx) - np.count_nonzero(gone | thin) >= min_points:
                gone |= thin
                thinned[k], keep[k] = t, p_keep
        keep_row[idx[gone]] = False
        removed[k] = np.count_nonzero(gone)
    return points[keep_row], PartParams(dropped=dropped, thinned=thinned, keep=keep,
                                        removed=removed)
