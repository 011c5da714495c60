"""Torch box operations that live inside the detector's graph (paper, sections 3.2 to 3.4).

Bilinear BEV crops of box footprints (``grid_sample``, no torchvision), the box codes of both
stages, BEV IoU (axis-aligned and rotated) and a greedy BEV NMS written so that ``torch.export``
can trace it.

Shape shorthand:

- ``K``, ``M``: numbers of boxes.
- ``B``: frames; ``C``: feature channels; ``X', Y'``: cells of the feature map along x and y.
- ``S``: the crop size (7 in the paper).

Box formats
-----------
- 7-DoF boxes ``(K, 7)``: ``[x, y, z, l, w, h, yaw]`` in the lidar frame (centre, metres, radians;
  l along the heading, yaw counter-clockwise about +z from +x).
- axis-aligned boxes ``(K, 6)``: ``[x, y, z, dx, dy, dz]``, the centre and the extents along the
  lidar x, y and z axes. This is the RPN's format, as in AVOD: anchors have yaw 0 or pi/2, and a
  7-DoF box is turned into it by rotating it to the nearest multiple of pi/2 ("ortho-snapping").

The second stage regresses yaw as the (cos, sin) of the doubled yaw, which is the same for a
heading and its reverse, so the regression never has to decide front from back. A direction
classifier then picks one of the two headings. The two bins split at ``DIRECTION_OFFSET_RAD``
(pi/4), away from the common headings 0, pi/2 and pi.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

HALF_PI = math.pi / 2
DIRECTION_OFFSET_RAD = math.pi / 4


def wrap_angle_torch(yaw_rad: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to [-pi, pi)."""
    return torch.remainder(yaw_rad + math.pi, 2 * math.pi) - math.pi


def boxes_to_axis_aligned(boxes: torch.Tensor) -> torch.Tensor:
    """Snap 7-DoF boxes to the nearest multiple of pi/2 and give their axis-aligned form.

    Parameters
    ----------
    boxes : Tensor of shape (K, 7)

    Returns
    -------
    Tensor of shape (K, 6)
        ``[x, y, z, dx, dy, dz]``: l along x when the snapped yaw is 0 or pi, else along y.
    """
    quarter_turns = torch.round(boxes[:, 6] / HALF_PI)
    odd = torch.remainder(quarter_turns, 2) > 0.5
    dx = torch.where(odd, boxes[:, 4], boxes[:, 3])
    dy = torch.where(odd, boxes[:, 3], boxes[:, 4])
    return torch.stack([boxes[:, 0], boxes[:, 1], boxes[:, 2], dx, dy, boxes[:, 5]], dim=1)


def axis_aligned_to_boxes(boxes_aa: torch.Tensor) -> torch.Tensor:
    """The 7-DoF form ``[x, y, z, dx, dy, dz, 0]`` of axis-aligned boxes (K, 6) -> (K, 7)."""
    return torch.cat([boxes_aa, boxes_aa.new_zeros(boxes_aa.shape[0], 1)], dim=1)


def iou_axis_aligned_bev(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """BEV IoU of axis-aligned boxes.

    Parameters
    ----------
    a : Tensor of shape (K, 6)
    b : Tensor of shape (M, 6)

    Returns
    -------
    Tensor of shape (K, M)
        In [0, 1]; 0 where a box has no area.
    """
    # per axis on (K, M) arrays from contiguous columns: about half the time of one
    # broadcast (K, M, 2) array, the same floats
    inter = None
    for d in (0, 1):
        a_half, b_half = a[:, 3 + d] / 2, b[:, 3 + d] / 2
        a_lo, a_hi = a[:, d] - a_half, a[:, d] + a_half  # (K,)
        b_lo, b_hi = b[:, d] - b_half, b[:, d] + b_half  # (M,)
        overlap = torch.minimum(a_hi[:, None], b_hi[None, :]) - torch.maximum(
            a_lo[:, None], b_lo[None, :]
        )
        overlap = overlap.clamp_(min=0)
        inter = overlap if inter is None else inter.mul_(overlap)
    area_a = a[:, 3] * a[:, 4]
    area_b = b[:, 3] * b[:, 4]
    union = area_a[:, None] + area_b[None, :] - inter
    return torch.where(union > 0, inter / union.clamp(min=1e-12), torch.zeros_like(inter))


def corners_bev_torch(boxes: torch.Tensor) -> torch.Tensor:
    """BEV corners (K, 4, 2) of 7-DoF boxes, counter-clockwise from front-left."""
    half_l, half_w = boxes[:, 3] / 2, boxes[:, 4] / 2
    local = torch.stack(
        [
            torch.stack([half_l, half_w], -1),
            torch.stack([-half_l, half_w], -1),
            torch.stack([-half_l, -half_w], -1),
            torch.stack([half_l, -half_w], -1),
        ],
        dim=1,
    )  # (K, 4, 2)
    c, s = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
    rot = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], dim=1)  # (K, 2, 2)
    return torch.einsum("kij,kpj->kpi", rot, local) + boxes[:, None, :2]


