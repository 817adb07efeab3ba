"""Benchmark of the landmark-only fit (issue 9, stage 2 "contours"): 49 inner + 17 contour landmarks,
no depth, at a pyramid level (default 2K), with and without the contour term, beside scipy.

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_fit_landmarks.py [--build out] [--level 2000]
        [--frames 4] [--repeat 30] [--noise 1.5] [--seed 0] [--tables 1,2,3,4]

Frames: rendered here from the build's full model, as ``femtools synth-frames`` places landmarks
(the 49 inner landmark vertices, then the silhouette vertex of each of the 17 contour lines by
:func:`femtools.geometry.silhouette.silhouette_vertices` with the renderer's visibility and
normals), Kinect v1 colour camera 640x480, Gaussian landmark noise ``--noise`` px, ``--frames``
people per yaw of -60, -30, 0, 30, 60 degrees (pitch within +-10, 0.7-1.0 m). Each frame has a
"previous frame" of the same person 2 degrees of yaw, 1 of pitch and 3 mm earlier, with a slightly
different expression (tracking at 30 fps).

Tables, per yaw and pooled:

1. ``fit_landmarks_depth(use_depth=False)`` warm-started from the previous frame's fit (the
   tracking case, the speed target): ms per fit (median over ``--repeat``, wall and CPU: the
   machine is shared; the pooled rows give the median over frames), LM steps, rounds, vertex
   error against the true posed full mesh over the face region (median; absolute, and after a
   rigid alignment: 2-D landmarks leave distance and size to the priors), rotation error
   (mean); with contours (default options: one round, the previous frame's picks, picked again
   at the end; and two rounds), and without.
2. The same from the rigid (PnP) start (default: two rounds; and one).
3. The warm-started fit with contours re-done by ``scipy.optimize.least_squares`` (``trf``,
   analytic ``FrameProblem.jacobian``) on the same residuals, the same picks rule and rounds.
4. Contour visibility of the picks: back-face (the default without depth) vs the renderer's ray
   cast, warm-started.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

import _blas  # benchmarks/_blas.py, beside this script


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--build", default="out", help="a finished femtools build (default: out)")
    p.add_argument("--level", default="2000", help="pyramid level to fit (default 2000)")
    p.add_argument("--frames", type=int, default=4, help="people per yaw")
    p.add_argument("--repeat", type=int, default=30, help="timed repeats per fit (median)")
    p.add_argument("--noise", type=float, default=1.5, help="landmark noise, px at 640x480")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tables", default="1,2,3,4", help="which tables to print")
    _blas.add_option(p)
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
_blas.limit(ARGS)

import numpy as np  # noqa: E402

YAWS = (-60.0, -30.0, 0.0, 30.0, 60.0)


def timed(fn, repeat):
    """Median wall and CPU seconds of ``repeat`` calls, and the last result."""
    wall, cpu, out = [], [], None
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - w)
    return float(np.median(wall)), float(np.median(cpu)), out


def head_pose(centre, yaw, pitch, distance):
    from scipy.spatial.transform import Rotation

    from femtools.geometry.camera import Pose

    R = Pose.facing_camera(distance).R @ Rotation.from_euler("yx", [yaw, pitch], degrees=True).as_matrix()
    return Pose(R, np.array([0.0, 0.0, distance]) - R @ centre)


def render(full, alpha, beta, pose, cam, noise, rng):
    """A landmark frame as synth-frames makes it (full model), and the true posed full mesh."""
    from femtools.geometry.camera import Pose
    from femtools.geometry.raycast import Renderer
    from femtools.geometry.silhouette import silhouette_vertices
    from femtools.rgbd.frame import Frame
    from femtools.rgbd.synth_frames_render import project_landmarks

    m, sem = full.model, full.semantics
    V = m.synthesize(alpha, beta)
    r = Renderer(cam, m.faces)
    visible = r.visible_vertices(V, pose)
    Vc = pose.apply(V)
    picks = silhouette_vertices(Vc, r.cast(V, pose).vertex_normals, visible, sem.contours)
    uv, _ = project_landmarks(cam, Vc, np.concatenate([np.where(visible[sem.landmarks], sem.landmarks, -1), picks]))
    uv = uv + rng.normal(0.0, noise, uv.shape)
    frame = Frame(rgb=np.zeros(cam.shape + (3,)), depth=np.full(cam.shape, np.nan), color_camera=cam,
                  depth_camera=cam, depth_to_color=Pose(np.eye(3), np.zeros(3)), landmarks=uv,
                  landmark_scheme="inner49_contour17", max_missing_landmarks=1.0)
    return frame, Vc


def make_cases(full, n, noise, seed):
    from femtools.geometry.camera import Camera

    cam = Camera.kinect_v1()
    m = full.model
    centre = m.synthesize(m.mu_alpha, m.mu_beta).mean(axis=0)
    cases = []
    for yaw in YAWS:
        rng = np.random.default_rng([seed, int(abs(yaw)), yaw < 0])
        for _ in range(n):
            a = m.mu_alpha + m.sigma_alpha * rng.normal(size=m.id_dims)
            b = m.mu_beta + 0.5 * m.sigma_beta * rng.normal(size=m.exp_dims)
            pitch, dist = rng.uniform(-10.0, 10.0), rng.uniform(700.0, 1000.0)
            pose = head_pose(centre, yaw, pitch, dist)
            prev_pose = head_pose(centre, yaw - 2.0, pitch + 1.0, dist - 3.0)
            b_prev = b + 0.05 * m.sigma_beta * rng.normal(size=m.exp_dims)
            prev, _ = render(full, a, b_prev, prev_pose, cam, noise, rng)
            frame, Vc = render(full, a, b, pose, cam, noise, rng)
            cases.append(dict(yaw=yaw, pose=pose, frame=frame, prev=prev, Vc=Vc))
    return cases


def errors(fit, full, Vc):
    """(absolute median mm, median mm after a rigid alignment) over the face region."""
    from femtools.solvers.rigid import umeyama

    region = full.face_region
    P = fit.vertices(full.model)[region]
    T = Vc[region]
    e_abs = np.linalg.norm(P - T, axis=1)
    e_rig = np.linalg.norm(umeyama(P, T).apply(P) - T, axis=1)
    return float(np.median(e_abs)), float(np.median(e_rig))


def rot_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1.0) / 2.0, -1.0, 1.0))))


def scipy_fit(level, frame, options, init):
    """fit_landmarks_depth's landmark-only rounds (solve on the picks, pick again at the result) with
    scipy least_squares as the solver, from a previous fit and its picks."""
    from scipy.optimize import least_squares

    from femtools.fitting.contours import contour_landmarks
    from femtools.fitting.core_rows import contour_selector
    from femtools.fitting.energies import FrameProblem
    from femtools.fitting.init import inner_landmarks
    from femtools.fitting.params import pack, unpack

    m, sem = level.model, level.semantics
    sel = contour_selector(m, sem, options.contour_grazing_cos)
    L, U = inner_landmarks(frame), contour_landmarks(frame)
    x = pack(init.R, init.t, init.alpha, init.beta)
    picks = np.array(init.contour_vertices)
    seen, nfev, rounds = {picks.tobytes()}, 0, 0
    for _ in range(options.contour_rounds_warm):
        P = FrameProblem(m, frame.color_camera, sem.landmarks, L, None, options.terms, contour_vertices=picks,
                         contour_landmarks=U, core_rows=sel.core_rows, widen_below=0)
        res = least_squares(P.residuals, x, jac=P.jacobian, method="trf", x_scale="jac", ftol=options.tol_no_depth,
                            xtol=options.tol, gtol=options.tol, max_nfev=options.iterations_no_depth)
        x, nfev, rounds = res.x, nfev + res.nfev, rounds + 1
        R, t, a, b = unpack(x, m)
        new = sel.select(a, b, R, t)
        done = (new == picks).all() or new.tobytes() in seen
        picks = new
        seen.add(picks.tobytes())
        if done:
            break
    R, t, a, b = unpack(x, m)
    return R, t, a, b, nfev, rounds


def row(name, ms, cpu, steps, rounds, e_abs, e_rig, rot):
    return (f"{name:>30} {ms:8.2f} {cpu:8.2f} {steps:6.1f} {rounds:6.1f} {np.median(e_abs):8.2f} {np.median(e_rig):8.3f} "
            f"{np.mean(rot):7.2f}")


HEADER = (f"{'':>30} {'ms wall':>8} {'ms CPU':>8} {'steps':>6} {'rounds':>6} {'abs mm':>8} {'shape mm':>8} "
          f"{'rot deg':>7}")


def table(title, cases, full, level, variants, repeat, warm):
    from femtools.fitting.landmarks_depth import fit_landmarks_depth

    print(f"\n{title}\n{HEADER}")
    pooled = {k: [] for k in variants}
    for yaw in YAWS:
        for name, o in variants.items():
            rows = []
            for c in (c for c in cases if c["yaw"] == yaw):
                init = c["prev_fit"][name] if warm else None
                w, u, fit = timed(lambda: fit_landmarks_depth(level.model, c["frame"], level.semantics, o, init=init),
                                  repeat if warm else max(1, repeat // 5))
                e_abs, e_rig = errors(fit, full, c["Vc"])
                rows.append((w * 1e3, u * 1e3, fit.iterations, fit.rounds, e_abs, e_rig, rot_deg(fit.R, c["pose"].R)))
            pooled[name] += rows
            r = np.array(rows)
            print(row(f"yaw {yaw:+3.0f} {name}", *np.median(r[:, :2], axis=0), *r[:, 2:4].mean(axis=0),
                      r[:, 4], r[:, 5], r[:, 6]))
    for name, rows in pooled.items():
        r = np.array(rows)
        print(row(f"all {name}", *np.median(r[:, :2], axis=0), *r[:, 2:4].mean(axis=0), r[:, 4], r[:, 5], r[:, 6]))


def main(args):
    from femtools.fitting.build import load_fit_build
    from femtools.fitting.energies import FitTermsOptions
    from femtools.fitting.landmarks_depth import LandmarksDepthOptions, fit_landmarks_depth

    build = load_fit_build(Path(args.build), levels=["full", args.level], albedo=False)
    full, level = build.full, build.level(args.level)
    cases = make_cases(full, args.frames, args.noise, args.seed)
    off = LandmarksDepthOptions(use_depth=False, terms=FitTermsOptions(use_contours=False))
    warm = {"contours": LandmarksDepthOptions(use_depth=False),
            "contours, 2 rounds": LandmarksDepthOptions(use_depth=False, contour_rounds_warm=2),
            "no contours": off}
    cold = {"contours": LandmarksDepthOptions(use_depth=False),
            "contours, 1 round": LandmarksDepthOptions(use_depth=False, contour_rounds_no_depth=1),
            "no contours": off}
    # the previous frame's fit: the warm start of the tracking case
    for c in cases:
        c["prev_fit"] = {k: fit_landmarks_depth(level.model, c["prev"], level.semantics, o) for k, o in warm.items()}
    print(f"build {args.build}: level {level.name} ({level.model.n_vertices} vertices, {level.model.id_dims} x "
          f"{level.model.exp_dims} dims), frames from the full model ({full.model.n_vertices} vertices), 640x480, "
          f"landmark noise {args.noise} px, {args.frames} people per yaw; OPENBLAS_NUM_THREADS="
          f"{os.environ.get('OPENBLAS_NUM_THREADS')}; load average {os.getloadavg()[0]:.1f}")
    tables = {int(k) for k in args.tables.split(",")}
    if 1 in tables:
        table("1. warm start (the previous frame's fit; tracking): fit_landmarks_depth(use_depth=False)", cases, full,
              level, warm, args.repeat, warm=True)
    if 2 in tables:
        table("2. rigid start (PnP): fit_landmarks_depth(use_depth=False)", cases, full, level, cold, args.repeat,
              warm=False)
    if 3 in tables:
        scipy_table(cases, full, level, warm["contours"], args.repeat)
    if 4 in tables:
        vis = {"backface (default)": warm["contours"],
               "raycast": LandmarksDepthOptions(use_depth=False, contour_visibility="raycast")}
        for c in cases:
            c["prev_fit"]["raycast"] = fit_landmarks_depth(level.model, c["prev"], level.semantics, vis["raycast"])
            c["prev_fit"]["backface (default)"] = c["prev_fit"]["contours"]
        table("4. contour visibility, warm start", cases, full, level, vis, max(3, args.repeat // 3), warm=True)


def scipy_table(cases, full, level, o, repeat):
    from femtools.fitting.landmarks_depth import fit_landmarks_depth

    print(f"\n3. warm start, contours: femtools LM vs scipy least_squares (trf, analytic Jacobian) on the same "
          f"residuals and picks rule\n{HEADER.replace('steps', ' evals')}")
    rows = {"femtools LM": [], "scipy least_squares": []}
    for c in cases:
        init = c["prev_fit"]["contours"]
        w, u, fit = timed(lambda: fit_landmarks_depth(level.model, c["frame"], level.semantics, o, init=init),
                          repeat)
        rows["femtools LM"].append((w * 1e3, u * 1e3, fit.iterations, fit.rounds, *errors(fit, full, c["Vc"]),
                                    rot_deg(fit.R, c["pose"].R)))
        w, u, (R, t, a, b, nfev, rounds) = timed(lambda: scipy_fit(level, c["frame"], o, init), max(1, repeat // 3))
        sp = replace(fit, R=R, t=t, alpha=a, beta=b)
        rows["scipy least_squares"].append((w * 1e3, u * 1e3, nfev, rounds, *errors(sp, full, c["Vc"]),
                                            rot_deg(R, c["pose"].R)))
    for name, rr in rows.items():
        r = np.array(rr)
        print(row(name, *np.median(r[:, :2], axis=0), *r[:, 2:4].mean(axis=0), r[:, 4], r[:, 5], r[:, 6]))


if __name__ == "__main__":
    main(ARGS)
