"""Benchmark of the register stage on issue 11's known-truth ICT cases, with trimesh side by side.

The cases (``tests/registration_cases.py``, test code: femtools cannot know the truth on real
data) are made once in ``--work``: a model from 25 ICT-FaceKit identities x 15 expressions in
FaceWarehouse layout; donors = a new ICT person drawn from all 100 identity modes, moved 12
degrees and 20 mm, isotropically remeshed with pymeshlab, written as BFM 2009 (micrometres,
BFM winding), eyes and mouth open, with the 68 iBUG landmarks (the donor's snapped to its
nearest vertex). Cases: ``57k`` (2.0 mm edges over the whole region, ~55K vertices), ``15k``
(3.8 mm) and ``face57k`` (2.0 mm, cropped to the ICT face area: the donor covers less than the
model).

Per case it prints the time of each step, the distance to the donor surface and the
correspondence error (|registered - true|: mean / median / p95, tangential / normal, interior /
near the boundary / landmarks, and over the kit's narrow face area) of femtools' three steps, and of trimesh's
``registration.nricp_amberg`` (Amberg et al. 2007) on the same pair from the same start (femtools'
step-1 mesh) with the same landmarks, its distance threshold set to femtools' 3 mm (its default
0.1 is in the mesh's units and would reject nearly every pair of a mm mesh). ``--variants``
also runs the option variants measured for issue 11 (the issue's step 3 and each measure alone).

Run::

    .venv/bin/python benchmarks/bench_register_truth.py                  # 57k, femtools + trimesh
    .venv/bin/python benchmarks/bench_register_truth.py --cases 15k face57k --variants --no-baseline
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

CASES = {"57k": {"target_mm": 2.0}, "15k": {"target_mm": 3.8}, "face57k": {"target_mm": 2.0, "crop": "face"}}


def variants() -> dict:
    """Option variants of issue 11 (``default`` is the shipped one)."""
    from femtools.registration.dense import DenseFitOptions
    from femtools.registration.laplacian import LaplacianOptions
    from femtools.registration.stage import RegisterOptions

    issue_lap = dict(stiffness=(10.0, 3.0, 1.0, 0.3, 0.1, 0.03), landmark_weight=0.0, reject_boundary=False)
    issue_dense = dict(landmark_weight=0.0, reject_boundary=False)
    return {
        "default": RegisterOptions(render=False),
        "issue 11 (before)": RegisterOptions(render=False, dense=DenseFitOptions(**issue_dense),
                                             laplacian=LaplacianOptions(**issue_lap)),
        "+ stiff start only": RegisterOptions(render=False, dense=DenseFitOptions(**issue_dense),
                                              laplacian=LaplacianOptions(landmark_weight=0.0, reject_boundary=False)),
        "no landmarks in steps 2-3": RegisterOptions(render=False, dense=DenseFitOptions(landmark_weight=0.0),
                                                     laplacian=LaplacianOptions(landmark_weight=0.0)),
        "no boundary rejection": RegisterOptions(render=False, dense=DenseFitOptions(reject_boundary=False),
                                                 laplacian=LaplacianOptions(reject_boundary=False)),
        "step 2 free expression": RegisterOptions(render=False, dense=DenseFitOptions(free_expression=True)),
        "step 3 x10 stiffer start": RegisterOptions(render=False, laplacian=LaplacianOptions(
            stiffness=(10000.0, 1000.0, 100.0, 10.0, 1.0, 0.1, 0.03))),
    }


def _corr(q) -> dict:
    from registration_cases import ICT_NARROW_FACE

    s = q.summary()["regions"]
    a = s["all"]
    inner = q.error[:ICT_NARROW_FACE]  # the kit's narrow face area: eyes, nose, mouth, cheeks
    return {"mean": a["mean"], "median": a["median"], "p95": a["p95"], "tangential": a["tangential_mean"],
            "normal": a["normal_mean"], "interior": s["interior"]["mean"], "near_boundary": s["near_boundary"]["mean"],
            "landmarks": s["landmarks"]["mean"], "narrow_face_mean": float(np.nanmean(inner)),
            "narrow_face_p95": float(np.nanpercentile(inner, 95))}


def _round(d, k=3):
    return {key: (round(v, k) if isinstance(v, float) else v) for key, v in d.items()}


def run_femtools(case, out: Path, options) -> dict:
    from femtools.registration.stage import register_stage

    t = time.perf_counter()
    r = register_stage(case.bundle, case.donor, out, options, truth_vertices=case.truth, **case.landmark_kwargs())
    wall = time.perf_counter() - t
    has = np.isfinite(case.truth[:, 0])
    res = {"wall_s": round(wall, 2), "steps_s": round(r.seconds["steps_total"], 2),
           "seconds": {k: round(r.seconds[k], 2) for k in ("landmarks", "dense", "laplacian")}, "steps": {}}
    for name in ("landmarks", "dense", "laplacian"):
        d = r.steps[name].per_vertex_distance_mm
        res["steps"][name] = {"surface_mean": round(float(np.mean(d[has])), 4),
                              "correspondence": _round(_corr(r.correspondence[name]))}
    return res, r


def run_trimesh(case, r) -> dict:
    import importlib.util

    import trimesh
    from trimesh.registration import nricp_amberg

    from femtools.datasets.bfm import read_donor
    from femtools.geometry.surface import SurfaceQuery
    from femtools.landmarks import read_landmarks
    from femtools.model import load_bundle
    from femtools.registration.quality import correspondence_quality

    model = load_bundle(case.bundle)
    donor = read_donor(case.donor)
    lm_m, lm_d = read_landmarks(case.landmarks_model), read_landmarks(case.landmarks_donor)
    order = [lm_d.index(n) for n in lm_m.names]
    src = trimesh.Trimesh(np.array(r.step1.V), np.array(model.faces), process=False)
    tgt = trimesh.Trimesh(np.array(donor.shape_mean), np.array(donor.F), process=False)
    use_faces = importlib.util.find_spec("rtree") is not None
    t = time.perf_counter()
    V = np.asarray(nricp_amberg(src, tgt, source_landmarks=np.array(lm_m.vertices),
                                target_positions=donor.shape_mean[lm_d.vertices[order]],
                                distance_threshold=3.0, use_faces=use_faces))
    wall = time.perf_counter() - t
    has = np.isfinite(case.truth[:, 0])
    d = SurfaceQuery(donor.shape_mean, donor.F).closest_points(V).distance
    q = correspondence_quality(V, case.truth, model.faces, landmarks=lm_m.vertices)
    return {"wall_s": round(wall, 2), "use_faces": use_faces, "surface_mean": round(float(d[has].mean()), 4),
            "correspondence": _round(_corr(q))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/femtools_bench_register_truth"))
    ap.add_argument("--cases", nargs="+", default=["57k"], choices=sorted(CASES))
    ap.add_argument("--variants", action="store_true", help="also run the option variants of issue 11")
    ap.add_argument("--no-baseline", action="store_true", help="skip trimesh nricp_amberg")
    a = ap.parse_args(argv)
    import registration_cases as rc

    if not rc.ICT.is_file():
        print(f"ICT-FaceKit light model absent: {rc.ICT}", file=sys.stderr)
        return 2
    a.work.mkdir(parents=True, exist_ok=True)
    model = rc.ict_model(a.work)
    out = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
           "work": str(a.work), "cases": {}}
    for name in a.cases:
        spec = CASES[name]
        case = rc.ict_case(a.work, target_mm=spec["target_mm"], model=model,
                           crop=rc.ICT_FACE_AREA if spec.get("crop") == "face" else None)
        entry = {"donor_vertices": case.info["donor_vertices"], "model_vertices": int(len(case.truth)),
                 "with_truth": case.info["model_vertices_with_truth"], "landmark_snap_mm": round(case.info["landmark_snap_mm"], 3)}
        todo = variants() if a.variants else {"default": variants()["default"]}
        for vname, options in todo.items():
            res, r = run_femtools(case, a.work / "register" / name / vname.replace(" ", "_"), options)
            entry[f"femtools {vname}"] = res
            print(json.dumps({name: {vname: res}}), flush=True)
            if vname == "default" and not a.no_baseline:
                entry["trimesh nricp_amberg"] = run_trimesh(case, r)
                print(json.dumps({name: {"trimesh": entry["trimesh nricp_amberg"]}}), flush=True)
        out["cases"][name] = entry
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
