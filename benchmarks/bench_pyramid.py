"""Benchmark of the decimation pyramid (issue 4, section 6).

Usage: ``.venv/bin/python benchmarks/bench_pyramid.py [BUNDLE]`` (default /tmp/fresh/out/model).
Times decimation + maps (warm: imports and the first EGL/BVH set-up excluded), carrying and
saving, and compares pymeshlab vs fast-simplification at the same targets (time, Hausdorff on
the mean face, flipped faces).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(bundle: str = "/tmp/fresh/out/model") -> None:
    from femtools.model import load_bundle
    from femtools.pyramid import DecimateOptions, build_pyramid, decimate_stage, flipped_faces, surface_distance

    model = load_bundle(bundle)
    build_pyramid(model, (8000,), method="pymeshlab")  # warm imports (pymeshlab, igl, open3d)
    build_pyramid(model, (8000,), method="fast-simplification")
    levels = (8000, 4000, 2000)
    V, F = model.synthesize(model.mu_alpha, model.mu_beta), np.asarray(model.faces)
    print(f"model: {bundle}, {model.n_vertices} vertices, {len(F)} faces")
    for method in ("pymeshlab", "fast-simplification"):
        for chained in (True, False):
            t = time.perf_counter()
            p = build_pyramid(model, levels, method=method, chained=chained)
            total = time.perf_counter() - t
            cells = []
            for d in p.levels:
                sd = surface_distance(V, F, d.V, d.F)
                cells.append(f"{d.target}: {d.n_vertices} v, {d.seconds:.3f} s, H {sd.hausdorff:.3f} mm, "
                             f"mean {sd.mean:.4f} mm, flips {len(flipped_faces(d.V, d.F, V, F))}")
            print(f"{method:20s} chained={chained!s:5s} decimate {p.seconds['decimate']:.3f} s + maps "
                  f"{p.seconds['maps']:.3f} s = {total:.3f} s | " + " | ".join(cells))
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        r = decimate_stage(bundle, Path(tmp) / "out", DecimateOptions(levels=levels, render=False))
        print(f"stage (no render): {time.perf_counter() - t:.2f} s, seconds {r.seconds}")


if __name__ == "__main__":
    main(*sys.argv[1:])
