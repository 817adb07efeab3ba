"""Identity from one frame against several (issue 20): held-out ICT persons, each seen in K frames
(the poses and random raw-blendshape expressions of ``bench_fit_ict.py``'s frames, one person for
all K), on the ICT build of ``bench_fit_ict.py``.

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_fit_ict_identity.py [--work /tmp/femtools_bench_ict_fit]
        [--persons 3] [--frames 5] [--level 4000] [--blas-threads 1]

Per person (``person_seed`` 3000 + p; frames rendered in memory, ``ict_fit_case.IctFrameRenderer``):

* ``one frame (fit_frame)``: each frame fitted alone by the whole default fit (``fit_frame``, stages
  1-5), its identity taken; the median over the K frames' errors;
* ``one frame (stage 1)``: each frame alone by the keyframe solver with K = 1 (landmarks, contours,
  depth and priors on ``--level``: the keyframe solver's own start);
* ``mean of one-frame identities``: the mean ``alpha`` of the K ``fit_frame`` fits;
* ``K keyframes``: ``femtools.tracking.keyframes.fit_identity_keyframes`` on all K frames (one shared
  ``alpha``, a pose and ``beta`` each; ``TrackOptions()`` otherwise);
* ``model floor``: the true neutral projected onto the model (known correspondence, rigid).

Also printed: each frame's posed vertex error (its fitted pose and expression with that identity)
against the frame's true posed mesh, for the one-frame fits and the keyframe fit's keyframes.

Identity error: the neutral-expression mesh ``S(alpha, U_exp[0])`` against the person's true neutral
(``ict_fit_case.held_out_face`` without expression) over the full level's face region, after the
best rigid motion (Kabsch, known correspondence: the model's axes are not ICT's), per vertex, split
into normal and tangential (``ict_fit_case.vertex_error_split``); median / p95 mm pooled over persons.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import _blas  # benchmarks/_blas.py, beside this script


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--work", default="/tmp/femtools_bench_ict_fit", help="cache folder of the build (bench_fit_ict.py's)")
    p.add_argument("--persons", type=int, default=3)
    p.add_argument("--frames", type=int, default=5, help="K, frames per person")
    p.add_argument("--level", default="4000", help="pyramid level of the keyframe solver (the one-frame fit's last)")
    p.add_argument("--identities", type=int, default=60)
    p.add_argument("--expressions", type=int, default=29)
    _blas.add_option(p)
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
_blas.limit(ARGS)
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402


def kabsch(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``P`` moved by the rotation and translation that best map it onto ``Q`` (both ``(k, 3)``)."""
    mp, mq = P.mean(axis=0), Q.mean(axis=0)
    U, _s, Vt = np.linalg.svd((P - mp).T @ (Q - mq))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return (P - mp) @ (U @ D @ Vt) + mq


