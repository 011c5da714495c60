"""Whole synthetic datasets: many drives, fanned out over processes, into one KITTI-layout folder.

Each drive draws from its own seed, derived from the dataset seed and the drive number with
``numpy.random.SeedSequence``, so a drive's bytes do not depend on how many workers ran or in
which order they finished.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor, as_completed
from os import PathLike
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gadet.datasets.synthetic.drive import TERRAIN_CHOICES, check_counts, simulate_drive
from gadet.datasets.synthetic.rig import Rig
from gadet.datasets.synthetic.style import WorldStyle
from gadet.datasets.synthetic.writers import LAYOUTS, check_output, write_drive, write_manifest

FORMAT_VERSION = 1


def drive_seed(seed: int, drive_index: int) -> int:
    """The seed of drive ``drive_index`` (1-based) of a dataset made with ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(drive_index)]).generate_state(1)[0])


def _one_drive(args: tuple) -> Path:
    out, layout, terrain, seed, drive_index, n_frames, azimuth_steps, overwrite, rig, style = args
    frames = simulate_drive(terrain=terrain, n_frames=n_frames, seed=drive_seed(seed, drive_index),
                            azimuth_steps=azimuth_steps, drive_index=drive_index, rig=rig,
                            style=style)
    return write_drive(frames, out, layout=layout, drive_index=drive_index,
                       overwrite=overwrite)[0]


def simulate_dataset(
    out: str | PathLike,
    *,
    drives: int,
    frames: int,
    terrain: str,
    seed: int,
    layout: str = "kitti-raw",
    workers: int = 1,
    azimuth_steps: int = 2000,
    progress: bool = True,
    rig: Rig | None = None,
    style: WorldStyle | None = None,
) -> list[Path]:
    """Simulate ``drives`` drives of ``frames`` frames each and write them under ``out``.

    Parameters
    ----------
    out : str or PathLike
        The dataset root; it must be absent, empty, or hold this very dataset (same settings,
        recorded in ``synthetic.json``), which is then written again byte for byte.
    drives, frames : int
        At least 1 each.
    terrain : {"flat", "hilly", "urban", "mixed"}
    seed : int
    layout : {"kitti-raw", "kitti-object"}
    workers : int
        Processes to fan the drives out over (1: in this process).
    azimuth_steps : int
        Firings per laser per turn.
    progress : bool
        Show a tqdm bar over the drives.
    rig : Rig, optional
        The sensors (:mod:`gadet.datasets.synthetic.rig`); ``None``: KITTI's HDL-64E alone.
        A rig is recorded in ``synthetic.json`` (its sensors, poses and firing counts), and its
        frames' per-point fields are written beside the points (``point_fields/``).
    style : WorldStyle, optional
        The world style (:mod:`gadet.datasets.synthetic.style`); ``None``: the first world. A
        style is recorded in ``synthetic.json``.

    Returns
    -------
    list of Path
        The drive folders (``kitti-raw``) or the split folder once per drive (``kitti-object``).

    Raises
    ------
    ValueError
        On an unknown terrain or layout, a count below 1, or an output folder that holds
        something else; nothing is written then.
    """
    if terrain not in TERRAIN_CHOICES:
        raise ValueError(f"terrain must be one of {TERRAIN_CHOICES}, got {terrain!r}")
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    for name, value in (("drives", drives), ("workers", workers)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if drives > 9999:
        raise ValueError(f"drives must be at most 9999 (4-digit drive numbers), got {drives}")
    check_counts(n_frames=frames, azimuth_steps=azimuth_steps)
    manifest = {
        "generator": "gadet.datasets.synthetic", "format_version": FORMAT_VERSION,
        "layout": layout, "terrain": terrain, "seed": int(seed), "drives": int(drives),
        "frames": int(frames), "azimuth_steps": int(azimuth_steps),
    }
    if rig is not None:
        manifest["rig"] = rig.to_dict()
    if style is not None:
        manifest["style"] = style.to_dict()
    repeat = check_output(out, manifest)
    write_manifest(out, manifest)
    jobs = [(Path(out), layout, terrain, int(seed), d, int(frames), int(azimuth_steps), repeat,
             rig, style) for d in range(1, drives + 1)]
    bar = tqdm(total=len(jobs), desc="drives", unit="drive", disable=not progress)
    results: dict[int, Path] = {}
    if workers == 1:
        for job in jobs:
            results[job[4]] = _one_drive(job)
            bar.update()
    else:
        with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
            futures = {pool.submit(_one_drive, job): job[4] for job in jobs}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                bar.update()
    bar.close()
    return [results[d] for d in sorted(results)]


__all__ = ["FORMAT_VERSION", "drive_seed", "simulate_dataset"]
