"""The network's input transform and its settings (paper, sections 3.1 to 3.2).

:class:`TransformSettings` is the one record of every setting that shapes the detector's input:
the BEV grid, the ground model and its window and tolerance, the classes and their anchor sizes,
the anchor lattice and its pruning, the height slices and the RANSAC plane's settings. Each has
its one default here. The data module (:class:`gadet.models.data.ShardDataModule`) and the
LightningModule (:class:`gadet.models.lit.GroundAwareDetector`) both take it as their
``transform`` argument, which the CLI links from the data to the model field by field; the numpy
encoder of training (:class:`gadet.models.data.FrameEncoder`) and the torch transform of the
exported graph (:class:`GroundAwareTransform`) are built from it, so the two cannot disagree.

The CLI and the checkpoints hold it as plain values (:func:`gadet.models.settings.to_plain`,
:func:`gadet.models.settings.from_plain`): the grid as a dict, lists and numbers, so that a
checkpoint loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from gadet.geometry.anchors import anchor_lattice, footprint_spans
from gadet.geometry.grid import BevGrid
from gadet.geometry.ground import DEFAULT_TOLERANCE_M
from gadet.geometry.plane import DEFAULT_SENSOR_HEIGHT_M
from gadet.models.twins import (
    bev_slices_torch,
    counted_cells_torch,
    estimate_ground_surface_torch,
    fit_ransac_plane_torch,
    nearest_heights_at_cells,
    point_cells_torch,
    prune_anchors_torch,
)

__all__ = [
    "FALLBACK_GROUND_Z_M",
    "GroundAwareTransform",
    "KITTI_ANCHOR_SIZES",
    "TransformSettings",
]

#: Ground height where the frame has no ground at all (as the data pipeline's fallback).
FALLBACK_GROUND_Z_M = -DEFAULT_SENSOR_HEIGHT_M

GroundKind = Literal["surface", "plane"]
PruneKind = Literal["all", "non_ground"]

#: KITTI training-set mean box sizes (l, w, h), metres.
KITTI_ANCHOR_SIZES: Mapping[str, tuple[float, float, float]] = {
    "Car": (3.9, 1.6, 1.56),
    "Pedestrian": (0.8, 0.6, 1.73),
    "Cyclist": (1.76, 0.6, 1.73),
}


@dataclass(frozen=True)
class TransformSettings:
    """Every setting that shapes the network's input, each with its one default.

    Attributes
    ----------
    grid : BevGrid
        The region of interest and the BEV resolution (100 x 60 x 6 m at 0.2 m, the CPU
        resolution; the paper's is 0.1 m). A record in the record: the CLI's
        ``--data.transform.grid.cell_size_m``.
    classes : tuple of str
        The trained classes, in class-index order (KITTI's three).
    anchor_sizes : mapping of str to (l, w, h)
        Anchor size per class, metres (KITTI means); an entry for every class.
    ground : {"surface", "plane"}
        The paper's local ground surface, or one RANSAC plane (the ablation's baseline).
    ground_window_m : float
        The surface's min-filter window, metres. 3 m, wider than segmentation's 1.9 m
        (:data:`gadet.geometry.ground.DEFAULT_WINDOW_M`): from a car's centre cell the window
        must reach the road beside the car, or the anchor would stand on the car's own points.
    ground_tolerance_m : float
        Points at most this far above the ground model are ground (the ``non_ground`` pruning).
    anchor_stride_m : float
        Spacing of the anchor lattice, metres.
    anchor_min_points : int
        An anchor is kept when its BEV footprint holds at least this many points (0 keeps all).
    anchor_prune : {"all", "non_ground"}
        Which points count: all (AVOD), or those the ground model does not call ground.
    n_slices, slice_min_m, slice_max_m : int, float, float
        The BEV height slices above the ground model, metres; ``n_slices + 1`` channels.
    plane_iterations, plane_threshold_m, plane_max_tilt_rad, plane_max_score_points :
        The RANSAC plane's settings (:func:`gadet.geometry.plane.fit_ransac_plane`).

    Raises
    ------
    ValueError
        Naming the setting, what it must be and what came.
    """

    grid: BevGrid = BevGrid(cell_size_m=0.2)
    classes: tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")
    anchor_sizes: Mapping[str, tuple[float, float, float]] = field(
        default_factory=lambda: dict(KITTI_ANCHOR_SIZES)
    )
    ground: GroundKind = "surface"
    ground_window_m: float = 3.0
    ground_tolerance_m: float = DEFAULT_TOLERANCE_M
    anchor_stride_m: float = 0.5
    anchor_min_points: int = 1
    anchor_prune: PruneKind = "all"
    n_slices: int = 5
    slice_min_m: float = -0.2
    slice_max_m: float = 2.3
    plane_iterations: int = 100
    plane_threshold_m: float = 0.15
    plane_max_tilt_rad: float = 0.26
    plane_max_score_points: int = 8192

    def __post_init__(self) -> None:
        classes = tuple(str(c) for c in self.classes)
        if not classes or len(set(classes)) != len(classes):
            raise ValueError(f"classes must be distinct and non-empty, got {classes}")
        missing = [c for c in classes if c not in self.anchor_sizes]
        if missing:
            raise ValueError(
                f"anchor_sizes needs (l, w, h) for every class; missing {missing}, "
                f"got keys {sorted(self.anchor_sizes)}"
            )
        sizes = {}
        for c, s in self.anchor_sizes.items():
            s = tuple(float(v) for v in s)
            if len(s) != 3 or not all(v > 0 for v in s):
                raise ValueError(f"anchor_sizes[{c!r}] must be 3 positive (l, w, h), got {s}")
            sizes[str(c)] = s
        if self.ground not in ("surface", "plane"):
            raise ValueError(f"ground must be 'surface' or 'plane', got {self.ground!r}")
        if self.anchor_prune not in ("all", "non_ground"):
            raise ValueError(
                f"prune must be 'all' or 'non_ground', got {self.anchor_prune!r}"
            )
        for name in ("ground_window_m", "anchor_stride_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.anchor_min_points < 0 or self.n_slices < 1:
            raise ValueError(
                "need anchor_min_points >= 0 and n_slices >= 1, got "
                f"{self.anchor_min_points}, {self.n_slices}"
            )
        if not self.slice_max_m > self.slice_min_m:
            raise ValueError(
                f"need slice_max_m > slice_min_m, got [{self.slice_min_m}, {self.slice_max_m}]"
            )
        object.__setattr__(self, "classes", classes)
        object.__setattr__(self, "anchor_sizes", sizes)
        for name in ("ground_window_m", "ground_tolerance_m", "anchor_stride_m", "slice_min_m",
                     "slice_max_m", "plane_threshold_m", "plane_max_tilt_rad"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("anchor_min_points", "n_slices", "plane_iterations",
                     "plane_max_score_points"):
            object.__setattr__(self, name, int(getattr(self, name)))

    @property
    def n_channels(self) -> int:
        """``C``: BEV channels (height slices + density)."""
        return self.n_slices + 1

    @property
    def class_sizes(self) -> dict[str, tuple[float, float, float]]:
        """The anchor sizes of the trained classes, in class-index order."""
        return {c: self.anchor_sizes[c] for c in self.classes}

    def replace(self, **changes: Any) -> TransformSettings:
        """A copy with some fields changed (checked again).

        ``changes`` are field names, or ``window_m``, ``min_points`` and ``prune`` for
        ``ground_window_m``, ``anchor_min_points`` and ``anchor_prune`` (the encoder's and the
        graph's keywords).

        Raises
        ------
        TypeError
            Naming a keyword that is not a setting.
        """
        changes = {_ALIASES.get(k, k): v for k, v in changes.items()}
        unknown = sorted(set(changes) - set(self.__dataclass_fields__))
        if unknown:
            raise TypeError(f"unknown settings {unknown}; known: "
                            f"{sorted(self.__dataclass_fields__)}")
        return replace(self, **changes)


_ALIASES = {"window_m": "ground_window_m", "min_points": "anchor_min_points",
            "prune": "anchor_prune"}


class GroundAwareTransform(nn.Module):
    """Raw points (N, 4) to the detector's input, in torch: torchvision's ``transform`` slot.

    It computes what :class:`gadet.models.data.FrameEncoder` computes in numpy for the same
    :class:`TransformSettings`, with the torch twins of :mod:`gadet.models.twins`:

    1. the ground model: the local ground surface, or a RANSAC plane;
    2. the BEV input: ``n_slices`` height slices above the ground and the density channel;
    3. the anchors: the fixed lattice (a buffer), z from the ground model at each anchor's
       centre cell (the surface filled from the nearest valid cell), and the pruning by an
       integral image of the counted points per cell.

    Everything but the plane equals the numpy encoding bit for bit; the plane is another
    RANSAC draw (:mod:`gadet.models.twins.plane` says why).

    Parameters
    ----------
    settings : TransformSettings
    seed : int
        Seeds the plane's fixed hypothesis draws.

    Shape shorthand: ``N`` points, ``X, Y`` BEV cells, ``A`` anchors, ``R_, C_`` the distinct
    rows and columns of the anchor centres' cells.
    """

    def __init__(self, settings: TransformSettings | None = None, *, seed: int = 0) -> None:
        super().__init__()
        st = TransformSettings() if settings is None else settings
        self.settings = st
        grid = st.grid
        self.slice_thickness_m = (st.slice_max_m - st.slice_min_m) / st.n_slices
        self.plane_cos_tilt = math.cos(st.plane_max_tilt_rad)

        boxes, _ = anchor_lattice(grid, st.class_sizes, stride_m=st.anchor_stride_m)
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
        buf("plane_draws", rng.uniform(size=(st.plane_iterations, 3)))
        n_score = st.plane_max_score_points
        buf("plane_score_ranks", (np.arange(n_score) + 0.5) / n_score)

    @property
    def grid(self) -> BevGrid:
        return self.settings.grid

    def plane(self, points: torch.Tensor, inside: torch.Tensor) -> torch.Tensor:
        """RANSAC plane ``[a, b, c, d]`` (float64, c > 0) of the in-region points."""
        return fit_ransac_plane_torch(
            points, inside, self.plane_draws, self.plane_score_ranks,
            threshold_m=self.settings.plane_threshold_m, cos_tilt=self.plane_cos_tilt,
            fallback_z_m=FALLBACK_GROUND_Z_M,
        )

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
        h_centre : Tensor of shape (R_, C_)
            Ground height at the distinct anchor centre cells.
        """
        st = self.settings
        lin, inside = point_cells_torch(points, st.grid)
        if st.ground == "surface":
            surface = estimate_ground_surface_torch(points, st.grid, window_m=st.ground_window_m)
            # a point inside the region lies in a valid cell of the surface
            h_point = torch.cat([surface.reshape(-1), surface.new_zeros(1)])[lin]
            h_centre = nearest_heights_at_cells(
                surface, self.centre_rows, self.centre_cols, reach=self.fill_reach,
                fallback=FALLBACK_GROUND_Z_M,
            )
            return lin, inside, h_point, h_centre
        abcd = self.plane(points, inside)
        a, b, c, d = abcd[0], abcd[1], abcd[2], abcd[3]
        p = points[:, :2].to(torch.float32).double()
        h_point = (-(a * p[:, 0] + b * p[:, 1] + d) / c).float()
        h_centre = (-(a * self.centre_x_m[:, None] + b * self.centre_y_m[None, :] + d) / c)
        return lin, inside, h_point, h_centre.float()

    def bev_input(
        self, points: torch.Tensor, lin: torch.Tensor, inside: torch.Tensor, h_point: torch.Tensor
    ) -> torch.Tensor:
        """Stage "BEV": height slices above the ground and density, (C, X, Y)."""
        st = self.settings
        return bev_slices_torch(
            points[:, 2], lin, inside, h_point, st.grid.shape, n_slices=st.n_slices,
            slice_min_m=st.slice_min_m, slice_thickness_m=self.slice_thickness_m,
        )

    def counted_cells(
        self, points: torch.Tensor, lin: torch.Tensor, h_point: torch.Tensor
    ) -> torch.Tensor:
        """The cells of the points the pruning counts (``X * Y`` for the others), (N,)."""
        st = self.settings
        n_x, n_y = st.grid.shape
        tolerance = st.ground_tolerance_m if st.anchor_prune == "non_ground" else None
        return counted_cells_torch(points[:, 2], lin, h_point, n_x * n_y, tolerance_m=tolerance)

    def anchors(
        self, lin: torch.Tensor, h_centre: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Stage "anchors": z from the ground at the centre cell, pruning by an integral image.

        ``lin`` holds the cells of the points that count (:meth:`counted_cells`). Returns
        anchors (A, 7) and their keep mask (A,).
        """
        z = h_centre[self.anchor_row, self.anchor_col] + 0.5 * self.anchor_boxes[:, 5]
        anchors = torch.cat(
            [self.anchor_boxes[:, :2], z[:, None], self.anchor_boxes[:, 3:]], dim=1
        )
        keep = prune_anchors_torch(
            lin, self.span, self.settings.grid.shape, self.settings.anchor_min_points
        )
        return anchors, keep

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """BEV input (C, X, Y), anchors (A, 7) and their keep mask (A,) of one frame."""
        lin, inside, h_point, h_centre = self.ground_heights(points)
        bev = self.bev_input(points, lin, inside, h_point)
        anchors, keep = self.anchors(self.counted_cells(points, lin, h_point), h_centre)
        return bev, anchors, keep
