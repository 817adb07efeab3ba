"""Benchmark of the main job: ``femtools build`` on the full synthetic default, from nothing.

Prints the wall time of every stage and the total (target: <= 60 s on the 2-core machine), then
the time of a second, resumed build in which every stage is skipped.

Run::

    .venv/bin/python benchmarks/bench_build.py [--out DIR] [--preset default|small]
"""

from __future__ import annotations

import argparse
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from femtools.pipeline import PipelineOptions, run_pipeline


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="build folder (default: a fresh temp dir, removed)")
    ap.add_argument("--preset", choices=("default", "small"), default="default")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="femtools_bench_build_")) / "build"
    if out.exists():
        shutil.rmtree(out)
    print(f"machine: {platform.machine()}, {__import__('os').cpu_count()} cores, numpy {np.__version__}, "
          f"python {platform.python_version()}")
    t = time.perf_counter()
    r = run_pipeline(out, PipelineOptions(preset=args.preset))
    total = time.perf_counter() - t
    for s in r.stages:
        print(f"  {s.name:12s} {s.status:8s} {s.seconds:7.2f} s")
    print(f"build from nothing: {total:.1f} s (target <= 60 s: {'met' if total <= 60 else 'NOT met'})")
    t = time.perf_counter()
    again = run_pipeline(out, PipelineOptions(preset=args.preset))
    print(f"resumed build, {sum(s.status == 'skipped' for s in again.stages)} of {len(again.stages)} "
          f"stages skipped: {time.perf_counter() - t:.1f} s")
    if args.out is None:
        shutil.rmtree(out.parent, ignore_errors=True)


if __name__ == "__main__":
    main()
