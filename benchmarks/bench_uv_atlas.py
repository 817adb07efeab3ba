"""Benchmark: the model atlas (issue 21) before and after, on a build's uv inputs.

Usage::

    .venv/bin/python benchmarks/bench_uv_atlas.py BUILD_DIR [--out DIR] [--levels 8000,4000,2000]

``BUILD_DIR`` is a ``femtools build`` folder (its ``transfer``, ``model`` and the donor its uv stage
recorded). Runs the uv stage twice into ``--out`` (default: a temporary folder) with the build's uv
options and no report: ``atlas=False`` (the donor-mapped UVs, as before issue 21) and ``atlas=True``.
Prints, for each, the model UVs' flipped / degenerate triangles, boundary crossings and overlapping
raster samples (2048^2), the charts and seams, and the seconds of the atlas, rasterize and bake steps
(the ratio after / before of rasterize + bake is the bake's cost of the atlas). With ``--levels`` the
pyramid is decimated from each and its levels' UVs counted the same way.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
from pathlib import Path

import numpy as np


def counts(uv, R) -> dict:
    from femtools.uv.atlas import MIN_ATLAS_AREA, overlap_faces
    from femtools.uv.quality import boundary_half_edges, crossing_counts, signed_uv_areas

    area = signed_uv_areas(uv, R)
    E, _ = boundary_half_edges(R)
    return {"flipped": int((area < -MIN_ATLAS_AREA).sum()), "degenerate": int((np.abs(area) <= MIN_ATLAS_AREA).sum()),
            "crossings": int(crossing_counts(uv, E).sum()) // 2, "overlap_px": overlap_faces(uv, R, 2048)[1]}


def run(build: Path, out: Path, atlas: bool, levels) -> dict:
    from femtools.uv.artifacts import read_model_uv
    from femtools.uv.stage import UVOptions, uv_stage

    rec = json.loads((build / "uv" / "options.json").read_text())
    opts = {k: tuple(v) if isinstance(v, list) else v for k, v in rec["options"].items()}
    opts.update(render=False, atlas=atlas)
    r = uv_stage(rec["inputs"]["donor"]["path"], build / "transfer", out / "uv", UVOptions(**opts))
    a = read_model_uv(out / "uv", atlas=True)
    res = {"atlas": atlas, **counts(a.uv, a.faces_uv), "charts": a.n_charts, "seam_edges": int(len(a.seams)),
           "uv_rows": len(a.uv), "donor_scale": round(a.donor_scale, 4),
           "seconds": {k: r.seconds[k] for k in ("atlas", "rasterize", "bake") if k in r.seconds},
           "roundtrip_p99": round(r.roundtrip["p99"], 4)}
    if levels:
        from femtools.pyramid.artifacts import read_pyramid
        from femtools.pyramid.stage import DecimateOptions, decimate_stage

        decimate_stage(build / "model", out / "pyramid", DecimateOptions(levels=tuple(levels), render=False),
                       uv_dir=out / "uv")
        res["levels"] = {}
        for k, lv in read_pyramid(out / "pyramid").levels.items():
            la = lv.model_uv(atlas=True)
            res["levels"][k] = counts(la.uv, la.faces_uv)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("build", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--levels", default="", help="pyramid levels to decimate and count, e.g. 8000,4000,2000")
    a = ap.parse_args()
    levels = [int(x) for x in a.levels.split(",") if x]
    print(f"machine: {platform.machine()}, {platform.processor() or platform.system()}; build {a.build}")
    with tempfile.TemporaryDirectory() as tmp:
        root = a.out or Path(tmp)
        rows = [run(a.build, root / name, flag, levels) for name, flag in (("before", False), ("after", True))]
    for r in rows:
        print(json.dumps(r))
    b, f = rows[0]["seconds"], rows[1]["seconds"]
    ratio = (f["rasterize"] + f["bake"]) / max(b["rasterize"] + b["bake"], 1e-9)
    print(f"rasterize + bake after / before: {ratio:.2f}x; atlas step {f.get('atlas', 0):.2f} s")


if __name__ == "__main__":
    main()