def main(a) -> int:
    import ict_fit_case as case
    from bench_fit_ict import floor
    from ict_fit_case import VertexErrorSplit, vertex_error_split

    from femtools.datasets.ict import load_ict
    from femtools.fitting.build import load_fit_build
    from femtools.fitting.fit import FitOptions, fit_frame
    from femtools.tracking.keyframes import fit_identity_keyframes
    from femtools.tracking.options import TrackOptions

    if not case.ICT_NPZ.is_file():
        print(f"ICT-FaceKit light model absent: {case.ICT_NPZ}", file=sys.stderr)
        return 2
    if a.frames < 2 or a.persons < 1:
        print("bench_fit_ict_identity: --frames must be >= 2 and --persons >= 1", file=sys.stderr)
        return 2
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores (shared with other jobs), python "
          f"{platform.python_version()}, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")
    build = load_fit_build(case.ict_build(Path(a.work), n_identities=a.identities, n_expressions=a.expressions))
    full = build.full
    level = build.level(a.level)
    m = full.model
    region = np.asarray(full.face_region)
    rows = np.flatnonzero(region)
    ict = load_ict(case.ICT_NPZ)
    renderer = case.IctFrameRenderer(ict, full.semantics)
    F = renderer.F
    n0 = m.U_exp[0]
    track = TrackOptions()
    names = ("one frame (fit_frame)", "one frame (stage 1)", "mean of one-frame identities",
             f"K = {a.frames} keyframes", "model floor")
    acc = {k: [] for k in names}
    secs = {k: [] for k in names}

    posed = {k: [] for k in names}

    def keyframe_posed(ident, k, V_true):
        """The keyframe fit's posed mesh of keyframe ``k`` against the frame's true posed mesh."""
        P = m.synthesize(ident.alpha, ident.beta[k])[rows] @ np.asarray(ident.R[k]).T + ident.t[k]
        return vertex_error_split(P, V_true, F, rows)

    def split(alpha, V0):
        P = kabsch(m.synthesize(alpha, n0)[rows], V0[rows])
        return vertex_error_split(P, V0, F, rows)

    for p in range(a.persons):
        specs = [replace(s, person_seed=3000 + p) for s in case.frame_specs(ict, a.frames, seed=100 + p)]
        outs = [renderer.render(s, seed=p) for s in specs]
        frames = [o["frame"] for o in outs]
        V0 = case.held_out_face(ict, case.FrameSpec(0, 3000 + p, 0.0, 0.0, 0.0, 1000.0, {}))
        alphas = []
        for fr, o in zip(frames, outs):
            t = time.perf_counter()
            res = fit_frame(build, fr, FitOptions())
            secs[names[0]].append(time.perf_counter() - t)
            alphas.append(res.alpha)
            acc[names[0]].append(split(res.alpha, V0))
            posed[names[0]].append(vertex_error_split(res.vertices(m)[rows], o["vertices"], F, rows))
        for fr, o in zip(frames, outs):
            t = time.perf_counter()
            ident = fit_identity_keyframes(level, [fr], track)
            secs[names[1]].append(time.perf_counter() - t)
            acc[names[1]].append(split(ident.alpha, V0))
            posed[names[1]].append(keyframe_posed(ident, 0, o["vertices"]))
        acc[names[2]].append(split(np.mean(alphas, axis=0), V0))
        t = time.perf_counter()
        ident = fit_identity_keyframes(level, frames, track)
        secs[names[3]].append(time.perf_counter() - t)
        acc[names[3]].append(split(ident.alpha, V0))
        posed[names[3]] += [keyframe_posed(ident, k, o["vertices"]) for k, o in enumerate(outs)]
        Pf = floor(m, V0, region)
        acc[names[4]].append(vertex_error_split(kabsch(Pf, V0[rows]), V0, F, rows))
        print(f"  person {p}: " + ", ".join(f"{k} {np.median(acc[k][-1].total):.3f}" for k in names), flush=True)

    print(f"\nIdentity error (neutral mesh, rigidly aligned) over the face region ({rows.size} vertices), "
          f"{a.persons} persons x {a.frames} frames, keyframe level {a.level}: median / p95 mm")
    print(f"{'identity':>30} {'v2v':>13} {'normal':>13} {'tangential':>13} {'s median':>9}")
    for k in names:
        sp = VertexErrorSplit.pooled(acc[k])
        print(f"{k:>30} " + " ".join(f"{np.median(x):6.2f} /{np.percentile(x, 95):5.2f}"
                                     for x in (sp.total, sp.normal, sp.tangential))
              + (f" {np.median(secs[k]):9.2f}" if secs[k] else ""))
    print("\nPosed vertex error of each frame's fit (its pose and expression with that identity) against the "
          "frame's true mesh, pooled over frames: median / p95 mm")
    print(f"{'fit':>30} {'v2v':>13} {'normal':>13} {'tangential':>13}")
    for k in names:
        if posed[k]:
            sp = VertexErrorSplit.pooled(posed[k])
            print(f"{k:>30} " + " ".join(f"{np.median(x):6.2f} /{np.percentile(x, 95):5.2f}"
                                         for x in (sp.total, sp.normal, sp.tangential)))
    return 0


if __name__ == "__main__":
    sys.exit(main(ARGS))
