#!/usr/bin/env python
"""Detector speed on 2 CPU threads: training step, inference per stage, surface vs plane, export.

Usage: ``.venv/bin/python bench/bench_detector.py [--steps 10] [--frames 9] [--threads 2 1]
[--no-export] [--default-malloc] [--out PATH]``

Settings: the region, classes, anchor sizes and ground settings of configs/data/synthetic.yaml
(360 degrees, 100 x 60 m at 0.2 m, Car / Pedestrian / Cyclist), the model of
configs/model/cpu.yaml, seed 0, untrained (speed does not depend on the weights, except through
the number of candidates entering the second stage's NMS, which the untrained model fills).
Frames: the 9 full 360-degree KITTI object frames of ``../shared/data/kitti_object`` (110k to
127k points), with their labels as GT for the training steps.

Threads: every figure is taken at ``torch.set_num_threads(2)`` (the target's setting) and again
at 1 thread. On a machine whose 2 cores are shared with other jobs, 2 threads are several times
slower than 1 (each parallel op waits for a descheduled thread), so the 1-thread figure is the
better estimate of the per-core cost there. Allocator: glibc is tuned to keep freed memory
(:func:`tune_malloc`; ``--default-malloc`` keeps the defaults).

Timed:

(a) a training step (batch of 1 frame, encoded beforehand by the data pipeline): forward of both
    stages with targets and sampling, backward, Adam step; median of ``--steps`` steps after
    2 warm-up steps, over the frames in turn;
(b) inference per frame, two ways:
    - the data pipeline: ``FrameEncoder.encode`` in numpy (ground model, BEV slices, anchors with
      integral-image pruning, timed apart) then the eager detector;
    - the one-graph inference (:class:`gadet.models.export.DetectorGraph`, eager), per stage:
      ground, BEV, anchors, encoder, RPN, stage 2, NMS;
(c) both of (b) for ``ground: surface`` and ``ground: plane``, in the same run;
(d) the ``torch.export`` program of (b)'s graph (surface and plane), per frame.

Targets: training step <= 1 s, inference <= 250 ms per frame, surface no slower than
plane. Writes ``bench/results/detector.json``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from _machine import machine  # bench/, the script's folder, is on sys.path

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "kitti_object" / "training"
RESULT = REPO / "bench" / "results" / "detector.json"
#: Which points the anchor pruning counts (``--prune``): "all" (AVOD, the default) or "non_ground".
PRUNE = "all"
TRAIN_TARGET_S = 1.0
INFER_TARGET_S = 0.25


def stats(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=np.float64)
    return {"median_s": float(np.median(v)), "min_s": float(v.min()), "max_s": float(v.max()),
            "runs": int(len(v))}


def load_frames(n: int) -> list[tuple[np.ndarray, np.ndarray, list[str]]]:
    from gadet.datasets.kitti.calib import read_calib
    from gadet.datasets.kitti.convert import boxes_camera_to_lidar
    from gadet.datasets.kitti.labels import read_label
    from gadet.datasets.kitti.object import read_velodyne

    frames = []
    for path in sorted((DATA / "velodyne").glob("*.bin"))[:n]:
        objects = [o for o in read_label(DATA / "label_2" / f"{path.stem}.txt")
                   if o.type != "DontCare"]
        calib = read_calib(DATA / "calib" / f"{path.stem}.txt")
        boxes = boxes_camera_to_lidar(objects, calib).astype(np.float32).reshape(-1, 7)
        frames.append((read_velodyne(path), boxes, [o.type for o in objects]))
    return frames


def settings():
    """The input settings of configs/data/synthetic.yaml and the model records of
    configs/model/cpu.yaml (plain values)."""
    import yaml

    from gadet.models.settings import from_plain
    from gadet.models.transform import TransformSettings

    data = yaml.safe_load((REPO / "configs" / "data" / "synthetic.yaml").read_text())["data"]
    model = yaml.safe_load((REPO / "configs" / "model" / "cpu.yaml").read_text())["model"]
    return from_plain(TransformSettings, data["transform"]), model


def build(ground: str):
    import torch

    from gadet.models.data import FrameEncoder
    from gadet.models.lit import GroundAwareDetector

    transform, model_cfg = settings()
    transform = transform.replace(ground=ground, anchor_prune=PRUNE)
    torch.manual_seed(0)
    model = GroundAwareDetector(transform=transform, **model_cfg)
    return model, FrameEncoder(transform)


def clock() -> float:
    return time.perf_counter()


def bench_training(frames, steps: int) -> dict:
    import torch

    from gadet.models.data import collate

    model, encoder = build("surface")
    batches = [collate([encoder.encode(p, b, n)]) for p, b, n in frames]
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    times = []
    for step in range(steps + 2):
        batch = batches[step % len(batches)]
        gen = torch.Generator().manual_seed(step)
        t0 = clock()
        _, losses = model.model(batch.bev, batch.anchors,
                                gt_boxes=batch.gt_boxes, gt_classes=batch.gt_classes,
                                generator=gen)
        loss = torch.stack(list(losses.values())).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step >= 2:
            times.append(clock() - t0)
    return {**stats(times), "target_s": TRAIN_TARGET_S, "batch_size": 1,
            "met": bool(np.median(times) <= TRAIN_TARGET_S)}


_EXPORTED: dict[str, object] = {}  # ground -> ExportedDetector, shared by the thread counts


class _Variant:
    """One ground variant's model, encoder, graph and timings."""

    def __init__(self, ground: str, frames, export: bool) -> None:
        import torch

        from gadet.models.export import DetectorGraph, ExportedDetector, export_program

        self.ground = ground
        self.model, self.encoder = build(ground)
        self.model.eval()
        self.graph = DetectorGraph.from_lightning(self.model)
        self.pipeline: dict[str, list[float]] = {}
        self.stages: dict[str, list[float]] = {}
        self.totals: dict[str, list[float]] = {"pipeline": [], "graph": [], "exported": []}
        self.counts: dict[str, list[int]] = {"anchors_kept": [], "detections": []}
        self.export_s = None
        self.exported = None
        if export:
            if ground not in _EXPORTED:
                t0 = clock()
                _EXPORTED[ground] = ExportedDetector(
                    export_program(self.graph, torch.from_numpy(frames[0][0]))
                )
                self.export_s = clock() - t0
            self.exported = _EXPORTED[ground]

    def run(self, frame, *, record: bool) -> None:
        """Time one frame: numpy pipeline + eager detector, the graph by stage, the export."""
        import torch

        from gadet.geometry.anchors import generate_anchors
        from gadet.geometry.bev import bev_features
        from gadet.models.data import collate

        points, boxes, names = frame
        enc, graph = self.encoder, self.graph

        def timed(table, name, fn, *args):
            t0 = clock()
            out = fn(*args)
            table.setdefault(name, []).append(clock() - t0)
            return out

        def anchors_of(pts, ground_model):
            if enc.prune == "non_ground":
                pts = pts[~ground_model.is_ground(pts)]
            return generate_anchors(pts, enc.grid, ground_model, enc.anchor_sizes,
                                    stride_m=enc.anchor_stride_m, min_points=enc.min_points)

        with torch.no_grad():
            # the data pipeline in numpy, then the eager detector
            pipe: dict[str, list[float]] = {}
            pts = timed(pipe, "crop", enc.crop_points, points)
            ground_model = timed(pipe, "ground", enc.ground_model, pts)
            timed(pipe, "bev", bev_features, pts, enc.grid, ground_model)
            timed(pipe, "anchors", anchors_of, pts, ground_model)
            # (the same encoding again, untimed, packed as the detector's batch)
            batch = collate([enc.encode(points, boxes, names, ground=ground_model)])
            timed(pipe, "detector", self.model.model, batch.bev, batch.anchors)
            # the one graph, stage by stage
            tensor = torch.from_numpy(points)
            st: dict[str, list[float]] = {}
            t0 = clock()
            tf = graph.transform
            lin, inside, h_point, h_centre = timed(st, "ground", tf.ground_heights, tensor)
            bev = timed(st, "bev", tf.bev_input, tensor, lin, inside, h_point)
            counted = timed(st, "prune", tf.counted_cells, tensor, lin, h_point)
            anchors, keep = timed(st, "anchors", tf.anchors, counted, h_centre)
            features = timed(st, "encoder", graph.detector.encoder, bev[None])
            proposals = timed(st, "rpn", graph.propose, features, anchors, keep)
            raw = timed(st, "stage2", graph.refine, features, proposals)
            out = timed(st, "nms", graph.suppress, raw, proposals)
            graph_total = clock() - t0
            exported_total = None
            if self.exported is not None:
                t0 = clock()
                self.exported(tensor)
                exported_total = clock() - t0
        if not record:
            return
        for k, v in pipe.items():
            self.pipeline.setdefault(k, []).extend(v)
        for k, v in st.items():
            self.stages.setdefault(k, []).extend(v)
        self.totals["pipeline"].append(sum(v[0] for v in pipe.values()))
        self.totals["graph"].append(graph_total)
        if exported_total is not None:
            self.totals["exported"].append(exported_total)
        self.counts["anchors_kept"].append(int(keep.sum()))
        self.counts["detections"].append(int(out[3].sum()))

    def result(self) -> dict:
        ground_dependent = ("ground", "bev", "anchors")
        out = {
            "pipeline_total": stats(self.totals["pipeline"]),
            "pipeline_stages": {k: stats(v) for k, v in self.pipeline.items()},
            "graph_total": stats(self.totals["graph"]),
            "graph_stages": {k: stats(v) for k, v in self.stages.items()},
            # the stages the ground model changes (the detector's work is the same)
            "pipeline_ground_dependent": stats(
                np.sum([self.pipeline[k] for k in ground_dependent], axis=0).tolist()
            ),
            "graph_ground_dependent": stats(
                np.sum([self.stages[k] for k in ground_dependent], axis=0).tolist()
            ),
            "anchors_kept_median": float(np.median(self.counts["anchors_kept"])),
            "anchors_total": int(self.graph.transform.anchor_boxes.shape[0]),
            "detections_median": float(np.median(self.counts["detections"])),
            "target_s": INFER_TARGET_S,
        }
        if self.totals["exported"]:
            out["exported_total"] = stats(self.totals["exported"])
        if self.export_s is not None:
            out["export_s"] = self.export_s
        return out


