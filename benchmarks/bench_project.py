"""Benchmark of ``BilinearModel.project`` (issue 12, section 2): joint Levenberg-Marquardt.

Usage::

    .venv/bin/python benchmarks/bench_project.py [--bundle out/model] [--pyramid DIR] [--dataset DIR]
                                                 [--faces 10] [--repeat 7] [--old]

Cases (seeded): faces drawn from the priors (in the model's span), a real training mesh (a row
of the FaceWarehouse tensor the bundle was built from; not in the span of the truncated model),
the ``rigid=True`` case (an in-span face and the training mesh, rotated ~24 degrees and shifted),
and the pyramid levels (their bundles, and the full model with ``vertices=`` the level's rows).

Methods, from the same start and on the same residuals (``ProjectionProblem.residual``) with
the same analytic Jacobian (``ProjectionProblem.jacobian``): femtools' ``project`` (Gram of the
contracted pieces, float32 GEMMs), and ``scipy.optimize.least_squares`` (``trf`` and ``lm``,
default tolerances) as the baseline; with ``--old``, the alternating least squares that
``project`` used before (copied below, labelled "old ALS"; one run per case, it is slow).

Times are the minimum (and median) over ``--repeat`` calls of the whole call: the machine is
shared, the minimum is the figure. The pyramid defaults to ``<bundle>/../pyramid`` and the
dataset to ``<bundle>/../synthetic/FaceWarehouse`` (the layout of ``femtools build``).
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from pathlib import Path

import numpy as np


def timed(fn, repeat: int):
    """``(min s, median s, last result)`` of ``repeat`` calls."""
    ts, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return min(ts), float(np.median(ts)), out


def old_als(model, V, max_iter: int = 50, tol: float = 1e-10):
    """The alternating least squares of femtools <= 0.1 ``project`` (no priors), the old baseline."""
    from femtools.model.projection import solve_tikhonov

    x = V.ravel()
    b, a = np.array(model.mu_beta), np.array(model.mu_alpha)
    obj, it = [], 0
    for it in range(1, max_iter + 1):
        a = solve_tikhonov(model.identity_basis(b), x, 0.0, model.sigma_alpha, model.mu_alpha)
        Bm = model.expression_basis(a)
        b = solve_tikhonov(Bm, x, 0.0, model.sigma_beta, model.mu_beta)
        r = Bm @ b - x
        obj.append(float(r @ r))
        if len(obj) > 1 and obj[-2] - obj[-1] <= tol * max(obj[-2], 1e-300):
            break
    S = model.synthesize(a, b)
    return it, float(np.sqrt(np.mean(np.sum((S - V) ** 2, axis=1))))


def scipy_fit(model, V, method: str, *, rigid=False, vertices=None):
    """``least_squares`` on femtools' residuals and analytic Jacobian, from the same start."""
    from scipy.optimize import least_squares

    from femtools.model.projection import ProjectionProblem

    P = ProjectionProblem(model, V, vertices=vertices, rigid=rigid)
    x0 = P.start()
    if rigid:
        # least_squares adds steps to x: parametrise the rotation about the start pose
        base = x0.copy()

        def fx(y):
            return P.retract(base, y - base)
    else:
        def fx(y):
            return y
    res = least_squares(lambda y: P.residual(fx(y)), x0, jac=lambda y: P.jacobian(fx(y)), method=method,
                        max_nfev=200)
    a, b, R, t = P.unpack(fx(res.x))
    S = P.shape(a, b).reshape(-1, 3) @ R.T + t
    return res.nfev, res.njev, float(np.sqrt(np.mean(np.sum((S - P.V) ** 2, axis=1))))


