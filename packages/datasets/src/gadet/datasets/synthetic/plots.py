"""A bird's-eye view of a labelled frame, coloured by SemanticKITTI class (matplotlib)."""

from __future__ import annotations

from os import PathLike

import numpy as np

from gadet.datasets.frame import Frame

# SemanticKITTI's own colour map (BGR in its yaml), written here as RGB
CLASS_COLOURS = {
    10: (245, 150, 100), 11: (245, 230, 100), 18: (180, 30, 80), 20: (255, 0, 0),
    30: (30, 30, 255), 31: (200, 40, 255), 40: (255, 0, 255), 44: (255, 150, 255),
    48: (75, 0, 75), 49: (75, 0, 175), 50: (0, 200, 255), 51: (50, 120, 255),
    70: (0, 175, 0), 71: (0, 60, 135), 72: (80, 240, 150), 80: (150, 240, 255),
    81: (0, 0, 255),
}
CLASS_NAMES = {
    10: "car", 11: "bicycle", 18: "truck", 20: "other-vehicle", 30: "person", 31: "bicyclist",
    40: "road", 44: "parking", 48: "sidewalk", 49: "other-ground", 50: "building", 51: "fence",
    70: "vegetation", 71: "trunk", 72: "terrain", 80: "pole", 81: "traffic-sign",
}


def plot_bev(
    frame: Frame, path: str | PathLike, *, extent_m: float = 50.0, dpi: int = 110,
    title: str | None = None,
) -> None:
    """Save a BEV scatter of ``frame``'s points coloured by class, with its boxes in black.

    Parameters
    ----------
    frame : Frame
        With ``point_labels`` set.
    path : str or PathLike
        PNG to write.
    extent_m : float
        Half width of the square view around the sensor (m).
    dpi : int
    title : str, optional
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gadet.geometry.boxes import corners_bev

    if frame.point_labels is None:
        raise ValueError(f"plot_bev: frame {frame.frame_id} has no point labels")
    pts = frame.points
    sem = frame.point_labels & 0xFFFF
    inside = (np.abs(pts[:, 0]) < extent_m) & (np.abs(pts[:, 1]) < extent_m)
    colours = np.array([CLASS_COLOURS.get(int(c), (128, 128, 128)) for c in range(260)]) / 255.0
    fig, ax = plt.subplots(figsize=(7.2, 7.2))
    ax.scatter(pts[inside, 0], pts[inside, 1], c=colours[np.minimum(sem[inside], 259)], s=0.5,
               linewidths=0, rasterized=True)
    for c in corners_bev(frame.boxes):
        ax.plot(*np.vstack([c, c[:1]]).T, color="k", lw=0.8)
    ax.plot([0], [0], marker="^", color="k", ms=6, ls="none", label="sensor (1.73 m up)")
    present = sorted(set(np.unique(sem[inside]).tolist()) & set(CLASS_NAMES))
    for c in present:
        ax.scatter([], [], color=np.array(CLASS_COLOURS[c]) / 255.0, s=16, label=CLASS_NAMES[c])
    b = np.asarray(frame.boxes).reshape(-1, 7)
    n_shown = int(((np.abs(b[:, 0]) < extent_m) & (np.abs(b[:, 1]) < extent_m)).sum())
    ax.plot([], [], color="k", lw=0.8, label=f"labelled boxes ({n_shown} in view)")
    ax.legend(loc="upper right", fontsize=7, markerscale=1.2, ncol=2, framealpha=0.85)
    ax.grid(True, lw=0.3, alpha=0.4)
    ax.set_xlim(-extent_m, extent_m)
    ax.set_ylim(-extent_m, extent_m)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi, metadata={"Software": None})
    plt.close(fig)


__all__ = ["CLASS_COLOURS", "CLASS_NAMES", "plot_bev"]
