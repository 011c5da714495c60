#!/usr/bin/env python
"""Simulate a synthetic lidar dataset in a real KITTI layout.

Usage::

    .venv/bin/python pipelines/simulate.py --out runs/synthetic --drives 4 --frames 20 \
        --terrain hilly --seed 0 [--layout kitti-raw|kitti-object] [--workers 2] \
        [--azimuth-steps 2000] [--bev-png docs/synthetic_bev.png] \
        [--sensor vlp16|vlp32c|hdl64e|os1_128|livox_mid40 | --rig configs/rigs/two_vlp32c_roof.yaml]
        [--style default|kitti [--randomise] [--roadside-clutter] [--kitti-parking]
         [--kerb-walls P]]

``kitti-raw`` writes ``<out>/2030_01_01/2030_01_01_drive_<nnnn>_sync/`` drives in the raw
devkit's layout (read them with ``gadet.datasets.kitti.raw.KittiRawDrive(out, "2030_01_01",
"0001")``, or with any tool that reads KITTI raw): the date folder's three ``calib_*.txt`` with
every key of KITTI's own (the simulated rig is the 2011_09_26 one), and per drive
``velodyne_points``, ``image_02`` (grey depth renderings at ``S_rect_02``'s 1242 x 375) and
``oxts`` with their ``timestamps.txt``, and ``tracklet_labels.xml``; ``kitti-object`` writes
``<out>/training/`` (``gadet.datasets.kitti.object.KittiObjectDataset(out)``). An output folder
that holds anything else is refused before anything is written. ``--bev-png`` reads the first
frame back through the KITTI reader and saves a bird's-eye view of it, coloured by label.

Without ``--sensor`` or ``--rig`` the sensor is KITTI's HDL-64E with ``--azimuth-steps``
firings (2,000 by default). ``--sensor NAME`` takes one catalogue sensor
(``gadet.datasets.synthetic.sensors``) at the vehicle frame's origin, with its own firing count
unless ``--azimuth-steps`` is given; ``--rig FILE.yaml`` takes several mounted sensors
(``gadet.datasets.synthetic.rig``; examples in ``configs/rigs/``), merged into one frame in the
vehicle frame. Both write each point's laser, time and sensor id to ``point_fields/<frame>.npy``
beside the points, and the same ``--seed`` gives the same world whatever the sensors.

``--style kitti`` makes the world look like KITTI to a detector
(``gadet.datasets.synthetic.style``): cars, vans and trucks shaped like them with glass and dark
paint, sizes drawn from KITTI's labels, crossing traffic at junctions, and (without ``--sensor``
or ``--rig``) the HDL-64E's two laser blocks, a KITTI-like intensity and dropout, and the ego
car's pitch and roll. ``--randomise`` adds per-drive domain randomisation (mount height and
tilt, beams, intensity scale, noise, object density), seeded by ``--seed``.
``--roadside-clutter`` adds hedges, porous shrubs, undergrowth and kerb-side objects, the things
of a car's size that are not cars (``gadet.datasets.synthetic.roadside``). ``--kitti-parking``
parks the cars of each row bumper to bumper with the gaps between neighbours in KITTI's labels
(``gadet.datasets.synthetic.kitti_gaps``) instead of one car per 5.9 m slot. ``--kerb-walls P``
makes each side of each drive's road, with probability ``P``, an old-town kerb: a sidewalk of 0.3
to 1.2 m with facades, garden walls, fences and hedges at its back
(``gadet.datasets.synthetic.roadside.kerb_walls``). The default style is the first world,
unchanged.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from gadet.datasets.kitti.object import KittiObjectDataset
from gadet.datasets.kitti.raw import KittiRawDrive
from gadet.datasets.semantickitti import read_labels
from gadet.datasets.synthetic.dataset import simulate_dataset
from gadet.datasets.synthetic.drive import DATE, TERRAIN_CHOICES
from gadet.datasets.synthetic.plots import plot_bev
from gadet.datasets.synthetic.rig import load_rig, single_sensor_rig
from gadet.datasets.synthetic.sensors import SENSORS
from gadet.datasets.synthetic.style import STYLES, make_style
from gadet.datasets.synthetic.writers import LAYOUTS
from pipelines._args import positive_int, probability


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="dataset root (absent or empty)")
    p.add_argument("--drives", type=positive_int, required=True)
    p.add_argument("--frames", type=positive_int, required=True, help="frames per drive (10 Hz)")
    p.add_argument("--terrain", choices=TERRAIN_CHOICES, required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--layout", choices=LAYOUTS, default="kitti-raw")
    p.add_argument("--workers", type=positive_int, default=1)
    p.add_argument("--azimuth-steps", type=positive_int, default=None,
                   help="firings per laser per turn (default: 2000, or each sensor's own)")
    sensors = p.add_mutually_exclusive_group()
    sensors.add_argument("--sensor", choices=sorted(SENSORS), default=None,
                         help="one catalogue sensor instead of KITTI's HDL-64E")
    sensors.add_argument("--rig", type=Path, default=None,
                         help="a rig file (YAML): several sensors and their poses on the car")
    p.add_argument("--style", choices=STYLES, default="default",
                   help="world style: default (the first world) or kitti")
    p.add_argument("--randomise", action="store_true",
                   help="per-drive domain randomisation of the style's rig and density")
    p.add_argument("--roadside-clutter", action="store_true",
                   help="hedges, porous shrubs, undergrowth and kerb-side objects (kitti style)")
    p.add_argument("--kitti-parking", action="store_true",
                   help="parked rows with KITTI's gaps between neighbours (kitti style)")
    p.add_argument("--kerb-walls", type=probability, default=0.0, metavar="P",
                   help="probability per road side of a narrow sidewalk with facades, walls, "
                   "fences and hedges at its back (kitti style; default 0)")
    p.add_argument("--bev-png", type=Path, default=None,
                   help="save a BEV of the first frame, read back through the KITTI reader")
    return p


def first_frame(out: Path, layout: str):
    """The first frame of the dataset, as the KITTI readers give it, with its point labels."""
    if layout == "kitti-raw":
        return KittiRawDrive(out, DATE, "0001")[0]
    ds = KittiObjectDataset(out, crop_fov=False)
    frame = ds[0]
    labels = read_labels(ds.folder / "labels" / f"{ds.frame_ids[0]}.label")
    return dataclasses.replace(frame, point_labels=labels)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.rig is not None:
            rig = load_rig(args.rig, azimuth_steps=args.azimuth_steps)
        elif args.sensor is not None:
            rig = single_sensor_rig(args.sensor, azimuth_steps=args.azimuth_steps)
        else:
            rig = None
        style = make_style(args.style, randomise=args.randomise,
                           roadside_clutter=args.roadside_clutter,
                           kitti_parking=args.kitti_parking, kerb_walls=args.kerb_walls)
        written = simulate_dataset(
            args.out, drives=args.drives, frames=args.frames, terrain=args.terrain,
            seed=args.seed, layout=args.layout, workers=args.workers,
            azimuth_steps=2000 if args.azimuth_steps is None else args.azimuth_steps, rig=rig,
            style=style,
        )
    except ValueError as exc:
        print(f"simulate.py: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {len(written)} drive(s) of {args.frames} frame(s) under {args.out}")
    if args.bev_png is not None:
        frame = first_frame(Path(args.out), args.layout)
        plot_bev(frame, args.bev_png, extent_m=45.0,
                 title=f"synthetic {args.terrain} frame (seed {args.seed}), coloured by label")
        print(f"saved {args.bev_png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