def rot_deg(R1, R2) -> float:
    c = (np.trace(R1.T @ R2) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def row(label, t, med, its, rms, extra=""):
    print(f"  {label:34s} {t * 1e3:8.1f} ms (median {med * 1e3:7.1f}) {its:>9} it  RMS {rms:.2e} mm  {extra}")


def bench_case(name, model, V, args, *, rigid=False, vertices=None, truth=None):
    from femtools.model.projection import project

    print(f"{name}")
    t, med, r = timed(lambda: project(model, V, rigid=rigid, vertices=vertices), args.repeat)
    extra = f"converged={r.converged} ({r.reason})"
    if truth is not None:
        extra += (f", vs the applied pose: R {rot_deg(r.R, truth[0]):.1e} deg, "
                  f"t {np.linalg.norm(r.t - truth[1]):.1e} mm")
    row("femtools project (LM)", t, med, r.iterations, r.rms_mm, extra)
    if args.scipy:
        for method in ("trf", "lm"):
            t, med, (nfev, njev, rms) = timed(lambda: scipy_fit(model, V, method, rigid=rigid, vertices=vertices),
                                              max(1, args.repeat // 3))
            row(f"scipy least_squares {method}", t, med, f"{nfev}/{njev}", rms, "(fun/jac evaluations)")
    if args.old and not rigid and vertices is None:
        t, med, (its, rms) = timed(lambda: old_als(model, V), 1)
        row("old ALS (max_iter 50)", t, med, its, rms)
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default="out/model")
    ap.add_argument("--pyramid", default=None)
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--faces", type=int, default=10, help="in-span faces drawn from the priors")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--old", action="store_true", help="also run the old alternating least squares")
    ap.add_argument("--no-scipy", dest="scipy", action="store_false")
    args = ap.parse_args()
    warnings.simplefilter("always")

    from femtools.model import load_bundle
    from femtools.model.projection import project

    bundle = Path(args.bundle)
    model = load_bundle(bundle)
    print(f"model {bundle}: {model.n_vertices} vertices, K_id={model.id_dims}, K_exp={model.exp_dims}; "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    rng = np.random.default_rng(0)

    def prior_face(m):
        a = m.mu_alpha + rng.normal(size=m.id_dims) * m.sigma_alpha
        b = m.mu_beta + rng.normal(size=m.exp_dims) * m.sigma_beta
        return m.synthesize(a, b)

    project(model, prior_face(model))  # warm: imports, first touch of the core
    # -- in-span faces: iterations / RMS over all of them, timing on each
    its, rms, tmin = [], [], []
    for k in range(args.faces):
        V = prior_face(model)
        t, _, r = timed(lambda: project(model, V), args.repeat)
        its.append(r.iterations)
        rms.append(r.rms_mm)
        tmin.append(t)
    print(f"in-span faces x{args.faces}: iterations {min(its)}-{max(its)}, RMS max {max(rms):.2e} mm, "
          f"time min {min(tmin) * 1e3:.1f} / median {np.median(tmin) * 1e3:.1f} / max {max(tmin) * 1e3:.1f} ms")
    # -- the same faces through a Projector (the core reduced to its span once, for many meshes)
    from femtools.model.projector import Projector

    t_setup = time.perf_counter()
    proj = Projector(model)
    t_setup = time.perf_counter() - t_setup
    its_p, rms_p, tmin_p = [], [], []
    for k in range(args.faces):
        V = prior_face(model)
        t, _, r = timed(lambda: proj.project(V), args.repeat)
        its_p.append(r.iterations)
        rms_p.append(r.rms_mm)
        tmin_p.append(t)
    print(f"Projector (set-up {t_setup:.2f} s, span rank {proj.rank}) x{args.faces}: iterations "
          f"{min(its_p)}-{max(its_p)}, RMS max {max(rms_p):.2e} mm, time min {min(tmin_p) * 1e3:.1f} / median "
          f"{np.median(tmin_p) * 1e3:.1f} / max {max(tmin_p) * 1e3:.1f} ms")
    V = prior_face(model)
    bench_case("in-span face (side by side)", model, V, args)

    # -- a real training mesh
    root = Path(args.dataset) if args.dataset else bundle.parent / "synthetic" / "FaceWarehouse"
    Vt = None
    if root.is_dir() and model.tester_names:
        from femtools.datasets.facewarehouse import read_facewarehouse

        i, e = min(5, model.n_identities - 1), min(3, model.n_expressions - 1)
        T = read_facewarehouse(root, testers=[model.tester_names[i]]).tensor
        Vt = np.asarray(T[0, e], dtype=np.float64)
        bench_case(f"training mesh {model.tester_names[i]} expression {e} (data row)", model, Vt, args)
    else:
        print(f"training mesh: skipped ({root} not found; pass --dataset)")

    # -- rigid
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec([0.2, -0.35, 0.15]).as_matrix()
    tt = np.array([30.0, -12.0, 45.0])
    bench_case("rigid=True, in-span face rotated 24 deg, shifted 56 mm", model, V @ R.T + tt, args,
               rigid=True, truth=(R, tt))
    if Vt is not None:
        # off the span, the best pose need not be the applied one (the model's modes absorb some)
        bench_case("rigid=True, training mesh rotated and shifted", model, Vt @ R.T + tt, args, rigid=True,
                   truth=(R, tt))

    # -- pyramid levels
    pyr = Path(args.pyramid) if args.pyramid else bundle.parent / "pyramid"
    levels = sorted(pyr.glob("level_*"), key=lambda p: -int(p.name.split("_")[1])) if pyr.is_dir() else []
    for lvl in levels:
        lm = load_bundle(lvl)
        project(lm, prior_face(lm))
        bench_case(f"{lvl.name} bundle ({lm.n_vertices} vertices), in-span face", lm, prior_face(lm), args)
        maps = lvl / "maps.npz"
        if maps.is_file():
            rows = np.load(maps)["level_to_full"]
            Vf = prior_face(model)
            bench_case(f"full model, vertices= {lvl.name} rows", model, Vf[rows], args, vertices=rows)
    if not levels:
        print(f"pyramid: skipped ({pyr} has no level_* bundles; pass --pyramid)")


if __name__ == "__main__":
    main()
