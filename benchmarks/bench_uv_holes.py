"""Benchmark: unwrapping donors with holes (open eyes, mouth): free rims vs virtual fill vs fill + repair.

Usage (from the project root)::

    .venv/bin/python benchmarks/bench_uv_holes.py [--synth-dir out/synthetic] [--ict ../shared/data/ict_facekit/ict_face_light.npz]

Donors: the synthetic default's donor (a disc) and the same with elliptic holes cut at its eye and
mouth landmarks; the ICT face area (open eyes and mouth of its own) and the same isotropically
remeshed to ~57K vertices with pymeshlab (as in issue 11). For each: the distortion (conformal
s1/s2, area ratio) and the bijectivity certificate of LSCM of the virtually filled disc, LSCM with
free hole rims (the default, without its repair) and the default (free rims, repaired on the filled
disc when LSCM folds), and the time of each (the unwrap with its certificate and distortion).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np


def filled_lscm(V, F):
    """LSCM of the virtually filled disc (fill dropped afterwards), for comparison with free rims."""
    from femtools.uv.quality import certificate, distortion_stats
    from femtools.uv.solvers import lscm, normalise, upright
    from femtools.uv.topology import donor_topology, fill_holes

    topo = donor_topology(V, F)
    filled = fill_holes(V, F, topo.holes)
    uv = normalise(upright(lscm(filled.V, filled.F, topo.outer), filled.V)[: len(V)])
    flipped, crossings, cover = certificate(uv, F)
    return {"flipped": flipped, "crossings": crossings, "cover": cover, "distortion": distortion_stats(V, uv, F),
            "solver": "lscm of the filled disc"}


def row(label, fn):
    t = time.perf_counter()
    r = fn()
    dt = time.perf_counter() - t
    if not isinstance(r, dict):
        r = {"flipped": r.n_flipped, "crossings": r.n_boundary_intersections, "cover": r.max_covering,
             "distortion": r.distortion, "solver": r.solver}
    c, a = r["distortion"]["conformal"], r["distortion"]["area"]
    bij = r["flipped"] == 0 and r["crossings"] == 0 and r["cover"] <= 1
    print(f"| {label} | {r['solver']} | {c['median']:.4f} | {c['p95']:.3f} | {c['max']:.1f} | {a['p95']:.2f} | "
          f"{r['flipped']} / {r['crossings']} / {r['cover']} | {'yes' if bij else 'NO'} | {dt:.2f} |", flush=True)


def cases(a):
    from femtools.datasets.bfm import read_donor

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/ helpers that cut the holes
    from femtools.landmarks import read_landmarks
    from femtools.synth.artifacts import read_synth

    s = read_synth(a.synth_dir)
    donor = read_donor(s.donor)
    yield "synthetic disc", donor.shape_mean, np.asarray(donor.F)
    from tests.test_build_open_donor import open_eyes_and_mouth

    cut, _ = open_eyes_and_mouth(donor, read_landmarks(s.landmarks_donor))
    yield "synthetic, eyes + mouth cut", cut.shape_mean, np.asarray(cut.F)
    if a.ict and Path(a.ict).is_file():
        from tests.test_build_open_donor import _ict_donor

        ict, _ = _ict_donor(a.ict)
        yield "ICT face area", ict.shape_mean, np.asarray(ict.F)
        import pymeshlab

        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(ict.shape_mean, np.ascontiguousarray(ict.F)))
        ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PureValue(a.remesh_mm), iterations=5)
        m = ms.current_mesh()
        yield (f"ICT face, remeshed {a.remesh_mm} mm", np.asarray(m.vertex_matrix(), dtype=np.float64),
               np.asarray(m.face_matrix(), dtype=np.int64))


def main() -> None:
    from femtools.geometry.topology import mesh_stats
    from femtools.uv.unwrap import unwrap_disc

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--synth-dir", default="out/synthetic")
    ap.add_argument("--ict", default="../shared/data/ict_facekit/ict_face_light.npz")
    ap.add_argument("--remesh-mm", type=float, default=1.3)
    a = ap.parse_args()
    print(f"machine: {platform.machine()}, {platform.system()} {platform.release()}, python {platform.python_version()}")
    print("| donor | solver | conformal median | p95 | max | area p95 | flipped / crossings / max cover | bijective | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, V, F in cases(a):
        st = mesh_stats(V, F)
        label = f"{label} ({len(V)} v, {st.n_boundary_loops} loops)"
        if st.n_boundary_loops > 1:
            row(label, lambda: filled_lscm(V, F))
        row(label + ", no repair", lambda: unwrap_disc(V, F, repair=False))
        row(label, lambda: unwrap_disc(V, F))


if __name__ == "__main__":
    main()
