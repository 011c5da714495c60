"""The whole inference as one exported graph, points to boxes (paper, sections 3.1 to 3.4).

:class:`DetectorGraph` computes, inside its forward and with torch ops only, what the data
pipeline (:class:`gadet.models.data.FrameEncoder`, numpy) and the detector do for one frame:

1. the ground model: the local ground surface by the torch twin
   (:func:`gadet.models.ground.estimate_ground_surface_torch`), or a RANSAC plane in torch;
2. the BEV input: ``n_slices`` height slices above the ground and the density channel;
3. the anchors: the fixed lattice (a buffer), z from the ground model, pruning by an integral
   image of the per-cell point counts;
4. the BEV encoder, stage 1 (crops of the unpruned anchors, objectness, BEV NMS), stage 2
   (crops of the proposals, class, 7-DoF box, direction) and the rotated BEV NMS.

:func:`export_detector` exports it with :func:`torch.export.export` (the number of points N is a
dynamic dimension) and saves it; :func:`load_exported` loads it back as an
:class:`ExportedDetector` that returns :class:`~gadet.models.detector.Detections`.

How the graph stays exportable
------------------------------
- No data-dependent Python control flow. The unpruned anchors are gathered with
  ``torch.nonzero`` (an unbacked size, which ``torch.export`` supports) and padded with
  ``pre_nms_top_n`` empty slots so that the top-k has a fixed size; the proposals and the
  detections are fixed-size with a ``valid`` mask; the greedy NMS is a ``while_loop``
  (:func:`gadet.models.ops.greedy_nms_from_iou`).
- The surface fill. The data pipeline fills empty cells from the nearest valid cell
  (``scipy.ndimage.distance_transform_edt``). The graph needs that height only at the anchor
  centres, and only for anchors that hold a point (the others are pruned), so their nearest valid
  cell lies within the footprint's reach ``R`` cells. It is found exactly (Euclidean, as the
  distance transform) in two separable passes, in scipy's order: the nearest valid row of every
  column, along x (``cummax`` / ``cummin`` of indices), then the best of the ``2 R + 1`` columns
  around each anchor centre, the lowest index winning a tie. On the test frames this picks the
  same cell as the distance transform everywhere, ties included (tests/models/test_export.py);
  scipy does not document its tie-breaking, so a tie of equally near cells with different
  heights is where the two could part.
- The plane. ``fit_ransac_plane`` draws its hypotheses from a numpy ``Generator``; the graph
  draws them from fixed uniforms (a buffer) mapped onto the frame's in-region points by rank, so
  it is the same RANSAC (hypotheses, tilt test, inlier count on at most ``max_score_points``
  points, least-squares refit of all inliers) with other random draws, and deterministic for a
  given point cloud. Its plane is therefore close to, not equal to, the data pipeline's.

Shape shorthand: ``N`` points, ``X, Y`` BEV cells, ``A`` anchors, ``K`` unpruned anchors,
``P`` proposals, ``D`` detection slots.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import nn

from gadet.geometry.anchors import anchor_lattice, footprint_spans
from gadet.geometry.grid import BevGrid
from gadet.geometry.ground import DEFAULT_TOLERANCE_M, height_codes_scale
from gadet.geometry.plane import DEFAULT_SENSOR_HEIGHT_M
from gadet.models import ops
from gadet.models.detector import Detections, TwoStageDetector
from gadet.models.ground import estimate_ground_surface_torch

__all__ = [
    "DetectorGraph",
    "ExportedDetector",
    "GraphOutput",
    "export_detector",
    "export_program",
    "load_exported",
]

#: Ground height where the frame has no ground at all (as the data pipeline's fallback).
FALLBACK_GROUND_Z_M = -DEFAULT_SENSOR_HEIGHT_M
_BIG = 1 << 30
_FAR_CELLS = 1 << 14  # farther than any grid's extent; its square fits int32 twice
_N_CODES = 30000  # as in gadet.geometry.ground


@dataclass(frozen=True)
class GraphOutput:
    """The graph's fixed-size output for one frame.

    Attributes
    ----------
    boxes : Tensor of shape (D, 7)
        ``[x, y, z, l, w, h, yaw]``, lidar frame, metres and radians.
    scores : Tensor of shape (D,)
    labels : LongTensor of shape (D,)
    valid : BoolTensor of shape (D,)
        The real detections come first, by descending score; False marks empty slots.
    """

    boxes: torch.Tensor
    scores: torch.Tensor
    labels: torch.Tensor
    valid: torch.Tensor

    def detections(self) -> Detections:
        """The valid slots as :class:`~gadet.models.detector.Detections`."""
        v = self.valid
        return Detections(boxes=self.boxes[v], scores=self.scores[v], labels=self.labels[v])


class DetectorGraph(nn.Module):
    """Raw points (N, 4) to detections, ground model included, as one graph.

    Build it with :meth:`from_lightning` from a trained
    :class:`~gadet.models.lit.GroundAwareDetector`, or directly from a detector and the encoding
    settings of its data.

    Parameters
    ----------
    detector : TwoStageDetector
        Its encoder, RPN and second stage; used in eval mode.
    grid : BevGrid
        The BEV grid of the data.
    anchor_sizes : mapping of str to (l, w, h)
        In class-index order.
    ground : {"surface", "plane"}
    window_m : float
        The surface's min-filter window.
    anchor_stride_m : float
    min_points : int
        An anchor is kept when its axis-aligned footprint holds at least this many points.
    prune : {"all", "non_ground"}
        Which points count: all, or those above the ground model + the ground tolerance (as
        ``FrameEncoder(prune=...)``).
    n_slices, slice_min_m, slice_max_m : int, float, float
        The BEV height slices above the ground.
    plane_iterations, plane_threshold_m, plane_max_tilt_rad, plane_max_score_points :
        The RANSAC settings of ``ground="plane"`` (those of
        :func:`gadet.geometry.plane.fit_ransac_plane`).
    seed : int
        Seeds the plane's fixed hypothesis draws.
    """

    def __init__(
        self,
        detector: TwoStageDetector,
        *,
        grid: BevGrid,
        anchor_sizes: Mapping[str, Sequence[float]],
        ground: Literal["surface", "plane"] = "surface",
        window_m: float = 3.0,
        anchor_stride_m: float = 0.5,
        min_points: int = 1,
        prune: Literal["all", "non_ground"] = "all",
        n_slices: int = 5,
        slice_min_m: float = -0.2,
        slice_max_m: float = 2.3,
        plane_iterations: int = 100,
        plane_threshold_m: float = 0.15,
        plane_max_tilt_rad: float = 0.26,
        plane_max_score_points: int = 8192,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if ground not in ("surface", "plane"):
            raise ValueError(f"DetectorGraph: ground must be 'surface' or 'plane', got {ground!r}")
        if prune not in ("all", "non_ground"):
            raise ValueError(f"DetectorGraph: prune must be 'all' or 'non_ground', got {prune!r}")
        if min_points < 0 or n_slices < 1 or not slice_max_m > slice_min_m:
            raise ValueError(
                "DetectorGraph: need min_points >= 0, n_slices >= 1, slice_max_m > slice_min_m; "
                f"got {min_points}, {n_slices}, [{slice_min_m}, {slice_max_m}]"
            )
        self.detector = detector.eval()
        self.grid = grid
        self.ground = ground
        self.window_m = float(window_m)
        self.min_points = int(min_points)
        self.prune = prune
        self.n_slices = int(n_slices)
        self.slice_min_m = float(slice_min_m)
        self.slice_thickness_m = (float(slice_max_m) - float(slice_min_m)) / n_slices
        self.plane_threshold_m = float(plane_threshold_m)
        self.plane_cos_tilt = math.cos(plane_max_tilt_rad)

        boxes, _ = anchor_lattice(grid, dict(anchor_sizes), stride_m=anchor_stride_m)
        n_x, n_y = grid.shape
        cs = grid.cell_size_m
        # the cell of each anchor centre, as generate_anchors computes it
        ci = np.clip(np.floor((boxes[:, 0] - grid.x_min_m) / cs), 0, n_x - 1).astype(np.int64)
        cj = np.clip(np.floor((boxes[:, 1] - grid.y_min_m) / cs), 0, n_y - 1).astype(np.int64)
        # anchors share few distinct centre rows and columns: the fill works on those only
        rows, row_of = np.unique(ci, return_inverse=True)
        cols, col_of = np.unique(cj, return_inverse=True)
        # the footprint's integral-image spans (frame-independent), as generate_anchors's
        i0, i1, j0, j1 = footprint_spans(boxes, grid)
        # R: the farthest footprint cell from the centre cell, in cells (a kept anchor's nearest
        # valid cell is at most this far)
        reach = np.hypot(np.maximum(np.abs(i0 - ci), np.abs(i1 - 1 - ci)),
                         np.maximum(np.abs(j0 - cj), np.abs(j1 - 1 - cj)))
        self.fill_reach = int(np.ceil(reach.max())) + 1 if len(reach) else 1

        def buf(name: str, a: np.ndarray) -> None:
            self.register_buffer(name, torch.from_numpy(np.ascontiguousarray(a)), persistent=True)

        buf("anchor_boxes", boxes)  # (A, 7), z = 0
        buf("anchor_row", row_of.astype(np.int64))  # (A,) into centre_rows
        buf("anchor_col", col_of.astype(np.int64))  # (A,) into centre_cols
        buf("centre_rows", rows.astype(np.int64))
        buf("centre_cols", cols.astype(np.int64))
        buf("span", np.stack([i0, i1, j0, j1]).astype(np.int64))  # (4, A)
        xs, ys = grid.cell_centers()
        buf("centre_x_m", xs[rows].astype(np.float64))
        buf("centre_y_m", ys[cols].astype(np.float64))
        rng = np.random.default_rng(seed)
        buf("plane_draws", rng.uniform(size=(plane_iterations, 3)))
        buf("plane_score_ranks", (np.arange(plane_max_score_points) + 0.5) / plane_max_score_points)

    @classmethod
    def from_lightning(cls, model, **settings) -> DetectorGraph:
        """The graph of a :class:`~gadet.models.lit.GroundAwareDetector`, from its hparams.

        ``settings`` override the encoding settings that the hparams do not hold (the slice
        range, the RANSAC settings; the defaults are the data pipeline's).
        """
        hp = model.hparams
        grid = BevGrid(
            x_min_m=float(hp.x_range_m[0]), x_max_m=float(hp.x_range_m[1]),
            y_min_m=float(hp.y_range_m[0]), y_max_m=float(hp.y_range_m[1]),
            z_min_m=float(hp.z_range_m[0]), z_max_m=float(hp.z_range_m[1]),
            cell_size_m=float(hp.cell_size_m),
        )
        sizes = {c: [float(v) for v in hp.anchor_sizes[c]] for c in hp.classes}
        kwargs = dict(
            grid=grid, anchor_sizes=sizes, ground=hp.ground, window_m=hp.ground_window_m,
            anchor_stride_m=hp.anchor_stride_m, min_points=hp.anchor_min_points,
            prune=hp.get("anchor_prune", "all"), n_slices=hp.n_slices, seed=hp.seed,
        )
        kwargs.update(settings)
        return cls(model.model, **kwargs)

    # -- 1. the ground -------------------------------------------------------------------------

    def _cells(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Flat cell index (N,) (``X * Y`` for points outside the region or band) and inside."""
        g = self.grid
        n_x, n_y = g.shape
        p = points[:, :3].to(torch.float32)
        inv = torch.tensor(np.float32(1.0 / g.cell_size_m))
        fx = (p[:, 0] - torch.tensor(np.float32(g.x_min_m))) * inv
        fy = (p[:, 1] - torch.tensor(np.float32(g.y_min_m))) * inv
        # the z band as the numpy version tests it: on the height codes
        z0, inv_q = height_codes_scale(g)
        fz = (p[:, 2] - torch.tensor(z0)) * torch.tensor(inv_q)
        inside = (fx >= 0) & (fx < n_x) & (fy >= 0) & (fy < n_y) & (fz >= 0) & (fz < _N_CODES)
        lin = fx.clamp(0, n_x - 1).long() * n_y + fy.clamp(0, n_y - 1).long()
        return torch.where(inside, lin, torch.full_like(lin, n_x * n_y)), inside

    def _surface_at_centres(self, surface: torch.Tensor) -> torch.Tensor:
        """Nearest-valid-cell heights (rows, cols) at the anchor centre cells (see module doc)."""
        n_x, n_y = surface.shape
        valid = ~torch.isnan(surface)
        row = torch.arange(n_x, device=surface.device)[:, None].expand(n_x, n_y)
        # 1. the nearest valid row of every column, along x (the lower one on a tie)
        below = torch.cummax(torch.where(valid, row, torch.full_like(row, -_BIG)), dim=0).values
        above = torch.flip(
            torch.cummin(torch.flip(torch.where(valid, row, torch.full_like(row, _BIG)), [0]), 0)
            .values, [0],
        )
        ic = self.centre_rows
        lo, hi = below[ic], above[ic]  # (rows, Y)
        near_row = torch.where((ic[:, None] - lo) <= (hi - ic[:, None]), lo, hi)
        # squared row distances as int32; a column without a valid cell gets _FAR
        dx = (near_row - ic[:, None]).abs().clamp(max=_FAR_CELLS).to(torch.int32)
        # 2. the best of the 2R + 1 columns around each centre column: (rows, cols, 2R + 1)
        r = self.fill_reach
        offsets = torch.arange(-r, r + 1, device=surface.device)
        cand = self.centre_cols[:, None] + offsets[None, :]  # (cols, 2R + 1)
        cand_c = cand.clamp(0, n_y - 1)
        # off-grid columns get _FAR too
        off = torch.where((cand >= 0) & (cand < n_y), offsets[None, :].abs(), _FAR_CELLS)
        cost = (dx * dx)[:, cand_c] + (off * off).to(torch.int32)[None]
        best = torch.argmin(cost, dim=2, keepdim=True)  # the first (lowest column) minimum
        best_col = torch.gather(cand_c.expand(ic.shape[0], -1, -1), 2, best)[..., 0]
        best_row = torch.gather(near_row, 1, best_col)
        found = torch.gather(cost, 2, best)[..., 0] < _FAR_CELLS * _FAR_CELLS
        height = surface[best_row.clamp(0, n_x - 1), best_col]
        return torch.where(found, height, torch.full_like(height, FALLBACK_GROUND_Z_M))

    def _plane(self, points: torch.Tensor, inside: torch.Tensor) -> torch.Tensor:
        """RANSAC plane ``[a, b, c, d]`` (float64, c > 0) of the in-region points."""
        f64 = torch.float64
        # one padding row (never kept) so that an empty frame still indexes something
        xyz = torch.cat([points[:, :3].to(f64), points.new_zeros(1, 3, dtype=f64)])
        keep = torch.cat([inside, inside.new_zeros(1)]) & torch.isfinite(xyz).all(dim=1)
        rank = torch.cumsum(keep.to(torch.int64), 0)  # (N + 1,): kept points up to here
        n_keep = rank[-1:]

        def pick(u: torch.Tensor) -> torch.Tensor:
            # the kept point of rank floor(u * n_keep) (u in [0, 1)); the padding row if none
            target = (u * n_keep.to(f64)).floor().long() + 1
            return torch.searchsorted(rank, target.reshape(-1)).clamp(max=xyz.shape[0] - 1)

        tri = xyz[pick(self.plane_draws)].reshape(-1, 3, 3)  # (H, 3 points, xyz)
        normals = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norms = torch.linalg.vector_norm(normals, dim=1)
        ok = norms > 1e-9
        normals = normals / torch.where(ok, norms, torch.ones_like(norms))[:, None]
        normals = torch.where(normals[:, 2:3] < 0, -normals, normals)
        ok = ok & (normals[:, 2] >= self.plane_cos_tilt)
        offsets = -(normals * tri[:, 0]).sum(dim=1)
        score = xyz[pick(self.plane_score_ranks)]  # (S, 3)
        dist = (score @ normals.T + offsets[None, :]).abs()
        count = (dist <= self.plane_threshold_m).sum(dim=0)
        best = torch.argmax(torch.where(ok, count, torch.full_like(count, -1)))
        normal, offset = normals[best], offsets[best]
        # least-squares refit to all inliers: the direction of least spread
        w = (keep & ((xyz @ normal + offset).abs() <= self.plane_threshold_m)).to(f64)
        n_in = w.sum()
        centre = (xyz * w[:, None]).sum(0) / n_in.clamp(min=1)
        rel = (xyz - centre) * w[:, None]
        _, vecs = torch.linalg.eigh(rel.T @ rel)
        refit = vecs[:, 0]
        refit = torch.where(refit[2] < 0, -refit, refit)
        use_refit = (n_in >= 3) & (refit[2] >= self.plane_cos_tilt)
        normal = torch.where(use_refit, refit, normal)
        offset = torch.where(use_refit, -(refit * centre).sum(), offset)
        flat = torch.tensor([0.0, 0.0, 1.0, -FALLBACK_GROUND_Z_M], dtype=f64, device=xyz.device)
        usable = (n_keep[0] >= 3) & ok.any()
        return torch.where(usable, torch.cat([normal, offset[None]]), flat)

    # -- 2, 3. BEV input and anchors -----------------------------------------------------------

    def ground_heights(
        self, points: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Stage "ground": the ground model's height under each point and at the anchor centres.

        Returns
        -------
        lin : LongTensor of shape (N,)
            Each point's flat cell index, ``X * Y`` outside the region or band.
        inside : BoolTensor of shape (N,)
        h_point : Tensor of shape (N,)
            Ground height under each point (garbage outside).
        h_centre : Tensor of shape (rows, cols)
            Ground height at the distinct anchor centre cells.
        """
        lin, inside = self._cells(points)
        if self.ground == "surface":
            surface = estimate_ground_surface_torch(points, self.grid, window_m=self.window_m)
            # a point inside the region lies in a valid cell of the surface
            h_point = torch.cat([surface.reshape(-1), surface.new_zeros(1)])[lin]
            return lin, inside, h_point, self._surface_at_centres(surface)
        abcd = self._plane(points, inside)
        a, b, c, d = abcd[0], abcd[1], abcd[2], abcd[3]
        p = points[:, :2].to(torch.float32).double()
        h_point = (-(a * p[:, 0] + b * p[:, 1] + d) / c).float()
        h_centre = (-(a * self.centre_x_m[:, None] + b * self.centre_y_m[None, :] + d) / c)
        return lin, inside, h_point, h_centre.float()

    def bev_input(
        self, points: torch.Tensor, lin: torch.Tensor, inside: torch.Tensor, h_point: torch.Tensor
    ) -> torch.Tensor:
        """Stage "BEV": height slices above the ground and density, (C, X, Y)."""
        n_x, n_y = self.grid.shape
        n_cells = n_x * n_y
        dev = points.device
        z = points[:, 2].to(torch.float32)
        # height slices: (slice k, cell) maxima of the position within the slice
        rel = (z - h_point - torch.tensor(np.float32(self.slice_min_m))) / torch.tensor(
            np.float32(self.slice_thickness_m)
        )
        in_range = inside & (rel >= 0) & (rel < self.n_slices)
        k = torch.floor(rel).clamp(0, self.n_slices - 1)
        spare = self.n_slices * n_cells
        slot = torch.where(in_range, k.long() * n_cells + lin, torch.full_like(lin, spare))
        heights = torch.zeros(spare + 1, dtype=torch.float32, device=dev)
        heights = heights.scatter_reduce(0, slot, torch.where(in_range, rel - k, 0.0), "amax")
        counts = torch.zeros(n_cells + 1, dtype=torch.float32, device=dev).scatter_add(
            0, torch.where(in_range, lin, torch.full_like(lin, n_cells)), torch.ones_like(rel)
        )
        density = torch.clamp(torch.log1p(counts[:n_cells]) / math.log(16.0), max=1.0)
        return torch.cat(
            [heights[:spare].view(self.n_slices, n_x, n_y), density.view(1, n_x, n_y)]
        )

    def counted_cells(
        self, points: torch.Tensor, lin: torch.Tensor, h_point: torch.Tensor
    ) -> torch.Tensor:
        """The cells of the points the pruning counts (``X * Y`` for the others), (N,)."""
        if self.prune == "all":
            return lin
        n_cells = self.grid.shape[0] * self.grid.shape[1]
        ground = points[:, 2].to(torch.float32) <= h_point + torch.tensor(
            np.float32(DEFAULT_TOLERANCE_M)
        )
        return torch.where(ground, torch.full_like(lin, n_cells), lin)

    def anchors(
        self, lin: torch.Tensor, h_centre: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Stage "anchors": z from the ground at the centre cell, pruning by an integral image.

        ``lin`` holds the cells of the points that count (:meth:`counted_cells`). Returns
        anchors (A, 7) and their keep mask (A,).
        """
        n_x, n_y = self.grid.shape
        n_cells = n_x * n_y
        z = h_centre[self.anchor_row, self.anchor_col] + 0.5 * self.anchor_boxes[:, 5]
        anchors = torch.cat(
            [self.anchor_boxes[:, :2], z[:, None], self.anchor_boxes[:, 3:]], dim=1
        )
        if self.min_points == 0:
            return anchors, torch.ones(anchors.shape[0], dtype=torch.bool, device=lin.device)
        counts = torch.zeros(n_cells + 1, dtype=torch.int64, device=lin.device).scatter_add(
            0, lin, torch.ones_like(lin)
        )[:n_cells].view(n_x, n_y)
        table = torch.nn.functional.pad(counts.cumsum(0).cumsum(1), (1, 0, 1, 0))
        i0, i1, j0, j1 = self.span[0], self.span[1], self.span[2], self.span[3]
        inner = table[i1, j1] - table[i0, j1] - table[i1, j0] + table[i0, j0]
        return anchors, inner >= self.min_points

    def encode(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """BEV input (C, X, Y), anchors (A, 7) and their keep mask (A,) of one frame."""
        lin, inside, h_point, h_centre = self.ground_heights(points)
        bev = self.bev_input(points, lin, inside, h_point)
        anchors, keep = self.anchors(self.counted_cells(points, lin, h_point), h_centre)
        return bev, anchors, keep

    # -- 4. the detector -----------------------------------------------------------------------

    def propose(self, features: torch.Tensor, anchors: torch.Tensor, keep: torch.Tensor):
        """Stage "RPN": proposals (fixed P, with ``valid``) of the unpruned anchors."""
        det = self.detector
        rpn = det.rpn
        geometry = {"origin_xy_m": det.origin_xy_m, "cell_size_m": det.feature_cell_m}
        # the unpruned anchors, padded with pre_n empty slots (a fixed top-k size)
        pre_n = rpn.pre_nms_top_n[1]
        fmap = rpn.bottleneck(features).contiguous(memory_format=torch.channels_last)
        idx = torch.nonzero(keep).flatten()
        anchors_aa = ops.boxes_to_axis_aligned(anchors[idx])
        logits, deltas = rpn.score(fmap, anchors_aa, **geometry)
        pad_boxes = anchors_aa.new_zeros(pre_n, 6)
        pad_boxes[:, 3:] = 1.0  # unit boxes at the origin: finite codes, masked out below
        anchors_aa = torch.cat([anchors_aa, pad_boxes])
        logits = torch.cat([logits, logits.new_full((pre_n,), -math.inf)])
        deltas = torch.cat([deltas, deltas.new_zeros(pre_n, 6)])
        return rpn.select(anchors_aa, logits, deltas, torch.isfinite(logits), training=False)

    def refine(self, features: torch.Tensor, proposals) -> tuple[torch.Tensor, ...]:
        """Stage "stage 2": class logits, box deltas and direction logits of the proposals."""
        det = self.detector
        geometry = {"origin_xy_m": det.origin_xy_m, "cell_size_m": det.feature_cell_m}
        return det.roi_heads.predict_raw(features, proposals.boxes_aa, **geometry)

    def suppress(self, raw: tuple[torch.Tensor, ...], proposals) -> tuple[torch.Tensor, ...]:
        """Stage "NMS": decode, threshold and rotated BEV NMS (fixed D, with ``valid``)."""
        cls, deltas, dirs = raw
        return self.detector.roi_heads.postprocess(
            cls, deltas, dirs, proposals.boxes_aa, proposals.valid
        )

    def forward(
        self, points: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Detections of one frame.

        Parameters
        ----------
        points : Tensor of shape (N, 4)
            ``[x, y, z, intensity]`` in the lidar frame (any N >= 0 in eager mode; the exported
            graph's minimum is its export's).

        Returns
        -------
        boxes (D, 7), scores (D,), labels (D,), valid (D,)
            As :class:`GraphOutput` (a tuple, so that the exported graph's output is plain).
        """
        bev, anchors, keep = self.encode(points)
        features = self.detector.encoder(bev[None])
        proposals = self.propose(features, anchors, keep)
        return self.suppress(self.refine(features, proposals), proposals)

    def detect(self, points: torch.Tensor) -> Detections:
        """Eager-mode detections of one frame (checks its input)."""
        _check_points(points)
        with torch.no_grad():
            return GraphOutput(*self(points)).detections()


def _check_points(points: torch.Tensor) -> None:
    if not isinstance(points, torch.Tensor) or points.dim() != 2 or points.shape[1] != 4:
        shape = tuple(points.shape) if hasattr(points, "shape") else type(points)
        raise ValueError(f"expected points as a Tensor of shape (N, 4), got {shape}")


class ExportedDetector:
    """A loaded exported graph: points (N, 4) to :class:`~gadet.models.detector.Detections`."""

    def __init__(self, program: torch.export.ExportedProgram) -> None:
        self.program = program
        self._module = program.module()

    def raw(self, points: torch.Tensor) -> GraphOutput:
        """The graph's fixed-size output."""
        _check_points(points)
        with torch.no_grad():
            return GraphOutput(*self._module(points.to(torch.float32)))

    def __call__(self, points: torch.Tensor) -> Detections:
        return self.raw(points).detections()


def export_program(
    model, example_points: torch.Tensor, *, min_points: int = 16, **settings
) -> torch.export.ExportedProgram:
    """``torch.export`` the whole inference of a detector, with a dynamic number of points.

    Parameters
    ----------
    model : GroundAwareDetector or DetectorGraph
    example_points : Tensor of shape (N, 4)
        A frame to trace with; N becomes a dynamic dimension.
    min_points : int
        The smallest N the exported graph accepts.
    settings :
        Passed to :meth:`DetectorGraph.from_lightning`.
    """
    _check_points(example_points)
    if example_points.shape[0] < min_points:
        raise ValueError(
            f"export_detector: the example frame needs >= {min_points} points, "
            f"got {example_points.shape[0]}"
        )
    graph = model if isinstance(model, DetectorGraph) else DetectorGraph.from_lightning(
        model, **settings
    )
    graph = graph.eval()
    n = torch.export.Dim("n_points", min=min_points)
    with torch.no_grad():
        return torch.export.export(
            graph, (example_points.to(torch.float32),), dynamic_shapes=({0: n},)
        )


def export_detector(
    model, example_points: torch.Tensor, path: str | PathLike, *, min_points: int = 16,
    **settings,
) -> Path:
    """Export the whole inference of a trained detector (:func:`export_program`) and save it.

    Parameters
    ----------
    model : GroundAwareDetector or DetectorGraph
    example_points : Tensor of shape (N, 4)
    path : str or PathLike
        Where to save the program (``torch.export.save``; ``.pt2`` by convention).
    min_points, settings :
        As :func:`export_program`.

    Returns
    -------
    Path
    """
    program = export_program(model, example_points, min_points=min_points, **settings)
    path = Path(path)
    torch.export.save(program, path)
    return path


def load_exported(path: str | PathLike) -> ExportedDetector:
    """Load what :func:`export_detector` saved."""
    return ExportedDetector(torch.export.load(Path(path)))
