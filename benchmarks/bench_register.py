"""Benchmark of the register stage: the full-size model onto the ~50K-vertex synthetic donor.

All three steps (landmark fit, dense parametric fit, Laplacian deformation) of the 11.5K-vertex
synthetic bilinear model onto the synthetic BFM-layout donor; target <= 15 s on this machine.
Side by side: trimesh's ``registration.nricp_amberg`` (Amberg et al. 2007, optimal-step
non-rigid ICP) from the same start (the step-1 landmark fit) with the same landmarks. Errors
are distances to the donor surface (the synthetic donor's true surface is itself), in mm. The
correspondence against a known truth is measured by ``bench_register_truth.py``.

Inputs: ``--bundle``, ``--donor`` and ``--landmarks-dir`` (``semantics/`` of ``femtools
synth``); when not given they are created in ``--work`` with ``femtools synth`` (default preset)
and ``femtools build-model --no-qa``.

Run::

    .venv/bin/python benchmarks/bench_register.py
    .venv/bin/python benchmarks/bench_register.py --bundle /tmp/fresh/out/model \\
        --donor /tmp/fresh/out/synthetic/BFM/01_MorphableModel.mat \\
        --landmarks-dir /tmp/fresh/out/synthetic/semantics
    .venv/bin/python benchmarks/bench_register.py --no-baseline
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _femtools(*args: str) -> None:
    exe = Path(sys.executable).with_name("femtools")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "femtools_cli.main"]
    subprocess.run(cmd + list(args), check=True)


def prepare(work: Path) -> tuple[Path, Path, Path]:
    """Create (once) the default synthetic data and model bundle in ``work``."""
    syn, bundle = work / "synthetic", work / "model"
    if not (syn / "BFM" / "01_MorphableModel.mat").is_file():
        _femtools("synth", str(syn))
    if not (bundle / "bilinear.json").is_file():
        _femtools("build-model", str(syn / "FaceWarehouse"), str(bundle), "--no-qa")
    return bundle, syn / "BFM" / "01_MorphableModel.mat", syn / "semantics"


def run_femtools(bundle: Path, donor: Path, lm_dir: Path, out: Path) -> dict:
    from femtools.registration.stage import RegisterOptions, register_stage

    t = time.perf_counter()
    r = register_stage(bundle, donor, out, RegisterOptions(render=False),
                       landmarks_model=lm_dir / "landmarks26_model.json",
                       landmarks_donor=lm_dir / "landmarks26_donor.json")
    wall = time.perf_counter() - t
    return {"result": r, "wall_s": wall, "steps_s": r.seconds["steps_total"],
            "seconds": {k: round(v, 3) for k, v in r.seconds.items()},
            "stats": {k: {m: round(v, 4) for m, v in s.items()} for k, s in r.distance_stats.items()},
            "iterations": {k: s.iterations for k, s in r.steps.items()}}


def run_trimesh(r, donor: Path, lm_dir: Path) -> dict:
    """nricp_amberg from femtools' step-1 mesh, with the same landmarks; its default schedule."""
    import trimesh
    from trimesh.registration import nricp_amberg

    from femtools.datasets.bfm import read_donor
    from femtools.geometry.surface import SurfaceQuery
    from femtools.landmarks import read_landmarks
    from femtools.model import load_bundle
    from femtools.registration.artifacts import read_register

    model = load_bundle(read_register(r.out_dir).bundle_dir)
    d = read_donor(donor)
    lm_m = read_landmarks(lm_dir / "landmarks26_model.json")
    lm_d = read_landmarks(lm_dir / "landmarks26_donor.json")
    order = [lm_d.index(n) for n in lm_m.names]
    src = trimesh.Trimesh(np.array(r.step1.V), np.array(model.faces), process=False)
    tgt = trimesh.Trimesh(np.array(d.shape_mean), np.array(d.F), process=False)
    t = time.perf_counter()
    V = nricp_amberg(src, tgt, source_landmarks=np.array(lm_m.vertices),
                     target_positions=d.shape_mean[lm_d.vertices[order]],
                     # its default 0.1 is in the mesh's units: femtools' 3 mm pair threshold instead
                     distance_threshold=3.0,
                     # closest points on the faces need the optional rtree package; without it
                     # the donor's vertices stand in, via cKDTree
                     use_faces=importlib.util.find_spec("rtree") is not None)
    wall = time.perf_counter() - t
    from femtools.geometry.stats import distance_stats

    dist = SurfaceQuery(d.shape_mean, d.F).closest_points(np.asarray(V)).distance
    return {"wall_s": wall, "stats": {m: round(v, 4) for m, v in distance_stats(dist).items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bundle", type=Path)
    ap.add_argument("--donor", type=Path)
    ap.add_argument("--landmarks-dir", type=Path)
    ap.add_argument("--work", type=Path, default=Path("/tmp/femtools_bench_register"))
    ap.add_argument("--no-baseline", action="store_true", help="skip trimesh nricp_amberg")
    a = ap.parse_args(argv)
    a.work.mkdir(parents=True, exist_ok=True)
    if a.bundle is None or a.donor is None or a.landmarks_dir is None:
        bundle, donor, lm_dir = prepare(a.work)
        bundle, donor, lm_dir = a.bundle or bundle, a.donor or donor, a.landmarks_dir or lm_dir
    else:
        bundle, donor, lm_dir = a.bundle, a.donor, a.landmarks_dir
    out = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
           "bundle": str(bundle), "donor": str(donor)}
    f = run_femtools(bundle, donor, lm_dir, a.work / "register")
    r = f.pop("result")
    out["n_model_vertices"] = int(r.step3.V.shape[0])
    out["femtools"] = f
    print(json.dumps(f, indent=2), flush=True)
    if not a.no_baseline:
        out["trimesh_nricp_amberg"] = run_trimesh(r, donor, lm_dir)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
