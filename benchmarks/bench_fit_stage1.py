"""Benchmark of stage 1 of the one-frame fit (issue 9, paper III-A): landmarks + depth + priors.

Usage::

    .venv/bin/python benchmarks/bench_fit_stage1.py [--build out] [--frames 4] [--repeat 3] [--seed 3]
                                                    [--scales 0.25,1.0] [--blas-threads 1]

Frames: ``femtools synth-frames`` of ``--build`` (default Kinect v1 noise, independent poses
within +-60 degrees of yaw, one person and pose per frame), rendered once per image scale with
the same seed (so the 160x120 and 640x480 frames show the same faces), into a temporary folder.
Without ``--build`` (or when it does not exist) the ``small`` preset is built there first (~30 s).

Tables:

1. ``fit_landmarks_depth`` at the 2K pyramid level and at full resolution, on every image
   scale: time per fit (minimum over ``--repeat``; the machine is shared), LM steps, rounds,
   depth pairs, and the vertex error against the true posed mesh over the face region
   (:func:`femtools.fitting.landmarks_depth.face_region`), median and p95 pooled over the
   frames. A level's ``alpha, beta`` are evaluated on the full model unchanged (level vertices
   are rows of the full model), so both rows are scored on the same full-resolution truth.
2. The same residuals solved by ``scipy.optimize.least_squares`` (``trf``, analytic Jacobian
   ``FrameProblem.jacobian``) and by femtools' LM (``levenberg_marquardt``) from the rigid start,
   on the final depth association of the fit, with a linear depth loss (scipy applies one loss
   to every residual): time, evaluations, final cost.
3. Variants of the depth term at the 2K level, smallest image scale: projective association by
   pixel (ray cast, default) or by vertex (bilinear or nearest depth), model or depth normals,
   Huber / linear / Cauchy, and no depth at all (PnP start, landmarks + priors).
4. ``depth_max_pairs`` (1000, 3000 = default, all) at the largest image scale, both levels.

BLAS: the fit's matrices are small (a few thousand rows, < 100 columns); multi-threaded OpenBLAS
is ~8-12x slower on them on the 2-core VM when another process is busy, so the benchmark runs
with ``OPENBLAS_NUM_THREADS=1`` unless ``--blas-threads`` says otherwise (set before numpy loads).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import _blas  # benchmarks/_blas.py, beside this script


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--build", default="out", help="a finished femtools build (default: out)")
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--seed", type=int, default=3, help="synth-frames seed (3: yaw +47, -38, -14, +12 deg)")
    p.add_argument("--scales", default="0.25,1.0", help="image scales of Kinect's 640x480")
    _blas.add_option(p)
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
_blas.limit(ARGS)

import numpy as np  # noqa: E402


def timed(fn, repeat):
    ts, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return min(ts), out


def load(build: Path, tmp: Path, scales, n_frames: int, seed: int):
    from femtools.model.artifacts import read_model
    from femtools.pyramid.artifacts import read_pyramid
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames
    from femtools.semantics.artifacts import read_semantics_output

    model = read_model(build / "model")
    sem = read_semantics_output(build / "semantics", n_vertices=model.n_vertices)
    lvl = read_pyramid(build / "pyramid").level(2000)
    frames = {}
    for s in scales:
        out = tmp / f"frames_{s:g}"
        synth_frames_stage(build, out, preset_options("default", n_sequences=1, n_frames=n_frames, seed=seed, scale=s,
                                                      motion="independent", qa=False))
        seq = read_synth_frames(out).sequences[0]
        frames[s] = (list(seq.frames()), seq.truth(), np.asarray(seq.vertices(), np.float64))
    return model, sem, {"2K": (lvl.model(), lvl.semantics()), "full": (model, sem)}, frames


def errors(fit, model, region, truth_V):
    return np.linalg.norm(fit.vertices(model) - truth_V, axis=1)[region]


def table1(full, levels, frames, region, repeat):
    from femtools.fitting.landmarks_depth import fit_landmarks_depth

    print("\n1. fit_landmarks_depth (default options): time per fit, vertex error over the face region vs truth")
    print(f"{'level':>6} {'vertices':>8} {'image':>8} {'ms/fit':>8} {'LM steps':>8} {'rounds':>6} {'pairs':>6} "
          f"{'median mm':>9} {'p95 mm':>7} {'conv':>5}  ms init/assoc/solve")
    for name, (m, sem) in levels.items():
        for s, (frs, truth, V) in frames.items():
            ts, E, it, rd, pr, conv, parts = [], [], [], [], [], 0, np.zeros(3)
            for i, fr in enumerate(frs):
                t, fit = timed(lambda: fit_landmarks_depth(m, fr, sem), repeat)
                ts.append(t)
                E.append(errors(fit, full, region, V[i]))
                it.append(fit.iterations)
                rd.append(fit.rounds)
                pr.append(fit.n_depth_pairs[-1] if fit.n_depth_pairs else 0)
                conv += fit.converged
                parts += [fit.timings[k] for k in ("init", "associate", "solve")]
            e = np.concatenate(E)
            cam = frs[0].color_camera
            parts = parts / len(frs) * 1e3
            print(f"{name:>6} {m.n_vertices:>8} {cam.width}x{cam.height:<4} {1e3 * np.mean(ts):8.1f} {np.mean(it):8.1f} "
                  f"{np.mean(rd):6.1f} {np.mean(pr):6.0f} {np.median(e):9.3f} {np.percentile(e, 95):7.3f} "
                  f"{conv}/{len(frs)}  {parts[0]:.1f}/{parts[1]:.1f}/{parts[2]:.1f}")


def table2(full, levels, frames, region, repeat):
    from dataclasses import replace

    from scipy.optimize import least_squares

    from femtools.fitting.energies import FitTermsOptions, FrameProblem
    from femtools.fitting.init import inner_landmarks
    from femtools.fitting.landmarks_depth import LandmarksDepthOptions, fit_landmarks_depth
    from femtools.fitting.params import pack, unpack
    from femtools.solvers.lm import LMOptions, levenberg_marquardt

    terms = FitTermsOptions(depth_loss="linear")
    print("\n2. one fixed association (the fit's last), linear depth loss, from the rigid start: femtools LM vs "
          "scipy least_squares (trf, analytic Jacobian)")
    print(f"{'level':>6} {'image':>8} {'solver':>10} {'ms':>8} {'evals':>6} {'cost':>12} {'median mm':>9} {'p95 mm':>7}")
    for name, (m, sem) in levels.items():
        for s, (frs, truth, V) in frames.items():
            rows = {"femtools": [], "scipy": []}
            for i, fr in enumerate(frs):
                fit = fit_landmarks_depth(m, fr, sem, LandmarksDepthOptions(terms=terms))
                P = FrameProblem(m, fr.color_camera, sem.landmarks, inner_landmarks(fr), fit.depth_pairs, terms)
                x0 = pack(fit.init.R, fit.init.t, m.mu_alpha, m.mu_beta)
                tl, lm = timed(lambda: levenberg_marquardt(P, x0, retract=P.retract,
                                                           options=LMOptions(max_iter=100, ftol=1e-9, xtol=1e-9,
                                                                             gtol=1e-9)), repeat)
                tsp, sp = timed(lambda: least_squares(P.residuals, x0, jac=P.jacobian, method="trf", x_scale="jac",
                                                      ftol=1e-9, xtol=1e-9, gtol=1e-9), repeat)
                for key, t, x, ev, cost in (("femtools", tl, lm.x, lm.iterations + 1, lm.cost),
                                            ("scipy", tsp, sp.x, sp.nfev + sp.njev, sp.cost)):
                    R, tt, a, b = unpack(x, m)
                    f2 = replace(fit, R=R, t=tt, alpha=a, beta=b)
                    rows[key].append((t, ev, cost, errors(f2, full, region, V[i])))
            cam = frs[0].color_camera
            for key, r in rows.items():
                e = np.concatenate([x[3] for x in r])
                print(f"{name:>6} {cam.width}x{cam.height:<4} {key:>10} {1e3 * np.mean([x[0] for x in r]):8.1f} "
                      f"{np.mean([x[1] for x in r]):6.1f} {np.mean([x[2] for x in r]):12.4f} {np.median(e):9.3f} "
                      f"{np.percentile(e, 95):7.3f}")


def table3(full, levels, frames, region):
    from femtools.fitting.energies import FitTermsOptions
    from femtools.fitting.landmarks_depth import LandmarksDepthOptions, fit_landmarks_depth

    s = min(frames)
    frs, truth, V = frames[s]
    m, sem = levels["2K"]
    variants = {
        "pixel, model normals, huber 2 mm (default)": {},
        "pixel, depth normals": dict(depth_normals="depth"),
        "vertex (bilinear depth), model normals": dict(depth_association="vertex"),
        "vertex (nearest pixel), model normals": dict(depth_association="vertex", depth_lookup="nearest"),
        "linear loss": dict(depth_loss="linear"),
        "cauchy 2 mm": dict(depth_loss="cauchy"),
    }
    print(f"\n3. depth-term variants, 2K level, {frs[0].color_camera.width}x{frs[0].color_camera.height}")
    print(f"{'variant':>44} {'median mm':>9} {'p95 mm':>7} {'ms/fit':>7} {'conv':>5}")
    cases = [(k, LandmarksDepthOptions(terms=FitTermsOptions(**v))) for k, v in variants.items()]
    cases.append(("no depth (PnP start, landmarks + priors)", LandmarksDepthOptions(use_depth=False)))
    for name, o in cases:
        E, ts, conv = [], [], 0
        for i, fr in enumerate(frs):
            t, fit = timed(lambda: fit_landmarks_depth(m, fr, sem, o), 1)
            E.append(errors(fit, full, region, V[i]))
            ts.append(t)
            conv += fit.converged
        e = np.concatenate(E)
        print(f"{name:>44} {np.median(e):9.3f} {np.percentile(e, 95):7.3f} {1e3 * np.mean(ts):7.1f} {conv}/{len(frs)}")


def table4(full, levels, frames, region):
    from femtools.fitting.energies import FitTermsOptions
    from femtools.fitting.landmarks_depth import LandmarksDepthOptions, fit_landmarks_depth

    s = max(frames)
    frs, truth, V = frames[s]
    print(f"\n4. depth pairs per association (depth_max_pairs), {frs[0].color_camera.width}x"
          f"{frs[0].color_camera.height}")
    print(f"{'level':>6} {'max pairs':>9} {'median mm':>9} {'p95 mm':>7} {'ms/fit':>7} {'LM steps':>8} {'conv':>5}")
    for name, (m, sem) in levels.items():
        for k in (1000, 3000, 0):
            o = LandmarksDepthOptions(terms=FitTermsOptions(depth_max_pairs=k))
            E, ts, it, conv = [], [], [], 0
            for i, fr in enumerate(frs):
                t, fit = timed(lambda: fit_landmarks_depth(m, fr, sem, o), 1)
                E.append(errors(fit, full, region, V[i]))
                ts.append(t)
                it.append(fit.iterations)
                conv += fit.converged
            e = np.concatenate(E)
            print(f"{name:>6} {k or 'all':>9} {np.median(e):9.3f} {np.percentile(e, 95):7.3f} {1e3 * np.mean(ts):7.1f} "
                  f"{np.mean(it):8.1f} {conv}/{len(frs)}")


def main(args):
    from femtools.fitting.landmarks_depth import face_region

    scales = [float(x) for x in args.scales.split(",")]
    with tempfile.TemporaryDirectory(prefix="bench_fit1_") as tmp:
        tmp = Path(tmp)
        build = Path(args.build)
        if not (build / "pyramid").is_dir():
            from femtools.pipeline import PipelineOptions, run_pipeline

            print(f"{build} is not a finished build: building the small preset in {tmp / 'build'}", file=sys.stderr)
            build = tmp / "build"
            run_pipeline(build, PipelineOptions(preset="small"))
        full, sem, levels, frames = load(build, tmp, scales, args.frames, args.seed)
        region = face_region(full, sem)
        print(f"build {args.build}: {full.n_vertices} vertices, {full.id_dims} x {full.exp_dims} dims, face region "
              f"{int(region.sum())} vertices; {args.frames} frames per scale (seed {args.seed}); "
              f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")
        for s, (frs, truth, _) in frames.items():
            yaw = truth["angles_deg"][:, 1]
            print(f"  scale {s:g}: yaw {', '.join(f'{y:+.0f}' for y in yaw)} deg; distance "
                  f"{', '.join(f'{z:.0f}' for z in truth['t'][:, 2])} mm")
        table1(full, levels, frames, region, args.repeat)
        table2(full, levels, frames, region, args.repeat)
        table3(full, levels, frames, region)
        table4(full, levels, frames, region)


if __name__ == "__main__":
    main(ARGS)