def _cross(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _intersection_area_pairs(ca: torch.Tensor, cb: torch.Tensor) -> torch.Tensor:
    """BEV intersection areas (P,) of pairs of CCW quadrilaterals ca, cb (P, 4, 2)."""
    p = ca.shape[0]
    eps = 1e-6

    def inside(points: torch.Tensor, poly: torch.Tensor) -> torch.Tensor:
        # points (P, 4, 2) inside the CCW polygon poly (P, 4, 2)
        edges = torch.roll(poly, -1, dims=1) - poly  # (P, 4, 2)
        rel = points[:, :, None, :] - poly[:, None, :, :]  # (P, 4 points, 4 edges, 2)
        return (_cross(edges[:, None], rel) >= -eps).all(dim=-1)

    a_in_b = inside(ca, cb)
    b_in_a = inside(cb, ca)
    # edge crossings: edge i of a against edge j of b
    da = torch.roll(ca, -1, dims=1) - ca
    db = torch.roll(cb, -1, dims=1) - cb
    pa_, da_ = ca[:, :, None], da[:, :, None]  # (P, 4, 1, 2)
    pb_, db_ = cb[:, None], db[:, None]  # (P, 1, 4, 2)
    denom = _cross(da_, db_)  # (P, 4, 4)
    rel = pb_ - pa_
    ok = denom.abs() > 1e-12
    safe = torch.where(ok, denom, torch.ones_like(denom))
    t = _cross(rel, db_) / safe
    u = _cross(rel, da_) / safe
    hit = ok & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    crossings = (pa_ + t[..., None] * da_).reshape(p, 16, 2)
    points = torch.cat([ca, cb, crossings], dim=1)  # (P, 24, 2)
    valid = torch.cat([a_in_b, b_in_a, hit.reshape(p, 16)], dim=1)
    count = valid.sum(dim=1)
    validf = valid.to(points.dtype)
    centroid = (points * validf[..., None]).sum(1) / count.clamp(min=1)[:, None].to(points.dtype)
    rel_c = points - centroid[:, None]
    angle = torch.atan2(rel_c[..., 1], rel_c[..., 0])
    angle = torch.where(valid, angle, torch.full_like(angle, 10.0))
    order = torch.argsort(angle, dim=1)
    sorted_pts = torch.gather(points, 1, order[..., None].expand(p, 24, 2))
    sorted_valid = torch.gather(valid, 1, order)
    # invalid slots repeat the first vertex, so they add no area
    first = sorted_pts[:, :1].expand_as(sorted_pts)
    sorted_pts = torch.where(sorted_valid[..., None], sorted_pts, first)
    nxt = torch.roll(sorted_pts, -1, dims=1)
    inter = 0.5 * _cross(sorted_pts, nxt).sum(dim=1).abs()
    return torch.where(count >= 3, inter, torch.zeros_like(inter))


def iou_bev_rotated(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Exact BEV IoU of rotated boxes.

    The intersection of two convex quadrilaterals is the convex hull of the corners of each that
    lie inside the other and of their edge crossings; its vertices are sorted by angle about their
    centroid and its area taken with the shoelace formula. In eager mode only the pairs whose
    bounding circles overlap are computed; the exported graph computes every pair (fixed shapes).

    Parameters
    ----------
    a : Tensor of shape (K, 7)
    b : Tensor of shape (M, 7)

    Returns
    -------
    Tensor of shape (K, M)
    """
    k, m = a.shape[0], b.shape[0]
    if k == 0 or m == 0:
        return a.new_zeros(k, m)
    ca, cb = corners_bev_torch(a), corners_bev_torch(b)
    area_a = (a[:, 3] * a[:, 4])[:, None]
    area_b = (b[:, 3] * b[:, 4])[None, :]
    if torch.compiler.is_exporting():
        inter = _intersection_area_pairs(
            ca[:, None].expand(k, m, 4, 2).reshape(k * m, 4, 2),
            cb[None].expand(k, m, 4, 2).reshape(k * m, 4, 2),
        ).reshape(k, m)
    else:
        radius_a = torch.hypot(a[:, 3], a[:, 4]) / 2
        radius_b = torch.hypot(b[:, 3], b[:, 4]) / 2
        dist = torch.cdist(a[:, :2], b[:, :2])
        ia, ib = torch.nonzero(dist <= radius_a[:, None] + radius_b[None, :], as_tuple=True)
        inter = a.new_zeros(k, m)
        inter[ia, ib] = _intersection_area_pairs(ca[ia], cb[ib])
    union = area_a + area_b - inter
    return torch.where(union > 0, inter / union.clamp(min=1e-12), torch.zeros_like(inter))


def greedy_nms_from_iou(iou_sorted: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Greedy NMS on boxes already sorted by descending score, as a fixed-point iteration.

    ``keep[j] = not any(keep[i] and iou[i, j] > threshold for i < j)``: the greedy answer is the
    only fixed point, and iterating from all-True fixes at least one more entry per step, so the
    loop ends (in as many steps as the longest suppression chain) with the greedy answer. The
    loop has no data-dependent shapes.

    Parameters
    ----------
    iou_sorted : Tensor of shape (K, K)
    iou_threshold : float

    Returns
    -------
    BoolTensor of shape (K,)
    """
    k = iou_sorted.shape[0]
    suppress = torch.triu(iou_sorted > iou_threshold, diagonal=1).to(iou_sorted.dtype)
    keep = torch.ones(k, dtype=iou_sorted.dtype, device=iou_sorted.device)
    if torch.compiler.is_exporting():
        # the same iteration as a traced loop (torch.export cannot follow a Python loop whose
        # exit depends on data)
        from torch._higher_order_ops.while_loop import while_loop

        def cond(keep_: torch.Tensor, changed: torch.Tensor) -> torch.Tensor:
            return changed.clone()

        def body(keep_: torch.Tensor, changed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            new_keep = (keep_ @ suppress == 0).to(keep_.dtype)
            return new_keep, (new_keep != keep_).any()

        keep, _ = while_loop(cond, body, (keep, torch.ones((), dtype=torch.bool)))
        return keep > 0
    for _ in range(k + 1):
        new_keep = (keep @ suppress == 0).to(keep.dtype)
        if torch.equal(new_keep, keep):
            break
        keep = new_keep
    return keep > 0


def nms_bev_torch(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    *,
    iou_threshold: float,
    max_out: int | None = None,
    axis_aligned: bool = False,
) -> torch.Tensor:
    """Greedy BEV NMS.

    Parameters
    ----------
    boxes : Tensor of shape (K, 7), or (K, 6) with ``axis_aligned=True``
    scores : Tensor of shape (K,)
    iou_threshold : float
        A box is dropped when its IoU with a kept, higher-scoring box exceeds this.
    max_out : int, optional
        Keep at most this many.

    Returns
    -------
    LongTensor of shape (k,)
        Indices into ``boxes``, by descending score.
    """
    if boxes.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    order = torch.argsort(scores, descending=True, stable=True)
    ordered = boxes[order]
    iou = (
        iou_axis_aligned_bev(ordered, ordered)
        if axis_aligned
        else iou_bev_rotated(ordered, ordered)
    )
    keep = greedy_nms_from_iou(iou, iou_threshold)
    kept = order[keep]
    return kept if max_out is None else kept[:max_out]


# ---------------------------------------------------------------------------- box codes


def _diag_bev(boxes_aa: torch.Tensor) -> torch.Tensor:
    return torch.sqrt(boxes_aa[:, 3] ** 2 + boxes_aa[:, 4] ** 2)


def encode_axis_aligned(gt_aa: torch.Tensor, anchors_aa: torch.Tensor) -> torch.Tensor:
    """Offsets (K, 6) of axis-aligned boxes from their anchors (K, 6) (both (K, 6)).

    ``[(x - xa) / da, (y - ya) / da, (z - za) / dza, log(dx / dxa), log(dy / dya), log(dz / dza)]``
    with ``da`` the anchor's BEV diagonal.
    """
    d = _diag_bev(anchors_aa)
    return torch.stack(
        [
            (gt_aa[:, 0] - anchors_aa[:, 0]) / d,
            (gt_aa[:, 1] - anchors_aa[:, 1]) / d,
            (gt_aa[:, 2] - anchors_aa[:, 2]) / anchors_aa[:, 5],
            torch.log(gt_aa[:, 3] / anchors_aa[:, 3]),
            torch.log(gt_aa[:, 4] / anchors_aa[:, 4]),
            torch.log(gt_aa[:, 5] / anchors_aa[:, 5]),
        ],
        dim=1,
    )


def decode_axis_aligned(deltas: torch.Tensor, anchors_aa: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`encode_axis_aligned`: (K, 6) offsets and anchors -> (K, 6) boxes."""
    d = _diag_bev(anchors_aa)
    sizes = anchors_aa[:, 3:6] * torch.exp(deltas[:, 3:6].clamp(max=4.0))
    return torch.stack(
        [
            anchors_aa[:, 0] + deltas[:, 0] * d,
            anchors_aa[:, 1] + deltas[:, 1] * d,
            anchors_aa[:, 2] + deltas[:, 2] * anchors_aa[:, 5],
            sizes[:, 0],
            sizes[:, 1],
            sizes[:, 2],
        ],
        dim=1,
    )


def fold_yaw(yaw_rad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Split a heading into an axis angle and a direction bin.

    Returns
    -------
    axis_rad : Tensor
        The heading folded into ``(-pi/4, 3pi/4]`` (modulo pi).
    direction : LongTensor
        1 where the heading is the axis angle plus pi, else 0.
    """
    lo = -DIRECTION_OFFSET_RAD
    shifted = torch.remainder(yaw_rad - lo, 2 * math.pi)  # [0, 2pi)
    direction = (shifted >= math.pi).long()
    axis = torch.remainder(yaw_rad - lo, math.pi) + lo
    return axis, direction


def encode_boxes(gt: torch.Tensor, proposals_aa: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Second-stage regression targets of 7-DoF boxes from axis-aligned proposals.

    Parameters
    ----------
    gt : Tensor of shape (K, 7)
    proposals_aa : Tensor of shape (K, 6)

    Returns
    -------
    deltas : Tensor of shape (K, 8)
        ``[dx, dy, dz, dl, dw, dh, cos 2yaw, sin 2yaw]``: the centre as in
        :func:`encode_axis_aligned`, the sizes as log ratios to the proposal's longer side, shorter
        side and height.
    direction : LongTensor of shape (K,)
        The direction bin of :func:`fold_yaw`.
    """
    d = _diag_bev(proposals_aa)
    l_ref = torch.maximum(proposals_aa[:, 3], proposals_aa[:, 4])
    w_ref = torch.minimum(proposals_aa[:, 3], proposals_aa[:, 4])
    _, direction = fold_yaw(gt[:, 6])
    deltas = torch.stack(
        [
            (gt[:, 0] - proposals_aa[:, 0]) / d,
            (gt[:, 1] - proposals_aa[:, 1]) / d,
            (gt[:, 2] - proposals_aa[:, 2]) / proposals_aa[:, 5],
            torch.log(gt[:, 3] / l_ref),
            torch.log(gt[:, 4] / w_ref),
            torch.log(gt[:, 5] / proposals_aa[:, 5]),
            torch.cos(2 * gt[:, 6]),
            torch.sin(2 * gt[:, 6]),
        ],
        dim=1,
    )
    return deltas, direction


def decode_boxes(
    deltas: torch.Tensor, direction_logits: torch.Tensor, proposals_aa: torch.Tensor
) -> torch.Tensor:
    """Inverse of :func:`encode_boxes`.

    Parameters
    ----------
    deltas : Tensor of shape (K, 8)
    direction_logits : Tensor of shape (K, 2)
    proposals_aa : Tensor of shape (K, 6)

    Returns
    -------
    Tensor of shape (K, 7)
        Boxes with yaw wrapped to [-pi, pi).
    """
    d = _diag_bev(proposals_aa)
    l_ref = torch.maximum(proposals_aa[:, 3], proposals_aa[:, 4])
    w_ref = torch.minimum(proposals_aa[:, 3], proposals_aa[:, 4])
    axis = torch.atan2(deltas[:, 7], deltas[:, 6]) / 2  # (-pi/2, pi/2]
    axis = torch.where(axis <= -DIRECTION_OFFSET_RAD, axis + math.pi, axis)
    flip = (direction_logits[:, 1] > direction_logits[:, 0]).to(axis.dtype)
    yaw = wrap_angle_torch(axis + math.pi * flip)
    sizes = torch.exp(deltas[:, 3:6].clamp(max=4.0))
    return torch.stack(
        [
            proposals_aa[:, 0] + deltas[:, 0] * d,
            proposals_aa[:, 1] + deltas[:, 1] * d,
            proposals_aa[:, 2] + deltas[:, 2] * proposals_aa[:, 5],
            l_ref * sizes[:, 0],
            w_ref * sizes[:, 1],
            proposals_aa[:, 5] * sizes[:, 2],
            yaw,
        ],
        dim=1,
    )


# ---------------------------------------------------------------------------- crops


def crop_sample_points(boxes: torch.Tensor, size: int) -> torch.Tensor:
    """The S x S bilinear sample positions over each box's BEV footprint.

    Parameters
    ----------
    boxes : Tensor of shape (K, 7)
    size : int
        S.

    Returns
    -------
    Tensor of shape (K, S, S, 2)
        Lidar-frame (x, y) in metres; rows run along the box's length (back to front), columns
        along its width (right to left), so the crop is in the box's own frame.
    """
    steps = (torch.arange(size, dtype=boxes.dtype, device=boxes.device) + 0.5) / size - 0.5
    u = steps[None, :, None] * boxes[:, 3, None, None]  # (K, S, 1) along the length
    v = steps[None, None, :] * boxes[:, 4, None, None]  # (K, 1, S) across
    c, s = torch.cos(boxes[:, 6])[:, None, None], torch.sin(boxes[:, 6])[:, None, None]
    x = boxes[:, 0, None, None] + u * c - v * s
    y = boxes[:, 1, None, None] + u * s + v * c
    return torch.stack([x, y], dim=-1)


def crop_bev(
    features: torch.Tensor,
    boxes: torch.Tensor,
    *,
    origin_xy_m: tuple[float, float],
    cell_size_m: float,
    size: int = 7,
) -> torch.Tensor:
    """Bilinear crops of box footprints from one frame's BEV feature map.

    Parameters
    ----------
    features : Tensor of shape (1, C, X', Y')
        Best in channels_last memory format (about 3x faster on CPU).
    boxes : Tensor of shape (K, 7)
        Rotated or axis-aligned (yaw 0) boxes.
    origin_xy_m : (float, float)
        The lidar-frame position of the feature map's corner (cell [0, 0]'s lower edges).
    cell_size_m : float
        The edge of one feature-map cell.
    size : int
        S.

    Returns
    -------
    Tensor of shape (K, C * S * S)
        Each crop flattened in (channel, row, column) order (a transposed view, not
        contiguous); zero outside the map.
    """
    k = boxes.shape[0]
    c = features.shape[1]
    n_x, n_y = features.shape[2], features.shape[3]
    xy = crop_sample_points(boxes, size).reshape(k, size * size, 2)
    # grid_sample's grid[..., 0] indexes the last axis (Y'), grid[..., 1] the one before (X');
    # with align_corners=False, -1 and 1 are the outer edges of the border cells.
    gy = (xy[..., 1] - origin_xy_m[1]) / (cell_size_m * n_y) * 2 - 1
    gx = (xy[..., 0] - origin_xy_m[0]) / (cell_size_m * n_x) * 2 - 1
    # (1, S*S, K, 2): the output (1, C, S*S, K) is then a transposed view of (K, C*S*S), which
    # a Linear layer reads without a copy
    grid = torch.stack([gy, gx], dim=-1).transpose(0, 1).reshape(1, size * size, k, 2)
    out = F.grid_sample(features, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out.reshape(c * size * size, k).t()


def crop_bev_axis_aligned(
    features: torch.Tensor,
    boxes_aa: torch.Tensor,
    *,
    origin_xy_m: tuple[float, float],
    cell_size_m: float,
    size: int = 7,
) -> torch.Tensor:
    """:func:`crop_bev` of axis-aligned boxes, the same values bit for bit, at less cost.

    Both stages crop axis-aligned boxes (anchors and proposals). Without a rotation the sample
    positions are separable, ``x`` depends on the row only and ``y`` on the column only, so the
    ``(K, S, S)`` position arithmetic of :func:`crop_sample_points` shrinks to ``(K, S)`` and
    the grid is written once in its final layout. With yaw 0, ``cos = 1`` and ``sin = 0``
    exactly, so every position is the same float as :func:`crop_bev`'s.

    Parameters
    ----------
    features : Tensor of shape (1, C, X', Y')
    boxes_aa : Tensor of shape (K, 6)
        ``[x, y, z, dx, dy, dz]``.

    Returns
    -------
    Tensor of shape (K, C * S * S)
        As :func:`crop_bev`.
    """
    k = boxes_aa.shape[0]
    c = features.shape[1]
    gx, gy = _axis_aligned_grid(features, boxes_aa, origin_xy_m, cell_size_m, size)
    # (S rows, S columns, K, 2) -> (1, S*S, K, 2), as crop_bev lays it out
    grid = torch.stack(
        [gy[None, :, :].expand(size, size, k), gx[:, None, :].expand(size, size, k)], dim=-1
    ).reshape(1, size * size, k, 2)
    out = F.grid_sample(features, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out.reshape(c * size * size, k).t()


def _axis_aligned_grid(
    features: torch.Tensor,
    boxes_aa: torch.Tensor,
    origin_xy_m: tuple[float, float],
    cell_size_m: float,
    size: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``grid_sample`` coordinates (S, K) of the S sample rows (x) and columns (y) of boxes."""
    n_x, n_y = features.shape[2], features.shape[3]
    steps = (torch.arange(size, dtype=boxes_aa.dtype, device=boxes_aa.device) + 0.5) / size - 0.5
    x = boxes_aa[:, 0, None] + steps[None, :] * boxes_aa[:, 3, None]  # (K, S) along rows
    y = boxes_aa[:, 1, None] + steps[None, :] * boxes_aa[:, 4, None]  # (K, S) along columns
    gx = ((x - origin_xy_m[0]) / (cell_size_m * n_x) * 2 - 1).t()
    gy = ((y - origin_xy_m[1]) / (cell_size_m * n_y) * 2 - 1).t()
    return gx, gy


def crop_bev_axis_aligned_parts(
    features: torch.Tensor,
    boxes_aa: torch.Tensor,
    *,
    origin_xy_m: tuple[float, float],
    cell_size_m: float,
    size: int = 7,
    parts: int = 2,
) -> list[torch.Tensor]:
    """:func:`crop_bev_axis_aligned` in ``parts`` consecutive slices of the boxes, in parallel.

    PyTorch's CPU ``grid_sample`` runs the entries of a batch in parallel but one entry on one
    thread. Here the boxes are split into ``parts`` batch entries of one call over the same
    (expanded, not copied) map, so with ``parts`` = the intra-op threads the RPN's tens of
    thousands of anchor crops use every core (about 1.8x on 2 cores). Each part comes back as
    the same kind of transposed view as :func:`crop_bev_axis_aligned`'s, which a Linear layer
    reads without a copy (a copy to one ``(K, C*S*S)`` tensor would cost as much as the
    parallelism saves).

    Returns
    -------
    list of Tensor of shape (K_i, C * S * S)
        ``sum(K_i) = K``; ``torch.cat`` of them equals :func:`crop_bev_axis_aligned` bit for bit.
    """
    k = boxes_aa.shape[0]
    if parts <= 1 or k < parts:
        return [
            crop_bev_axis_aligned(
                features, boxes_aa, origin_xy_m=origin_xy_m, cell_size_m=cell_size_m, size=size
            )
        ]
    c = features.shape[1]
    kp = -(-k // parts)
    gx, gy = _axis_aligned_grid(features, boxes_aa, origin_xy_m, cell_size_m, size)
    # (S, K) -> (parts, S, kp), padded: box p * kp + i is entry p's box i
    gx = F.pad(gx, (0, kp * parts - k)).reshape(size, parts, kp).transpose(0, 1)
    gy = F.pad(gy, (0, kp * parts - k)).reshape(size, parts, kp).transpose(0, 1)
    grid = torch.stack(
        [
            gy[:, None, :, :].expand(parts, size, size, kp),
            gx[:, :, None, :].expand(parts, size, size, kp),
        ],
        dim=-1,
    ).reshape(parts, size * size, kp, 2)
    out = F.grid_sample(
        features.expand(parts, -1, -1, -1),
        grid,
        mode="bilinear",
        padding_mode="zeros",
        align_corners=False,
    ).reshape(parts, c * size * size, kp)
    return [out[p, :, : min(kp, k - p * kp)].t() for p in range(parts) if p * kp < k]