def bench_inference(frames, export: bool) -> dict[str, dict]:
    """Both ground variants, interleaved frame by frame (so that load drifts hit both)."""
    variants = [_Variant(g, frames, export) for g in ("surface", "plane")]
    for v in variants:
        v.run(frames[0], record=False)  # warm-up
    for frame in frames:
        for v in variants:
            v.run(frame, record=True)
    return {v.ground: v.result() for v in variants}


def tune_malloc() -> dict:
    """Keep freed memory in the process (glibc ``mallopt``), as an allocator like jemalloc would.

    PyTorch's CPU tensors come from ``malloc``; with glibc's defaults, blocks of a few MB are
    returned to the kernel on free and page-faulted in again on the next call, which on this VM
    costs about 10x the arithmetic of a 1 MB elementwise op. Raising the mmap threshold to its
    maximum (32 MB) and never trimming keeps those pages (the PyTorch CPU tuning guide's advice
    to use jemalloc or tcmalloc addresses the same cost).
    """
    import ctypes

    libc = ctypes.CDLL("libc.so.6")
    m_trim_threshold, m_top_pad, m_mmap_threshold = -1, -2, -3
    ok = [
        libc.mallopt(m_mmap_threshold, 32 * 1024 * 1024),
        libc.mallopt(m_trim_threshold, 2**31 - 1),
        libc.mallopt(m_top_pad, 256 * 1024 * 1024),
    ]
    return {"mallopt": "M_MMAP_THRESHOLD=32MB, M_TRIM_THRESHOLD=2GB, M_TOP_PAD=256MB",
            "applied": all(v == 1 for v in ok)}


