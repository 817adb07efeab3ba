"""Benchmark of expression tracking (issue 10, paper III-B): speed per level, accuracy against truth,
identity from the first frame against K keyframes, jitter with and without the temporal prior.

Usage::

    .venv/bin/python benchmarks/bench_track.py [--build out] [--frames 60] [--scale 1.0] [--seed 0]
                                               [--repeat 3] [--levels 2000,4000,8000,full] [--keyframes 5]
                                               [--smooth 10] [--blas-threads 1]

Frames: one smooth ``femtools synth-frames`` sequence of ``--build`` (Kinect v1 noise, 640x480 at
``--scale 1``, 30 fps), rendered into a temporary folder; every frame is decoded once up front, so
the tracking times exclude decoding (reported apart, as a live sensor delivers arrays).

Tables:

1. Speed per level: milliseconds per frame of :meth:`Tracker.push` (landmarks + depth + SH
   lighting; the identity fitted once beforehand on frame 1 and not counted), CPU time and wall
   time, each the median over frames of the minimum over ``--repeat`` passes (the machine is
   shared; the minimum is the least disturbed pass), and the fps they give; at the 2K level the
   per-step split, and the variants with the colour term on beta (``terms_color_weight 1``) and
   with ray-cast visibility.
2. Accuracy against truth per level (identity from frame 1): expression error (the vertex
   distance of ``S(alpha*, beta_hat)`` to ``S(alpha*, beta*)``, the unposed mesh at the true
   identity, which isolates beta), posed vertex error, rotation error (deg) and head-centre
   error (mm, the Biwi definition: the model's head centre moved by the fitted pose against
   the true one), all over the face region, mean over frames.
3. Identity: frame 1 against K keyframes jointly: the identity error (neutral-expression mesh
   ``S(alpha_hat, U_exp[0])`` against the truth's, mm), the albedo error (RGB, [0, 1]), the fit's
   time, and the expression error of the sequence tracked with each.
4. Jitter: the mean frame-to-frame vertex acceleration ``|V[t+1] - 2 V[t] + V[t-1]|`` of the
   unposed tracked mesh (expression) and of the posed one (mm per frame^2), without and with
   the temporal prior (``smooth_beta = --smooth``, ``smooth_pose = --smooth / 10``), beside the
   truth's own (the true motion accelerates too), and the errors they give.
5. The block-arrow solve of the keyframe fit: Schur complement against one dense solve of the
   same system, K = 5 and 20 keyframes.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import _blas  # benchmarks/_blas.py, beside this script


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--build", default="out", help="a finished femtools build (default: out)")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--scale", type=float, default=1.0, help="image scale of Kinect's 640x480")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--levels", default="2000,4000,8000,full")
    p.add_argument("--keyframes", type=int, default=5)
    p.add_argument("--smooth", type=float, default=10.0)
    p.add_argument("--occluder", action="store_true", help="the mouth covered by synth-frames' occluder in every frame")
    _blas.add_option(p)
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
_blas.limit(ARGS)

import numpy as np  # noqa: E402


def _rot_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


def frames_and_truth(build: Path, tmp: Path, n: int, scale: float, seed: int, occluder: bool = False):
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    synth_frames_stage(build, tmp / "frames", preset_options("default", n_sequences=1, n_frames=n, scale=scale,
                                                              seed=seed, qa=False, occluder_enabled=occluder))
    s = read_synth_frames(tmp / "frames").sequences[0]
    t0 = time.perf_counter()
    frames = list(s.frames())
    read_ms = (time.perf_counter() - t0) / n * 1e3
    return frames, s.truth(), np.asarray(s.vertices(), np.float64), read_ms


def run_pass(fb, frames, options, identity):
    from femtools.tracking.tracker import Tracker

    tr = Tracker(fb, options, identity=identity)
    out, cpu, wall = [], [], []
    for fr in frames:
        c, w = time.process_time(), time.perf_counter()
        out.append(tr.push(fr))
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - w)
    return out, np.array(cpu) * 1e3, np.array(wall) * 1e3


def timed_passes(fb, frames, options, identity, repeat):
    """Tracks of the last pass; per-frame CPU and wall ms, minimum over the passes."""
    cpu, wall = [], []
    for _ in range(repeat):
        tracks, c, w = run_pass(fb, frames, options, identity)
        cpu.append(c)
        wall.append(w)
    return tracks, np.min(cpu, axis=0), np.min(wall, axis=0)


def accuracy(fb, tracks, truth, V, alpha_hat):
    full = fb.full
    reg = full.face_region
    c_model = truth["head_centre_model"]
    rows = []
    for i, ft in enumerate(tracks):
        a = truth["alpha"][i]
        expr = np.linalg.norm(full.model.synthesize(a, ft.beta) - full.model.synthesize(a, truth["beta"][i]), axis=1)
        posed = np.linalg.norm(ft.vertices(full.model, alpha_hat) - V[i], axis=1)
        head = np.linalg.norm(ft.R @ c_model + ft.t - truth["head_centre_cam"][i])
        rows.append((expr[reg].mean(), posed[reg].mean(), _rot_deg(ft.R, truth["R"][i]), head))
    return np.array(rows)


def jitter(fb, tracks, alpha, posed: bool):
    reg = fb.full.face_region
    Vs = np.array([(ft.vertices(fb.full.model, alpha) if posed else fb.full.model.synthesize(alpha, ft.beta))[reg]
                   for ft in tracks])
    return float(np.linalg.norm(Vs[2:] - 2 * Vs[1:-1] + Vs[:-2], axis=2).mean())


def true_jitter(fb, truth, V, posed: bool):
    reg = fb.full.face_region
    a = truth["alpha"][0]
    Vs = V[:, reg] if posed else np.array([fb.full.model.synthesize(a, b)[reg] for b in truth["beta"]])
    return float(np.linalg.norm(Vs[2:] - 2 * Vs[1:-1] + Vs[:-2], axis=2).mean())


def table(rows, cols):
    print("| " + " | ".join(cols) + " |")
    print("|" + "|".join("---" for _ in cols) + "|")
    for r in rows:
        print("| " + " | ".join(f"{v:.3g}" if isinstance(v, float) else str(v) for v in r) + " |")
    print()


def schur_vs_dense():
    from femtools.tracking.schur import BlockArrow, dense_block_arrow, solve_block_arrow

    rng = np.random.default_rng(0)
    rows = []
    for K in (5, 20):
        p, s = 31, 50
        n = K * p + s
        H, B, g, Hs = [], [], [], np.eye(s)
        for _ in range(K):  # each keyframe's residuals touch its own block and the shared one
            J = rng.normal(size=(300, p + s))
            A = J.T @ J
            H.append(A[:p, :p])
            B.append(A[:p, p:])
            Hs = Hs + A[p:, p:]
            g.append(rng.normal(size=p))
        system = BlockArrow(tuple(H), tuple(B), Hs)
        gv = np.concatenate(g + [rng.normal(size=s)])
        assert n == gv.size
        reps = 50
        t = time.perf_counter()
        for _ in range(reps):
            dx = solve_block_arrow(system, gv)
        t_schur = (time.perf_counter() - t) / reps * 1e3
        A, rhs = dense_block_arrow(system), -gv
        from scipy.linalg import cho_factor, cho_solve

        t = time.perf_counter()
        for _ in range(reps):
            ref = cho_solve(cho_factor(A), rhs)
        t_dense = (time.perf_counter() - t) / reps * 1e3
        err = float(np.abs(dx - ref).max() / np.abs(ref).max())
        rows.append((K, K * p + s, t_schur, t_dense, err))
    return rows


def main(args):
    from femtools.fitting.appearance_linear import albedo_vertices
    from femtools.fitting.build import load_fit_build
    from femtools.options import build_options
    from femtools.tracking.identity import fit_identity_first
    from femtools.tracking.keyframes import fit_identity_keyframes, select_keyframes
    from femtools.tracking.options import TrackOptions

    build = Path(args.build)
    if not (build / "pyramid").is_dir():
        sys.exit(f"{build} is not a finished build (run `femtools build {build}` or `make demo`)")
    fb = load_fit_build(build)
    with tempfile.TemporaryDirectory() as tmp:
        frames, truth, V, read_ms = frames_and_truth(build, Path(tmp), args.frames, args.scale, args.seed,
                                                     args.occluder)
    w, h = frames[0].color_camera.width, frames[0].color_camera.height
    print(f"# bench_track: {len(frames)} frames {w}x{h}, build {build}, repeat {args.repeat}, "
          f"decoding {read_ms:.1f} ms/frame (not counted)\n")
    levels = [s for s in args.levels.split(",") if s]
    full = fb.full
    reg, n0 = full.face_region, full.model.U_exp[0]

    def id_err(alpha):
        return float(np.linalg.norm(full.model.synthesize(alpha, n0) - full.model.synthesize(truth["alpha"][0], n0),
                                    axis=1)[reg].mean())

    def albedo_err(c):
        A = albedo_vertices(full.albedo, truth["albedo_coeffs"][0])
        return float(np.abs(albedo_vertices(full.albedo, c) - A)[reg].mean())

    speed, acc, ident = [], [], {}
    for lv in levels:
        o = TrackOptions(level=lv)
        t = time.perf_counter()
        first = fit_identity_first(fb.level(lv), frames[0], o)  # at the level: the speed table's identity
        ident[lv] = (first, time.perf_counter() - t)
        tracks, cpu, wall = timed_passes(fb, frames, o, first, args.repeat)
        c, wl = float(np.median(cpu[1:])), float(np.median(wall[1:]))
        speed.append((lv, fb.level(lv).n_vertices, c, 1e3 / c, wl, 1e3 / wl))
        a = accuracy(fb, tracks, truth, V, first.alpha)[1:].mean(axis=0)
        acc.append((lv, *[float(x) for x in a], sum(f.status != "tracked" for f in tracks[1:])))
        if lv == levels[0]:
            steps = {k: float(np.median([f.timings.get(k, 0.0) for f in tracks[1:]]))
                     for k in ("associate", "rigid", "solve", "lighting", "color", "total")}
    print("## 1. Speed per level (identity fixed, landmarks + depth + SH lighting per frame)\n")
    table(speed, ["level", "vertices", "CPU ms/frame", "fps (CPU)", "wall ms/frame", "fps (wall)"])
    print(f"Steps at level {levels[0]} (median ms, last pass): " +
          ", ".join(f"{k} {v:.2f}" for k, v in steps.items()) + "\n")
    first2k = ident[levels[0]][0]
    var = []
    for name, kw in (("default", {}), ("colour term on beta", {"terms_color_weight": 1.0}),
                     ("ray-cast visibility", {"terms_visibility": "raycast"}),
                     ("no rigid step", {"rigid_iterations": 0}), ("2 rounds", {"rounds": 2})):
        o = build_options(TrackOptions, {"level": levels[0], **kw})
        tracks, cpu, wall = timed_passes(fb, frames, o, first2k, args.repeat)
        a = accuracy(fb, tracks, truth, V, first2k.alpha)[1:].mean(axis=0)
        var.append((name, float(np.median(cpu[1:])), float(np.median(wall[1:])), *[float(x) for x in a]))
    print(f"Variants at level {levels[0]}:\n")
    table(var, ["variant", "CPU ms/frame", "wall ms/frame", "expression mm", "posed mm", "rotation deg",
                "head centre mm"])
    print("## 2. Accuracy against truth per level (identity from frame 1; mean over frames 2..N)\n")
    table(acc, ["level", "expression mm", "posed mm", "rotation deg", "head centre mm", "re-initialised"])

    print(f"## 3. Identity: frame 1 against K = {args.keyframes} keyframes (level {levels[0]})\n")
    o = TrackOptions(level=levels[0])
    t = time.perf_counter()
    kf = fit_identity_keyframes(fb.level(levels[0]), [frames[i] for i in select_keyframes(len(frames),
                                                                                          args.keyframes)], o)
    kf_s = time.perf_counter() - t
    kf_frames = [frames[i] for i in select_keyframes(len(frames), args.keyframes)]
    t = time.perf_counter()
    kf_full = fit_identity_keyframes(fb.full, kf_frames, o)  # keyframe_level=full
    kf_full_s = time.perf_counter() - t
    t = time.perf_counter()
    first_fit = fit_identity_first(fb.level(levels[0]), frames[0], o, build=fb)  # identity_source=fit
    first_fit_s = time.perf_counter() - t
    rows = []
    for name, idt, secs in (("frame 1 (identity_source=level)", first2k, ident[levels[0]][1]),
                            ("frame 1 (identity_source=fit, default)", first_fit, first_fit_s),
                            (f"K = {args.keyframes}", kf, kf_s),
                            (f"K = {args.keyframes}, keyframe_level=full", kf_full, kf_full_s)):
        tracks, _, _ = run_pass(fb, frames, o, idt)
        a = accuracy(fb, tracks, truth, V, idt.alpha)[1:].mean(axis=0)
        rows.append((name, id_err(idt.alpha), albedo_err(idt.albedo_coeffs), secs, float(a[0]), float(a[1])))
    table(rows, ["identity", "identity error mm", "albedo error (RGB)", "fit s", "tracked expression mm",
                 "tracked posed mm"])

    print(f"## 4. Jitter (level {levels[0]}, identity from frame 1)\n")
    rows = [("truth", true_jitter(fb, truth, V, False), true_jitter(fb, truth, V, True), 0.0, 0.0)]
    for wgt in (0.0, args.smooth):
        o = TrackOptions(level=levels[0], smooth_beta=wgt, smooth_pose=wgt / 10)
        tracks, _, _ = run_pass(fb, frames, o, first2k)
        a = accuracy(fb, tracks, truth, V, first2k.alpha)[1:].mean(axis=0)
        rows.append((f"smooth_beta {wgt:g}, smooth_pose {wgt / 10:g}", jitter(fb, tracks[1:], first2k.alpha, False),
                     jitter(fb, tracks[1:], first2k.alpha, True), float(a[0]), float(a[1])))
    table(rows, ["tracks", "expression accel. mm/frame^2", "posed accel. mm/frame^2", "expression mm",
                 "posed mm"])

    print("## 5. Block-arrow solve: Schur complement against a dense Cholesky of the whole system\n")
    table(schur_vs_dense(), ["keyframes", "unknowns", "Schur ms", "dense ms", "max rel. difference"])


if __name__ == "__main__":
    main(ARGS)
