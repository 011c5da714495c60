#!/usr/bin/env python
"""Run every benchmark under bench/ in turn (``make bench``).

Each ``bench/bench_<name>.py`` exposes ``main()`` and writes ``bench/results/<name>.json``;
``bench/ablation.py`` trains the surface and plane variants and writes
``bench/results/ablation.json``. The recorded figures are gathered by hand in BENCHMARKS.md.

Usage: ``python bench/run_all.py [--only NAME ...] [--skip-ablation]``
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=None, help="benchmark names, e.g. ground")
    parser.add_argument("--skip-ablation", action="store_true")
    args = parser.parse_args(argv)

    scripts = sorted(BENCH_DIR.glob("bench_*.py"))
    if not args.skip_ablation and (BENCH_DIR / "ablation.py").exists():
        scripts.append(BENCH_DIR / "ablation.py")
    failed = []
    for script in scripts:
        name = script.stem.removeprefix("bench_")
        if args.only is not None and name not in args.only:
            continue
        print(f"== {script.name}", flush=True)
        start = time.perf_counter()
        try:
            # Each script parses its own argv; give it none.
            saved, sys.argv = sys.argv, [str(script)]
            try:
                _load(script).main()
            finally:
                sys.argv = saved
        except Exception as exc:  # one broken benchmark must not hide the others
            print(f"   FAILED: {type(exc).__name__}: {exc}", flush=True)
            failed.append(script.name)
        print(f"   {time.perf_counter() - start:.1f} s", flush=True)
    if failed:
        print("failed:", ", ".join(failed))
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
