"""Benchmark: the model atlas on the pyramid levels (issue 21), carried as is against made one-to-one.

Usage::

    .venv/bin/python benchmarks/bench_level_atlas.py BUILD_DIR [--uv DIR] [--pyramid DIR] [--size 512]

``BUILD_DIR`` is a ``femtools build`` folder (its ``model``); ``--uv`` and ``--pyramid`` default to its
``uv`` and ``pyramid`` (a uv output with the model atlas and a pyramid decimated from it). For each level
the script lays out the level's atlas twice from the same chart choice:

* **carried**: steps 1-2 of :mod:`femtools.uv.level_uv` only (each face's chart, the full atlas's rows,
  the closest point on the chart for the corners it lacks), no repair;
* **level_atlas**: :func:`femtools.uv.level_uv.level_atlas` (the LSCM repair, the charts, the row moves).

It prints the one-to-one counts (flipped, degenerate, crossing boundary edges, overlapping raster
samples at 2048^2, max covering), the coverage and the conformal ratio, and the texel lookup error: the
distance from each level face's centroid to the full-resolution point whose texel (a ``--size`` position
map baked in the full atlas) its UV centroid reads, with the seconds of each and their ratio.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np


def quality(full, F, V, la, l2f, LF) -> dict:
    from femtools.uv.atlas import atlas_quality
    from femtools.uv.level_uv import lookup_error_mm

    q = atlas_quality(la, V[l2f], LF)
    e = lookup_error_mm(full, F, V, la, V[l2f], LF, size=ARGS.size)
    keys = ("n_flipped", "n_degenerate", "n_boundary_intersections", "n_overlap_pixels", "max_covering", "coverage",
            "conformal_median", "conformal_p95", "n_seam_edges", "n_uv_rows")
    out = {k: (round(q[k], 4) if isinstance(q[k], float) else q[k]) for k in keys}
    out.update({f"lookup_{k}": round(v, 3) for k, v in e.items() if k != "size_px"})
    return out


def carried(full, F, V, l2f, LF):
    """Steps 1-2 of the level atlas, no repair."""
    from femtools.uv import level_uv as L
    from femtools.uv.atlas import ModelAtlas, seam_edges

    chart, lookup, _ = L._face_charts(full, F, l2f[LF])
    uv, R, vm, _ = L._corner_rows(full, F, V, l2f, LF, chart, lookup, {})
    return ModelAtlas(uv=np.clip(uv, 0, 1), faces_uv=R, vertex_map=vm, chart=chart, seams=seam_edges(LF, R))


def main() -> None:
    global ARGS
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("build", type=Path)
    ap.add_argument("--uv", type=Path, default=None)
    ap.add_argument("--pyramid", type=Path, default=None)
    ap.add_argument("--size", type=int, default=512, help="position map for the lookup error, pixels per side")
    ARGS = ap.parse_args()
    from femtools.model import load_bundle
    from femtools.pyramid.artifacts import read_pyramid
    from femtools.uv.artifacts import read_model_uv
    from femtools.uv.level_uv import level_atlas

    model = load_bundle(ARGS.build / "model", mmap=True)
    F = np.asarray(model.faces)
    V = model.synthesize(model.mu_alpha, model.mu_beta)
    full = read_model_uv(ARGS.uv or ARGS.build / "uv", atlas=True)
    print(f"machine: {platform.machine()}, {platform.processor() or platform.system()}; build {ARGS.build}, "
          f"{model.n_vertices} v, {full.n_charts} charts")
    print(json.dumps({"level": "full", **quality(full, F, V, full, np.arange(model.n_vertices), F)}))
    for k, lv in sorted(read_pyramid(ARGS.pyramid or ARGS.build / "pyramid").levels.items(), reverse=True):
        l2f = lv.level_map().level_to_full
        LF = np.asarray(lv.model().faces)
        t0 = time.perf_counter()
        a0 = carried(full, F, V, l2f, LF)
        t1 = time.perf_counter()
        a1, info = level_atlas(full, F, l2f, LF, V)
        t2 = time.perf_counter()
        print(json.dumps({"level": k, "method": "carried", "seconds": round(t1 - t0, 2),
                          **quality(full, F, V, a0, l2f, LF)}))
        print(json.dumps({"level": k, "method": "level_atlas", "seconds": round(t2 - t1, 2), **info.to_dict(),
                          **quality(full, F, V, a1, l2f, LF)}))
        print(f"level {k}: level_atlas / carried seconds {(t2 - t1) / max(t1 - t0, 1e-9):.1f}x")


if __name__ == "__main__":
    main()
