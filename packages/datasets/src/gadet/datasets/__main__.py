"""Command line of gadet.datasets: ``python -m gadet.datasets <command> ...``.

Commands:

``inspect --format {kitti-object,kitti-raw,semantickitti} --root DIR [--json]``
    The user's first look at a dataset: frames, points per frame (min / median / max), objects
    per class, and tracklets and poses for KITTI raw. Every label, calib and tracklet file is
    parsed, so a malformed file is reported (``path:line: message``, exit status 1) here rather
    than in the middle of a training run. Points per frame come from the scan file sizes.

New commands register themselves in :data:`COMMANDS` with a function that adds their arguments
to a subparser and one that runs them.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gadet.datasets.errors import DataFormatError

FORMATS = ("kitti-object", "kitti-raw", "semantickitti")


# ----------------------------------------------------------------------------- summaries


def _points_stats(paths: Sequence[Path], *, bytes_per_point: int = 16) -> dict | None:
    """min / median / max points per scan, from the file sizes (each checked to be whole)."""
    if not paths:
        return None
    counts = []
    for p in paths:
        size = p.stat().st_size
        if size % bytes_per_point:
            raise DataFormatError(
                f"expected a multiple of {bytes_per_point} bytes, got {size}", path=p
            )
        counts.append(size // bytes_per_point)
    c = np.array(counts)
    return {"min": int(c.min()), "median": float(np.median(c)), "max": int(c.max()),
            "total": int(c.sum())}


def _by_count(counter: Counter) -> dict[str, int]:
    return dict(sorted(counter.items(), key=lambda kv: (-kv[1], kv[0])))


def inspect_kitti_object(root: Path) -> dict:
    """Summary of a KITTI object folder (``root`` holds ``training/`` or is the split folder)."""
    from gadet.datasets.kitti.calib import read_calib
    from gadet.datasets.kitti.labels import read_label

    folders = [root / s for s in ("training", "testing") if (root / s).is_dir()]
    if not folders:
        if not any((root / k).is_dir() for k in ("velodyne", "label_2", "calib")):
            raise DataFormatError(
                "expected a KITTI object folder (training/ or velodyne/, label_2/, calib/)",
                path=root,
            )
        folders = [root]
    splits = {}
    for folder in folders:
        velodyne = sorted((folder / "velodyne").glob("*.bin"))
        labels = sorted((folder / "label_2").glob("*.txt"))
        calibs = sorted((folder / "calib").glob("*.txt"))
        ids = {p.stem for p in velodyne} | {p.stem for p in labels} | {p.stem for p in calibs}
        classes: Counter = Counter()
        for path in labels:
            classes.update(o.type for o in read_label(path))
        for path in calibs:
            read_calib(path)
        splits[folder.name] = {
            "frames": len(ids),
            "scans": len(velodyne),
            "label_files": len(labels),
            "calib_files": len(calibs),
            "points_per_frame": _points_stats(velodyne),
            "objects": sum(classes.values()),
            "objects_per_class": _by_count(classes),
        }
    return {"format": "kitti-object", "root": str(root), "splits": splits}


def inspect_kitti_raw(root: Path) -> dict:
    """Summary of a KITTI raw folder: every ``<date>/<date>_drive_<nnnn>_sync`` under ``root``."""
    from gadet.datasets.kitti.raw import STATE_INTERPOLATED, STATE_LABELED, read_tracklets

    drive_dirs = sorted(d for d in root.glob("*/*_drive_*_sync") if d.is_dir())
    if not drive_dirs:
        raise DataFormatError("expected <date>/<date>_drive_<nnnn>_sync folders", path=root)
    drives = {}
    total: Counter = Counter()
    for d in drive_dirs:
        scans = sorted((d / "velodyne_points" / "data").glob("*.bin"))
        xml = d / "tracklet_labels.xml"
        tracklets = read_tracklets(xml) if xml.is_file() else []
        states = Counter(s for t in tracklets for s in t.state.tolist())
        info = {
            "date": d.parent.name,
            "frames": len(scans),
            "points_per_frame": _points_stats(scans),
            "tracklet_file": xml.is_file(),
            "tracklets": len(tracklets),
            "poses": sum(len(t) for t in tracklets),
            "poses_labelled": states.get(STATE_LABELED, 0),
            "poses_interpolated": states.get(STATE_INTERPOLATED, 0),
            "tracklets_per_class": _by_count(Counter(t.object_type for t in tracklets)),
            "poses_per_class": _by_count(Counter(
                {c: sum(len(t) for t in tracklets if t.object_type == c)
                 for c in {t.object_type for t in tracklets}})),
            "frames_with_tracklets": len({f for t in tracklets for f in t.frames.tolist()}),
        }
        drives[d.name] = info
        total.update({k: info[k] for k in ("frames", "tracklets", "poses")})
    return {"format": "kitti-raw", "root": str(root), "drives": drives,
            "total": {k: total.get(k, 0) for k in ("frames", "tracklets", "poses")}}


def inspect_semantickitti(root: Path) -> dict:
    """Summary of a SemanticKITTI folder (``root`` holds ``sequences/``)."""
    from gadet.datasets.semantickitti import is_ground_label, read_labels

    seq_root = root if root.name == "sequences" else root / "sequences"
    seq_dirs = sorted(d for d in seq_root.glob("*") if (d / "velodyne").is_dir())
    if not seq_dirs:
        raise DataFormatError("expected sequences/<NN>/velodyne/", path=root)
    sequences = {}
    for d in seq_dirs:
        scans = sorted((d / "velodyne").glob("*.bin"))
        label_files = sorted((d / "labels").glob("*.label"))
        n_points = n_ground = 0
        for path in label_files:
            labels = read_labels(path)
            n_points += len(labels)
            n_ground += int(is_ground_label(labels).sum())
        sequences[d.name] = {
            "frames": len(scans),
            "labelled_frames": len(label_files),
            "points_per_frame": _points_stats(scans),
            "ground_point_fraction": (n_ground / n_points) if n_points else None,
        }
    return {"format": "semantickitti", "root": str(root), "sequences": sequences}


INSPECTORS: dict[str, Callable[[Path], dict]] = {
    "kitti-object": inspect_kitti_object,
    "kitti-raw": inspect_kitti_raw,
    "semantickitti": inspect_semantickitti,
}


def inspect_dataset(fmt: str, root: str | Path) -> dict:
    """The summary that ``inspect`` prints, as a JSON-ready dict."""
    if fmt not in INSPECTORS:
        raise ValueError(f"expected a format in {FORMATS}, got {fmt!r}")
    root = Path(root)
    if not root.is_dir():
        raise DataFormatError("not a folder", path=root)
    return INSPECTORS[fmt](root)


# ----------------------------------------------------------------------------- text output


def _points_text(stats: dict | None) -> str:
    if stats is None:
        return "no scans"
    return (f"points/frame min {stats['min']:,}  median {stats['median']:,.0f}  "
            f"max {stats['max']:,}")


def _classes_text(counts: dict[str, int], indent: str) -> list[str]:
    if not counts:
        return [f"{indent}(none)"]
    width = max(len(k) for k in counts)
    return [f"{indent}{k:<{width}}  {v:>8,}" for k, v in counts.items()]


def format_summary(summary: dict) -> str:
    """Human-readable text of an :func:`inspect_dataset` summary."""
    lines = [f"{summary['format']} at {summary['root']}"]
    if summary["format"] == "kitti-object":
        for name, s in summary["splits"].items():
            lines.append(f"  {name}: {s['frames']:,} frames ({s['scans']:,} scans, "
                         f"{s['label_files']:,} label files, {s['calib_files']:,} calib files)")
            lines.append(f"    {_points_text(s['points_per_frame'])}")
            lines.append(f"    objects: {s['objects']:,}")
            lines += _classes_text(s["objects_per_class"], "      ")
    elif summary["format"] == "kitti-raw":
        t = summary["total"]
        lines.append(f"  {len(summary['drives'])} drives, {t['frames']:,} frames, "
                     f"{t['tracklets']:,} tracklets, {t['poses']:,} poses")
        for name, s in summary["drives"].items():
            points = _points_text(s["points_per_frame"])
            lines.append(f"  {name}: {s['frames']:,} frames, {points}")
            lines.append(f"    tracklets: {s['tracklets']:,}  poses: {s['poses']:,} "
                         f"({s['poses_labelled']:,} labelled, {s['poses_interpolated']:,} "
                         f"interpolated) over {s['frames_with_tracklets']:,} frames")
            lines.append("    tracklets per class (poses):")
            lines += [f"      {k:<12} {v:>5,}  ({s['poses_per_class'][k]:,})"
                      for k, v in s["tracklets_per_class"].items()] or ["      (none)"]
    else:
        for name, s in summary["sequences"].items():
            ground = s["ground_point_fraction"]
            ground_text = "" if ground is None else f", ground points {ground:.1%}"
            lines.append(f"  sequence {name}: {s['frames']:,} frames "
                         f"({s['labelled_frames']:,} labelled{ground_text})")
            lines.append(f"    {_points_text(s['points_per_frame'])}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- commands


def _add_inspect(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--format", required=True, choices=FORMATS, help="dataset layout")
    parser.add_argument("--root", required=True, type=Path, help="dataset folder")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def _run_inspect(args: argparse.Namespace) -> int:
    summary = inspect_dataset(args.format, args.root)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0


@dataclass(frozen=True)
class Command:
    """A subcommand: its help line, how it adds its arguments, and how it runs."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


COMMANDS: dict[str, Command] = {
    "inspect": Command("summarise a dataset folder", _add_inspect, _run_inspect),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m gadet.datasets", description=__doc__.split("\n\n")[0]
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, command in COMMANDS.items():
        command.add_arguments(sub.add_parser(name, help=command.help, description=command.help))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (1 on malformed input, with ``path:line: message``)."""
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command].run(args)
    except (DataFormatError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