def run_all(frames, threads: int, steps: int, export: bool) -> dict:
    """(a) to (d) at one thread count."""
    import torch

    torch.set_num_threads(threads)
    results = {"training_step": bench_training(frames, steps)}
    print(f"[{threads} threads] training step: {results['training_step']['median_s']:.3f} s",
          flush=True)
    for ground, r in bench_inference(frames, export).items():
        results[f"inference_{ground}"] = r
        print(f"[{threads} threads] inference {ground}: pipeline "
              f"{r['pipeline_total']['median_s']:.3f} s, graph {r['graph_total']['median_s']:.3f} s"
              + (f", exported {r['exported_total']['median_s']:.3f} s" if "exported_total" in r
                 else ""), flush=True)
    s, p = results["inference_surface"], results["inference_plane"]
    results["surface_over_plane"] = {
        key: s[key]["median_s"] / p[key]["median_s"]
        for key in ("pipeline_total", "graph_total", "exported_total", "pipeline_ground_dependent",
                    "graph_ground_dependent") if key in s and key in p
    }
    results["targets"] = {
        "training_step_le_1s": results["training_step"]["met"],
        "inference_le_250ms": {
            k: s[k]["median_s"] <= INFER_TARGET_S
            for k in ("pipeline_total", "graph_total", "exported_total") if k in s
        },
        "surface_no_slower_than_plane": {
            k: v <= 1.0 for k, v in results["surface_over_plane"].items()
        },
    }
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10, help="timed training steps")
    parser.add_argument("--frames", type=int, default=9, help="KITTI frames (1 to 9)")
    parser.add_argument("--threads", type=int, nargs="+", default=[2, 1],
                        help="torch thread counts to run at (2 is the target's)")
    parser.add_argument("--no-export", action="store_true", help="skip (d)")
    parser.add_argument("--default-malloc", action="store_true",
                        help="keep glibc's allocator defaults (see tune_malloc)")
    parser.add_argument("--prune", choices=("all", "non_ground"), default="all",
                        help="which points the anchor pruning counts")
    parser.add_argument("--out", type=Path, default=RESULT, help="the JSON to write")
    args = parser.parse_args(argv)
    global PRUNE
    PRUNE = args.prune

    allocator = {"mallopt": "glibc defaults"} if args.default_malloc else tune_malloc()
    started = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    import torch

    info = machine(torch_threads=torch.get_num_threads(), allocator=allocator)
    frames = load_frames(args.frames)
    results = {f"threads_{n}": run_all(frames, n, args.steps, not args.no_export)
               for n in args.threads}
    info["load_average_at_end"] = list(os.getloadavg())
    record = {
        "name": "detector",
        "date": started,
        "command": "python bench/bench_detector.py " + " ".join(sys.argv[1:] if argv is None
                                                                else argv),
        "machine": info,
        "settings": {"data": "configs/data/synthetic.yaml", "model": "configs/model/cpu.yaml",
                     "anchor_prune": PRUNE,
                     "frames": f"{len(frames)} KITTI object frames, 360 degrees",
                     "points_median": float(np.median([len(f[0]) for f in frames]))},
        "results": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps({k: v["targets"] for k, v in results.items()}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
