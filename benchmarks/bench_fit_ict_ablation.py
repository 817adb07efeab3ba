"""Where the tangential vertex error of the ICT case comes from (issue 20): the frames of
``bench_fit_ict.py`` rendered again with one source of error removed at a time, fitted with the same
options, the vertex error (split into normal and tangential) beside the model's floor of each.

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_fit_ict_ablation.py [--work /tmp/femtools_bench_ict_fit]
        [--frames 6] [--seed 0] [--conditions base,lm_exact,depth_exact,exact,expr_in_span,...]
        [--try 'NAME:FLAT=VALUE;FLAT=VALUE'] [--oracle] [--no-default] [--tag _x] [--blas-threads 1]

The build is ``bench_fit_ict.py``'s (``ict_fit_case.ict_build`` in ``--work/build``, resumed); the frames
are rendered in memory (not written), from the same specs and seeds, per condition:

* ``base``: as ``bench_fit_ict.py`` (landmark noise 1.5 px, Kinect depth noise, quantisation, whole mm);
* ``lm_exact``: landmarks without noise (the jaw points still on the true silhouette);
* ``depth_exact``: depth without noise, quantisation or rounding (the sensor's holes kept);
* ``exact``: both;
* ``expr_in_span``: the held-out person with one of the model's training expressions
  (``ICT_EXPRESSIONS`` at weight 1) instead of the random raw blendshapes; ``expr_in_span_exact`` the
  same with exact landmarks and depth;
* ``in_model_exact``: a training identity of the build (its identity weights, seed 0) with a training
  expression, exact landmarks and depth: the floor is the model's truncation (50 of 59 identity
  directions) alone, so what is left is the fitter's own;
* ``textured``: the frame's albedo with fine detail (``ict_fit_case.textured_albedo``: fields of ~10 mm
  periods and freckles), base noise.

Fits: ``fit_frame(build, frame, FitOptions())`` (``default``) and each ``--try`` variant (flat
``FitOptions`` names, as ``bench_fit_ict.py``); ``--oracle``: the default fit's photometric stage run
again from its result with the frame's true albedo and light (:func:`oracle_refine`: what the colour
could give the geometry if the appearance were right). Errors over the full level's face region, pooled over
the frames, median (and p95) mm; the floor per condition is the truth projected onto the model
(known correspondence, rigid, ``bench_fit_ict.floor``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import _blas  # benchmarks/_blas.py, beside this script

CONDITIONS = ("base", "lm_exact", "depth_exact", "exact", "expr_in_span", "expr_in_span_exact", "in_model_exact",
              "textured")
#: the training expressions given to the frames of the in-span conditions, in frame order (repeating)
IN_SPAN = ("smile", "browsUp", "mouthPucker", "eyeBlink", "jawLeft", "cheekPuff", "mouthFunnel", "browDown")


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--work", default="/tmp/femtools_bench_ict_fit", help="cache folder of the build (bench_fit_ict.py's)")
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--conditions", default=",".join(CONDITIONS), help=f"of {', '.join(CONDITIONS)}")
    p.add_argument("--identities", type=int, default=60)
    p.add_argument("--expressions", type=int, default=29)
    p.add_argument("--tag", default="", help="suffix of the results file (--work/ablation_s<seed>_n<frames><tag>.json)")
    p.add_argument("--oracle", action="store_true",
                   help="also refine the default fit's last level photometrically with the frame's true albedo and light")
    p.add_argument("--no-default", action="store_true", help="fit only the --try variants")
    p.add_argument("--try", dest="tries", action="append", default=[],
                   help="an extra variant NAME:FLAT=VALUE;FLAT=VALUE of flat FitOptions names (as fit --set)")
    _blas.add_option(p)
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
_blas.limit(ARGS)
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402


def condition_face(ict, spec, condition: str, n_identities: int) -> np.ndarray | None:
    """``(n, 3)`` mm of the condition's face (model axes), or None for the spec's own."""
    from femtools.datasets.ict import ICT_EXPRESSIONS

    if not condition.startswith(("expr_in_span", "in_model")):
        return None
    parts = dict(ICT_EXPRESSIONS)[IN_SPAN[spec.index % len(IN_SPAN)]]
    index = {s: i for i, s in enumerate(ict.expression_names)}
    P = len(ict.identity_modes)
    if condition.startswith("in_model"):
        # write_ict_as_facewarehouse's weights: identity 0 the neutral, then rows of N(0, 1) of seed 0
        w = np.random.default_rng(0).standard_normal((n_identities - 1, P))[(spec.index * 7) % (n_identities - 1)]
    else:
        w = np.random.default_rng([spec.person_seed, 11]).standard_normal(P)
    V = ict.neutral + np.tensordot(w, ict.identity_modes.astype(np.float64), axes=1)
    for p in parts:
        V = V + ict.expression_modes[index[p]].astype(np.float64)
    return V


def render_condition(renderer, ict, spec, condition: str, seed: int, n_identities: int) -> dict:
    from ict_fit_case import textured_albedo

    o0 = renderer.options
    exact_lm = condition in ("lm_exact", "exact", "expr_in_span_exact", "in_model_exact")
    exact_depth = condition in ("depth_exact", "exact", "expr_in_span_exact", "in_model_exact")
    renderer.options = replace(o0, landmarks=replace(o0.landmarks, noise_px=0.0)) if exact_lm else o0
    try:
        V = condition_face(ict, spec, condition, n_identities)
        A = None
        if condition == "textured":
            from ict_fit_case import held_out_face

            A = textured_albedo(held_out_face(ict, spec), renderer.landmarks68, spec.person_seed)
        return renderer.render(spec, seed=seed, vertices=V, albedo=A, exact_depth=exact_depth)
    finally:
        renderer.options = o0


def oracle_refine(build, frame, start, truth: dict):
    """The default fit's stage 5 run again on its last level, from ``start`` (a FitResult), with the
    frame's true per-vertex albedo and SH light instead of the fitted ones: what the colour term
    gives the geometry when the appearance is right (the model's albedo span cannot hold the frame's)."""
    from femtools.fitting.fit import FitOptions, _landmark_core
    from femtools.fitting.photometric import refine_photometric

    o = FitOptions()
    level = build.level(o.schedule(build, frame.color_camera.width)[-1][0])
    A = np.asarray(truth["albedo"], np.float64)[level.level_to_full]
    lmc = _landmark_core(build.full, level) if o.landmarks_from_full else None
    st = refine_photometric(level, frame, start, A, np.asarray(truth["sh"], np.float64), o.photometric, terms=o.terms,
                            landmark_core=lmc)
    return st


def main(a) -> int:
    from bench_fit_ict import floor, variant_options
    from ict_fit_case import ICT_NPZ, IctFrameRenderer, VertexErrorSplit, frame_specs, ict_build, surface_distance, vertex_error_split

    from femtools.datasets.ict import load_ict
    from femtools.errors import OptionsError
    from femtools.fitting.build import load_fit_build
    from femtools.fitting.fit import FitOptions, fit_frame

    if not ICT_NPZ.is_file():
        print(f"ICT-FaceKit light model absent: {ICT_NPZ}", file=sys.stderr)
        return 2
    conditions = [c.strip() for c in a.conditions.split(",") if c.strip()]
    bad = [c for c in conditions if c not in CONDITIONS]
    if bad:
        print(f"unknown condition(s) {', '.join(bad)}; choose from {', '.join(CONDITIONS)}", file=sys.stderr)
        return 2
    try:
        options = ({} if a.no_default else {"default": FitOptions()}) | variant_options(a.tries)
    except OptionsError as e:
        print(f"bench_fit_ict_ablation: {e}", file=sys.stderr)
        return 2
    if not options:
        print("bench_fit_ict_ablation: nothing to fit (--no-default without --try)", file=sys.stderr)
        return 2
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores (shared with other jobs), python "
          f"{platform.python_version()}, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")
    build = load_fit_build(ict_build(Path(a.work), n_identities=a.identities, n_expressions=a.expressions))
    full = build.full
    region = np.asarray(full.face_region)
    ict = load_ict(ICT_NPZ)
    renderer = IctFrameRenderer(ict, full.semantics)
    specs = frame_specs(ict, a.frames, seed=a.seed)
    names = list(options) + (["oracle albedo"] if a.oracle else []) + ["model floor"]
    out = {}
    for c in conditions:
        acc = {v: {"split": [], "p2s": [], "sec": [], "ok": 0} for v in names}
        for spec in specs:
            r = render_condition(renderer, ict, spec, c, a.seed, a.identities)
            V_true, F = r["vertices"], r["faces"]
            fits, results = {}, {}
            for v, o in options.items():
                t = time.perf_counter()
                res = results[v] = fit_frame(build, r["frame"], o)
                fits[v] = (res.vertices(full.model)[region], time.perf_counter() - t, res.status == "converged")
            if a.oracle:
                t = time.perf_counter()
                start = results["default"] if "default" in options else fit_frame(build, r["frame"], FitOptions())
                st = oracle_refine(build, r["frame"], start, r)
                P = full.model.synthesize(st.alpha, st.beta)[region] @ st.R.T + st.t
                fits["oracle albedo"] = (P, time.perf_counter() - t, bool(st.converged))
            fits["model floor"] = (floor(full.model, V_true, region), 0.0, True)
            for v, (P, sec, ok) in fits.items():
                acc[v]["split"].append(vertex_error_split(P, V_true, F, region))
                acc[v]["p2s"].append(surface_distance(P, V_true, F))
                acc[v]["sec"].append(sec)
                acc[v]["ok"] += int(ok)
        out[c] = {}
        for v, r in acc.items():
            sp = VertexErrorSplit.pooled(r["split"])
            p2s = np.concatenate(r["p2s"])
            out[c][v] = {k: [float(np.median(x)), float(np.percentile(x, 95))] for k, x in
                         (("v2v", sp.total), ("normal", sp.normal), ("tangential", sp.tangential), ("p2s", p2s))}
            out[c][v]["converged"] = r["ok"]
            out[c][v]["seconds_median"] = float(np.median(r["sec"]))
        line = ", ".join(f"{v} {out[c][v]['v2v'][0]:.3f}" for v in names)
        print(f"  {c}: vertex median {line}", flush=True)

    print(f"\nVertex error over the face region ({int(region.sum())} vertices), pooled over {len(specs)} frames, "
          f"median / p95 mm; 'gap' = fit v2v median - floor v2v median")
    print(f"{'condition':>19} {'variant':>16} {'v2v':>13} {'normal':>13} {'tangential':>13} {'p2s':>13} {'gap':>6} conv")
    for c, rows in out.items():
        fl = rows["model floor"]["v2v"][0]
        for v, sm in rows.items():
            print(f"{c:>19} {v:>16} " + " ".join(f"{sm[k][0]:6.2f} /{sm[k][1]:5.2f}" for k in
                                                ("v2v", "normal", "tangential", "p2s"))
                  + f" {sm['v2v'][0] - fl:6.2f} {sm['converged'] if v != 'model floor' else '':>3}")
    res = Path(a.work) / f"ablation_s{a.seed}_n{a.frames}{a.tag}.json"
    res.write_text(json.dumps(out, indent=1))
    print(f"results: {res}")
    return 0


if __name__ == "__main__":
    sys.exit(main(ARGS))
