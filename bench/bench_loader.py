#!/usr/bin/env python
"""Loader throughput: decoded + augmented + encoded frames per second per core.

Usage: ``.venv/bin/python bench/bench_loader.py [--runs 3] [--frames 72] [--cell-size-m 0.2]
[--no-gt-sampling] [--database-copies K] [--check-epochs 3] [--crc auto|zlib] [--out PATH]``

The GT database of the 9 sweeps holds 24 objects (18 cars, 2 pedestrians, 2 cyclists), so
GT sampling runs out of objects long before its quotas; ``--database-copies 834`` repeats it to
the size of a full KITTI training database (about 20k objects), where the quotas bound the work.

Each run is one training epoch of ``--frames`` frames. An epoch starts by filling the shuffle
buffer (64 samples read and parsed before the first frame comes out), which training spreads
over ``epoch_length`` = 1000 batches; 72 frames (36 batches) keep that start-up to a few per cent
of a run.

The 9 full 360-degree KITTI object frames of ``../shared/data/kitti_object`` (110k to 127k points,
their labels in the lidar frame) are written to webdataset shards in a temporary folder (with the
GT database when ``gadet.datasets.shards.write_shards`` is there). Then, in ONE process with one
thread (``num_workers=0``: the figure is per core), the data module's training loader runs over
the 100 x 60 m region at 0.2 m: shard read, decode, augmentation (GT sampling when the database
exists, flip, rotation, scale), encoding (crop, ground surface, BEV slices, anchors) and collate.

The cost of the loader's checks (member CRC-32s against the index, finite points and boxes) is
a ratio: two training loaders over the same frames, one with the checks and one without
(``StreamSettings.checks=False``), take turns batch by batch in this one process (ABBA) for
``--check-epochs`` epochs, so that a drift of the host's speed falls on both; the record gives
the median of the per-batch ratios and the ratio of the sums, in CPU and in wall time (goal: at
most 1.05). ``--crc zlib`` checks with zlib's CRC-32 instead of ISA-L's (``isal``).

Besides the end-to-end rate, each stage is timed alone on the same frames (the same calls the
stream makes, in the same order), so that the split is honest about where the time goes.
After each run the naive numpy/scipy ground surface is timed on the 9 frames
(``bench/_reference.py``): a shared host's speed can swing within minutes, and that workload's
time on a reference machine is recorded, so the record also gives each run's rate at that
machine's speed (``host_speed``), an estimate quoted beside the measured rate.
Writes ``bench/results/loader.json``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import itertools
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
import webdataset as wds  # noqa: E402
from _machine import machine  # noqa: E402  (bench/ is the script's folder, on sys.path)
from _reference import REFERENCE_NAIVE_MS, at_reference, naive_ms  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
KITTI = REPO.parent / "shared" / "data" / "kitti_object"
RESULT = REPO / "bench" / "results" / "loader.json"
TARGET_FPS_PER_CORE = 50.0
CHECKS_GOAL_RATIO = 1.05


def load_frames():
    from gadet.datasets.kitti.object import KittiObjectDataset

    # The full 360-degree sweeps (crop_fov=False): the 100 x 60 m region is 360 degrees.
    ds = KittiObjectDataset(KITTI, split="training", crop_fov=False)
    return [ds[i] for i in range(len(ds))]


def write_kitti_shards(frames, out: Path) -> tuple[str, str | None]:
    """Shards (and the GT database when the shards package can write it) of ``frames``."""
    try:
        from gadet.datasets.shards import write_shards
    except ImportError:
        write_shards = None
    if write_shards is not None:
        write_shards(frames, out, split="train")
        db = out / "gt_database.parquet"
        return str(out / "shards"), str(db) if db.exists() else None
    from gadet.datasets.shards.sample import frame_to_sample

    shard_dir = out / "shards"
    shard_dir.mkdir(parents=True)
    with wds.TarWriter(str(shard_dir / "train-000000.tar"), mtime=0) as w:
        for f in frames:
            w.write(frame_to_sample(f))
    return str(shard_dir), None


def repeat_database(db, copies: int):
    """``db`` (a ``GtDatabase``) with its entries repeated ``copies`` times: a database of a
    full dataset's size, whose objects are the 9 sweeps' own."""
    from gadet.datasets.shards.gt_database import GtDatabase

    return GtDatabase(
        points=db.points * copies, boxes=np.tile(db.boxes, (copies, 1)), names=db.names * copies,
        frame_keys=db.frame_keys * copies, n_points=np.tile(db.n_points, copies),
        splits=db.splits * copies,
    )


def stage_split(
    dm, urls, n_frames: int, rng_seed: int
) -> tuple[dict[str, list[float]], list[int]]:
    """Seconds per frame of each stage, the stream's calls made one by one.

    These are the calls of ``augment_frame(crop=True)`` and ``FrameEncoder.encode(cropped=True)``
    (through ``encode_cropped``), split where the stages meet: "transform_crop" is the global
    transforms with the encoder's crop in the same pass, "filter_gt" the GT boxes' filter, and
    "ground" the encoder's surface (unfilled), "anchors" the lattice points' ground heights and
    the pruning.
    """
    from gadet.geometry import augment as aug
    from gadet.geometry.bev import bev_features_and_counts
    from gadet.models.data import collate, decode_sample
    from gadet.models.data.augment import ring_gap_cells
    from gadet.models.data.encoder import EncodedFrame
    from gadet.models.data.stream import _member_error, check_finite, tar_samples

    enc, s, db = dm.encoder, dm.augment_settings, dm._gt_database
    crcs = dm._member_crcs.get("train", {})
    rng = np.random.default_rng(rng_seed)
    times: dict[str, list[float]] = {k: [] for k in (
        "read", "check_crc", "decode", "check_finite", "gt_sampling", "transform_crop",
        "filter_gt", "ground", "bev", "anchors", "collate")}
    pasted: list[int] = []  # objects GT sampling placed, per frame
    samples, t = [], time.perf_counter()
    read = wds.pipelinefilter(tar_samples)(finite=False)  # the checks are timed below
    for sample in wds.DataPipeline(wds.SimpleShardList(urls), read):
        samples.append(sample)
    times["read"] = [(time.perf_counter() - t) / len(samples)]
    k = 0
    while k < n_frames:
        sample = samples[k % len(samples)]
        k += 1
        url = sample["__url__"]
        tc = time.perf_counter()
        if url in crcs:
            assert _member_error(sample, crcs[url], url) is None
        tf = time.perf_counter()
        assert check_finite(sample, url=url) is None
        t0 = time.perf_counter()
        times["check_crc"].append(tf - tc)
        times["check_finite"].append(t0 - tf)
        f = decode_sample(sample, copy=False)  # as the stream decodes
        t1 = time.perf_counter()
        points, boxes, names = f.points, f.boxes, f.names
        if s is not None and db is not None:
            ground = enc.scene_ground(points, rng=rng)
            points, boxes, names, sampled = aug.sample_ground_truth_parts(
                points, boxes, names, ground, db.points, db.boxes, db.names,
                quotas=dict(s.gt_samples), min_points=s.gt_min_points, rng=rng,
                bridge_cells=ring_gap_cells(ground, s.gt_ground_gap_m))
            pasted.append(len(sampled.names))
        t2 = time.perf_counter()
        if s is not None:  # the stream's call: flip, rotation and scale, cropped in one pass
            pts, boxes, _ = aug.flip_rotate_scale(
                points, boxes, rng=rng, flip_p=s.flip_p, max_angle_rad=s.rotation_max_rad,
                min_factor=s.scale_range[0], max_factor=s.scale_range[1], region=enc.grid)
        else:
            pts = enc.crop_points(np.asarray(points, np.float32))
        t3 = time.perf_counter()
        gt_boxes, gt_classes = enc.filter_gt(np.asarray(boxes, np.float32), names)
        t4 = time.perf_counter()
        model = enc.ground_model(pts, rng=rng, filled=False)
        t5 = time.perf_counter()
        bev, counts = bev_features_and_counts(
            pts, enc.grid, model, slice_min_m=enc.slice_min_m, slice_max_m=enc.slice_max_m,
            n_slices=enc.n_slices)
        t6 = time.perf_counter()
        ground_z = enc.lattice_ground(model)
        keep = enc.lattice.keep(counts, enc.min_points)
        t7 = time.perf_counter()
        e = EncodedFrame(bev=bev, lattice=enc.lattice, anchor_ground_z=ground_z,
                         anchor_valid=keep, gt_boxes=gt_boxes, gt_classes=gt_classes,
                         points=pts, frame_id="x")
        collate([e])
        t8 = time.perf_counter()
        for name, dt_s in zip(
            ("decode", "gt_sampling", "transform_crop", "filter_gt", "ground", "bev", "anchors",
             "collate"),
            (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, t7 - t6, t8 - t7), strict=True,
        ):
            times[name].append(dt_s)
    return times, pasted


def end_to_end(dm, n_batches: int) -> tuple[float, int, int]:
    """(seconds, frames, points seen) for ``n_batches`` of the training loader."""
    loader = dm.train_dataloader()
    t = time.perf_counter()
    frames = points = 0
    for batch in loader:
        frames += len(batch)
        points += int(batch.points_valid.sum())
    return time.perf_counter() - t, frames, points


def paired_checks(dm, epochs: int) -> dict[str, list[float]]:
    """Seconds per batch with the checks and without, the two loaders taking turns batch by
    batch (ABBA) over ``epochs`` training epochs, after one epoch of warm-up.

    Both streams read the same shards with the same seed and epoch, so batch k of one holds
    the same frames, augmented and encoded the same way, as batch k of the other: only the
    checks differ, and a drift of the host's speed falls on both. Each batch is timed in the
    process's CPU time and in wall time; batch 0, which carries the shuffle buffer's start-up,
    is left out.
    """
    import dataclasses

    from gadet.models.data.stream import ShardStream, make_epoch_loader

    checked = dm.stream("train")
    plain = ShardStream(
        checked.urls, encoder=checked.encoder,
        settings=dataclasses.replace(checked.settings, checks=False), augment=checked.augment,
        gt_database=checked.gt_database, member_crcs=checked.member_crcs,
    )
    assert checked.member_crcs and not plain.member_crcs  # the set's index is there
    out: dict[str, list[float]] = {k: [] for k in ("with_s", "without_s", "with_cpu_s",
                                                   "without_cpu_s")}
    for e in range(epochs + 1):
        batches = {
            name: iter(make_epoch_loader(stream, num_workers=0, epoch_fn=lambda e=e: e))
            for name, stream in (("with", checked), ("without", plain))
        }
        for k in itertools.count():
            timed = {}
            for name in ("with", "without") if k % 2 == 0 else ("without", "with"):
                t, c = time.perf_counter(), time.process_time()
                batch = next(batches[name], None)
                timed[name] = (time.perf_counter() - t, time.process_time() - c, batch)
            if timed["with"][2] is None or timed["without"][2] is None:
                assert timed["with"][2] is None and timed["without"][2] is None
                break
            assert timed["with"][2].frame_ids == timed["without"][2].frame_ids
            if e > 0 and k > 0:
                for name, (wall, cpu, _) in timed.items():
                    out[f"{name}_s"].append(wall)
                    out[f"{name}_cpu_s"].append(cpu)
    return out


def ratios(a: list[float], b: list[float]) -> list[float]:
    return [x / y for x, y in zip(a, b, strict=True)]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--frames", type=int, default=72, help="frames per run (one epoch)")
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--cell-size-m", type=float, default=0.2)
    parser.add_argument("--no-gt-sampling", action="store_true",
                        help="augment without GT sampling (flip, rotation and scale only)")
    parser.add_argument("--database-copies", type=int, default=1,
                        help="GT sampling from the 9 sweeps' database repeated this many times "
                        "(834: about 20k objects, the size of a full KITTI training database)")
    parser.add_argument("--check-epochs", type=int, default=3,
                        help="epochs of the loaders with and without the checks, taking turns "
                        "batch by batch (0: none)")
    parser.add_argument("--crc", choices=("auto", "zlib"), default="auto",
                        help="the CRC-32 of the checks: ISA-L's when installed, or zlib's")
    parser.add_argument("--out", type=Path, default=RESULT)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    from gadet.geometry.grid import BevGrid
    from gadet.models.data import ShardDataModule, stream
    from gadet.models.settings import LoaderSettings
    from gadet.models.transform import TransformSettings

    if args.crc == "zlib":
        import zlib

        stream.crc32 = zlib.crc32

    frames = load_frames()
    with tempfile.TemporaryDirectory() as tmp:
        shards, db = write_kitti_shards(frames, Path(tmp))
        n_batches = max(1, args.frames // args.batch_size)
        dm = ShardDataModule(
            train_shards=shards,
            transform=TransformSettings(grid=BevGrid(cell_size_m=args.cell_size_m)),
            loader=LoaderSettings(batch_size=args.batch_size, num_workers=0,
                                  epoch_length=n_batches),
            gt_database=None if args.no_gt_sampling else db, gt_database_split="train", seed=0,
        )
        dm.setup("fit")
        if args.database_copies > 1 and dm._gt_database is not None:
            dm._gt_database = repeat_database(dm._gt_database, args.database_copies)
        end_to_end(dm, n_batches)  # warm-up (imports, page cache)
        clouds = [f.points for f in frames]
        naive_ms(clouds, repeats=1)  # warm-up
        runs, naive = [], []
        for _ in range(args.runs):  # each epoch beside a reading of the host's speed
            runs.append(end_to_end(dm, n_batches))
            naive.append(naive_ms(clouds))
        fps = [f / s for s, f, _ in runs]
        fps_ref = [at_reference(r, n) for r, n in zip(fps, naive, strict=True)]
        split, pasted = stage_split(dm, dm._urls["train"], args.frames * args.runs, rng_seed=1)
        pairs = paired_checks(dm, args.check_epochs) if args.check_epochs > 0 else None

    stage_ms = {k: float(np.median(v) * 1e3) for k, v in split.items() if v}
    stage_sum = sum(stage_ms.values())
    result = {
        "benchmark": "loader",
        "what": "decoded + augmented + encoded frames per second on one core (num_workers=0, "
                "1 thread), 9 KITTI object 360-degree frames",
        "cell_size_m": args.cell_size_m,
        "region_m": {"x": [-50, 50], "y": [-30, 30]},
        "grid_shape": list(dm.grid.shape),
        "anchors_per_frame": None,
        "gt_sampling": dm._gt_database is not None,
        "gt_samples": dict(dm.augment_settings.gt_samples) if dm._gt_database else {},
        "gt_ground_gap_m": dm.augment_settings.gt_ground_gap_m,
        "gt_database_objects": len(dm._gt_database) if dm._gt_database is not None else 0,
        "gt_pasted_per_frame": {"mean": float(np.mean(pasted)) if pasted else 0.0,
                                "min": int(min(pasted, default=0)),
                                "max": int(max(pasted, default=0))},
        "batch_size": args.batch_size,
        "frames_per_run": n_batches * args.batch_size,
        "points_per_frame_mean": float(np.mean([p / f for _, f, p in runs])),
        "frames_per_s_per_core": {
            "median": float(np.median(fps)), "min": float(np.min(fps)), "max": float(np.max(fps)),
            "runs": fps,
        },
        "host_speed": {
            "what": "the naive numpy/scipy ground surface (bench/_reference.py) timed after each "
                    "run on the 9 frames, ms per frame; the reference machine: "
                    f"{REFERENCE_NAIVE_MS} ms",
            "naive_ms_per_run": naive,
            "frames_per_s_at_reference_runs": fps_ref,
            "frames_per_s_at_reference_median": float(np.median(fps_ref)),
        },
        "target_frames_per_s_per_core": TARGET_FPS_PER_CORE,
        "meets_target": bool(np.median(fps) >= TARGET_FPS_PER_CORE),
        "stage_ms_median": stage_ms,
        "stage_ms_spread": {k: [float(np.min(v) * 1e3), float(np.max(v) * 1e3)]
                            for k, v in split.items() if v},
        "stage_sum_ms": stage_sum,
        "checks": None if pairs is None else {
            "what": "seconds per batch with the loader's checks (member CRC-32s against the "
                    "index, finite points and boxes) and without them, the two loaders taking "
                    "turns batch by batch over --check-epochs epochs (the same frames); ratio "
                    "= with / without, per batch (median) and of the sums, in the process's "
                    "CPU time (the host is shared: wall time also counts what else runs on the "
                    "core) and in wall time",
            "crc32": f"{stream.crc32.__module__}.crc32",
            "batches": len(pairs["with_s"]),
            "cpu_ratio_median": float(np.median(ratios(pairs["with_cpu_s"],
                                                       pairs["without_cpu_s"]))),
            "cpu_ratio_of_sums": sum(pairs["with_cpu_s"]) / sum(pairs["without_cpu_s"]),
            "wall_ratio_median": float(np.median(ratios(pairs["with_s"], pairs["without_s"]))),
            "wall_ratio_of_sums": sum(pairs["with_s"]) / sum(pairs["without_s"]),
            "stage_ratio": (stage_sum) / (stage_sum - stage_ms["check_crc"]
                                          - stage_ms["check_finite"]),
            **pairs,
            "goal_ratio": CHECKS_GOAL_RATIO,
        },
        "dominant_stage": max(stage_ms, key=stage_ms.get),
        "machine": machine(torch_threads=torch.get_num_threads()),
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "command": "python bench/bench_loader.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
    }
    enc = dm.encoder
    result["anchors_per_frame"] = int(enc.encode(frames[0].points[:1], frames[0].boxes[:0], ())
                                      .anchor_valid.shape[0])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")

    gt_on = dm._gt_database is not None
    print(f"loader @ {args.cell_size_m} m, grid {dm.grid.shape}, GT sampling {gt_on}")
    print(f"  end to end: {np.median(fps):.1f} frames/s/core (min {np.min(fps):.1f}, "
          f"max {np.max(fps):.1f}; target {TARGET_FPS_PER_CORE:.0f})")
    print(f"  host: naive surface {np.median(naive):.1f} ms/frame (the reference machine "
          f"{REFERENCE_NAIVE_MS:.0f}); at that speed {np.median(fps_ref):.1f} frames/s/core")
    print(f"  {'stage':<20}{'ms/frame':>10}{'share':>8}")
    for k, v in stage_ms.items():
        print(f"  {k:<20}{v:>10.2f}{v / stage_sum:>8.0%}")
    print(f"  {'sum':<20}{stage_sum:>10.2f}  -> {1e3 / stage_sum:.1f} frames/s")
    if pairs is not None:
        c = result["checks"]
        print(f"  checks ({c['crc32']}), with / without over {c['batches']} batch pairs: "
              f"CPU x{c['cpu_ratio_median']:.3f} per batch (median), x{c['cpu_ratio_of_sums']:.3f}"
              f" of the sums; wall x{c['wall_ratio_median']:.3f}, x{c['wall_ratio_of_sums']:.3f}"
              f" (goal x{CHECKS_GOAL_RATIO:.2f})")
        print(f"  checks in the stage split: x{c['stage_ratio']:.3f}")
    return result


if __name__ == "__main__":
    main()
