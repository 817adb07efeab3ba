"""Benchmark: UV unwrap + 21 texture maps (mean + 20 components) at 1024 x 1024 (target <= 10 s).

Usage::

    .venv/bin/python benchmarks/bench_uv.py [DONOR.mat] [--size 1024] [--components 20]

Default donor: the full-size synthetic one at /tmp/fresh/out/synthetic/BFM/01_MorphableModel.mat
(~50K vertices, 100K triangles). Times reading, LSCM unwrap (with the bijectivity certificate and
distortion), rasterisation (once) and baking all maps in memory, then the same maps written as
.npy/.png into a temporary directory.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

DEFAULT = "/tmp/fresh/out/synthetic/BFM/01_MorphableModel.mat"


def main() -> None:
    from femtools.atomic import save_npy
    from femtools.datasets.bfm import read_donor
    from femtools.uv.bake import bake_vertex_maps, rasterize, write_png
    from femtools.uv.unwrap import unwrap_disc

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("donor", nargs="?", default=DEFAULT)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--components", type=int, default=20)
    ap.add_argument("--method", default="lscm", choices=["lscm", "xatlas"])
    a = ap.parse_args()

    t = {}
    t0 = time.perf_counter()
    donor = read_donor(a.donor)
    t["read"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    lay = unwrap_disc(donor.shape_mean, donor.F, method=a.method)
    t["unwrap"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    R = rasterize(lay.uv, lay.faces, a.size, dilation_px=8)
    t["rasterize"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    tex = donor.tex_mean[lay.vertex_map]
    basis = np.asarray(donor.tex_basis)
    if lay.splits_vertices:
        basis = basis.reshape(donor.n_vertices, 3, -1)[lay.vertex_map].reshape(3 * len(lay.vertex_map), -1)
    maps = dict(bake_vertex_maps(R, tex, basis, components=a.components))
    t["bake"] = time.perf_counter() - t1
    t["uv + maps (in memory)"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        for name, img in maps.items():
            save_npy(Path(d) / f"texture_{name}.npy", img)
        write_png(Path(d) / "texture_mean.png", maps["mean"])
    t["write"] = time.perf_counter() - t1
    t["total"] = time.perf_counter() - t0

    print(f"machine: {platform.processor() or platform.machine()}, {platform.system()} {platform.release()}, "
          f"python {platform.python_version()}")
    print(f"donor: {donor.n_vertices} vertices, {len(donor.F)} faces; method {lay.method}; "
          f"bijective {lay.bijective} ({lay.n_flipped} flipped); conformal median "
          f"{lay.distortion['conformal']['median']:.4f}")
    print(f"maps: {len(maps)} at {a.size} x {a.size}; covered {R.covered.mean():.1%}, dilated "
          f"{R.dilated.sum()} px")
    for k, v in t.items():
        print(f"  {k:24s} {v:7.3f} s")
    print(f"target <= 10 s: {'PASS' if t['total'] <= 10 else 'FAIL'}")


if __name__ == "__main__":
    main()
