#!/usr/bin/env python
"""Derive the synthetic world's KITTI size and parking-gap tables from the real training labels.

Usage: ``.venv/bin/python bench/derive_kitti_sizes.py [--tarball PATH] [--out PATH]
[--gaps-out PATH]``

Reads every ``training/label_2/*.txt`` of ``kitti_object_training_labels_calib.tar.gz`` (in the
sample data folder, ``GADET_SAMPLE_DATA`` or ``../shared/data``), sorted by name, and writes
``gadet/datasets/synthetic/kitti_sizes.npz`` (:mod:`gadet.datasets.synthetic.kitti_sizes`) and
``kitti_gaps.npz`` (:mod:`gadet.datasets.synthetic.kitti_gaps`). Prints each class's count and
median ``(l, w, h)``, and the gaps' count and percentiles.
"""

from __future__ import annotations

import argparse
import tarfile
from pathlib import Path

from gadet.datasets.synthetic.kitti_gaps import GAP_TABLE_PATH, derive_gap_table, save_gap_table
from gadet.datasets.synthetic.kitti_sizes import TABLE_PATH, derive_size_table, save_size_table
from pipelines import chain

SAMPLE_DATA = chain.sample_data()


def tar_label_files(tarball: Path) -> list[tuple[str, str]]:
    """``(member name, text)`` of every ``label_2/*.txt`` in the tarball, sorted by file name."""
    out = []
    with tarfile.open(tarball) as tar:
        for m in tar.getmembers():
            if m.isfile() and "/label_2/" in m.name and m.name.endswith(".txt"):
                out.append((m.name, tar.extractfile(m).read().decode()))
    return sorted(out, key=lambda item: Path(item[0]).name)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tarball", type=Path,
                   default=SAMPLE_DATA / "kitti_object_training_labels_calib.tar.gz")
    p.add_argument("--out", type=Path, default=TABLE_PATH)
    p.add_argument("--gaps-out", type=Path, default=GAP_TABLE_PATH)
    args = p.parse_args(argv)
    files = tar_label_files(args.tarball)
    table = derive_size_table(files)
    save_size_table(table, args.out)
    print(f"{len(files)} label files -> {args.out} ({args.out.stat().st_size:,} bytes)")
    for name, n, med, rows in zip(table.names, table.counts, table.medians_m, table.rows_cm,
                                  strict=True):
        print(f"{name:<11} {n:>6} labels, {len(rows):>5} rows, median l w h = "
              f"{med[0]:.2f} {med[1]:.2f} {med[2]:.2f} m")
    gaps = derive_gap_table(files)
    save_gap_table(gaps, args.gaps_out)
    q = gaps.quantiles_m
    print(f"{gaps.count} gaps between neighbours in a row -> {args.gaps_out}; percentiles "
          f"5/25/50/75/95: {q[5]:.2f} {q[25]:.2f} {q[50]:.2f} {q[75]:.2f} {q[95]:.2f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
