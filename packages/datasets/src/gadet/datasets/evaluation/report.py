"""Results of the evaluators: typed containers, JSON-ready dicts, markdown tables, PR-curve plots.

The markdown follows the paper's tables (section 4): table 1 (KITTI val, AP by the official
difficulties) and tables 2 to 4 (360°: AP by distance and by points in the box).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

from gadet.datasets.evaluation.matching import Curve

RECALL_SETTINGS = ("R11", "R40")

SMALL_SET_NOTE = (
    "The devkit samples precision at up to 41 score thresholds (one per TP at most), in an array "
    "indexed by threshold: with fewer than 41 true positives the tail stays at 0, so small sets "
    "under-report. Example, kept on purpose because published numbers include it: the 9 shared "
    "KITTI frames with their GT given back as predictions give Car 3D AP 18.18 / 27.27 / 27.27 "
    "(R11) and 10.00 / 25.00 / 25.00 (R40), not 100."
)


@dataclass(frozen=True)
class DetectionMetrics:
    """AP curves of one evaluation, keyed by class, metric and difficulty (or bin).

    Parameters
    ----------
    protocol : str
        ``"kitti"`` or ``"360"``.
    classes : tuple of str
    metrics : tuple of str
        Metric names as keyed in :meth:`to_dict` (``"2d", "bev", "3d", "aos"`` for KITTI).
    difficulties : tuple of str
    curves : mapping (class, metric, difficulty) -> Curve
    min_overlaps : mapping class -> metric -> float
        The IoU a match needs (strictly more).
    n_frames : int
    """

    protocol: str
    classes: tuple[str, ...]
    metrics: tuple[str, ...]
    difficulties: tuple[str, ...]
    curves: Mapping[tuple[str, str, str], Curve]
    min_overlaps: Mapping[str, Mapping[str, float]]
    n_frames: int
    notes: tuple[str, ...] = field(default=())

    def ap(self, cls: str, metric: str, difficulty: str, *, recall: str = "R40") -> float:
        """AP in percent; NaN where the metric was not computed (e.g. AOS without alphas)."""
        if recall not in RECALL_SETTINGS:
            raise ValueError(f"recall must be one of {RECALL_SETTINGS}, got {recall!r}")
        curve = self.curves.get((cls, metric, difficulty))
        if curve is None:
            return math.nan
        return curve.ap_r11 if recall == "R11" else curve.ap_r40

    def to_dict(self) -> dict:
        """``{class: {metric: {"R11"|"R40": {difficulty: AP percent or None}}}}``."""
        out: dict = {}
        for cls in self.classes:
            out[cls] = {}
            for metric in self.metrics:
                out[cls][metric] = {}
                for recall in RECALL_SETTINGS:
                    vals = {}
                    for d in self.difficulties:
                        v = self.ap(cls, metric, d, recall=recall)
                        vals[d] = None if math.isnan(v) else round(v, 4)
                    out[cls][metric][recall] = vals
        return out

    def n_gt(self, cls: str, difficulty: str) -> int:
        """Valid GT counted for ``cls`` at ``difficulty`` (first metric's curve)."""
        for metric in self.metrics:
            curve = self.curves.get((cls, metric, difficulty))
            if curve is not None:
                return curve.n_gt
        return 0

    def to_markdown(self) -> str:  # pragma: no cover - overridden
        raise NotImplementedError


def _fmt(v: float) -> str:
    return "–" if math.isnan(v) else f"{v:.2f}"


def markdown_table(metrics: DetectionMetrics, *, recall: str, headers: Mapping[str, str]) -> str:
    """One markdown table: a row per class and metric, a column per difficulty."""
    cols = [headers.get(d, d) for d in metrics.difficulties]
    lines = [
        "| Class | Metric | IoU > | " + " | ".join(cols) + " |",
        "|---|---|---|" + "---:|" * len(cols),
    ]
    for cls in metrics.classes:
        for metric in metrics.metrics:
            thr = metrics.min_overlaps.get(cls, {}).get(metric, math.nan)
            vals = [_fmt(metrics.ap(cls, metric, d, recall=recall)) for d in metrics.difficulties]
            lines.append(f"| {cls} | {metric} | {thr:.2f} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def gt_count_table(metrics: DetectionMetrics, *, headers: Mapping[str, str]) -> str:
    cols = [headers.get(d, d) for d in metrics.difficulties]
    lines = ["| Class | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    for cls in metrics.classes:
        lines.append(
            f"| {cls} | " + " | ".join(str(metrics.n_gt(cls, d)) for d in metrics.difficulties)
            + " |"
        )
    return "\n".join(lines)


def plot_pr_curves(metrics: DetectionMetrics, out_dir: str | PathLike) -> list[Path]:
    """Write one PR-curve PNG per class, metric and difficulty.

    The x axis is the recall reached at each of the devkit's score thresholds, the y axis the
    (suffix-max) precision, or the orientation similarity for AOS / heading metrics.

    Parameters
    ----------
    metrics : DetectionMetrics
    out_dir : path
        Created if missing.

    Returns
    -------
    list of Path
        ``<out_dir>/pr_<class>_<metric>_<difficulty>.png``, in writing order.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for (cls, metric, difficulty), curve in sorted(metrics.curves.items()):
        k = curve.n_thresholds
        fig, ax = plt.subplots(figsize=(4.5, 3.2), dpi=100)
        if k:
            ax.plot(np.r_[0.0, curve.recall[:k]], np.r_[curve.precision[0], curve.precision[:k]],
                    drawstyle="steps-post", lw=2)
        ylabel = "Orientation similarity" if metric.startswith(("aos", "heading")) else "Precision"
        ax.set(xlim=(0, 1), ylim=(0, 1.02), xlabel="Recall", ylabel=ylabel,
               title=f"{cls} {metric} {difficulty}: R40 {curve.ap_r40:.2f}, R11 {curve.ap_r11:.2f}")
        ax.title.set_fontsize(9)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        safe_metric = metric.replace("@", "_iou")
        path = out / f"pr_{cls}_{safe_metric}_{difficulty}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths


__all__ = ["DetectionMetrics", "RECALL_SETTINGS", "SMALL_SET_NOTE", "markdown_table",
           "plot_pr_curves"]
