"""Before/after in one run: the solver paths of issue 18 (the one LM, the one rotation step, the one
pinhole projection) measured on two checkouts of femtools, interleaved on the same data.

Usage::

    .venv/bin/python benchmarks/bench_versions.py --build out --base /path/to/other/checkout \\
        [--frames 30] [--rounds 3] [--only track,keyframes,appearance]

Without ``--base`` only this checkout is measured. Each measurement runs in a fresh subprocess
with ``PYTHONPATH`` set to the checkout (so the two never share a module), one checkout after the
other, ``--rounds`` times; times are the minimum over the rounds (the machine is shared), the
other figures come from the last round (they do not change between rounds). BLAS is limited to
one thread (``--blas-threads``). The frames: one smooth ``femtools synth-frames`` sequence of
``--build`` (Kinect noise, 640x480), rendered once into a temporary folder.

Measurements:

- ``track``: milliseconds per frame of :meth:`Tracker.push` at the 2K level (identity from frame
  1 at the level, not counted), CPU and wall: median over frames 2..N of the best of 3 passes;
  the mean posed vertex error against the truth (mm, face region); and the CPU microseconds of
  one evaluation of a frame's objective with all its terms (cost and Jacobian, the depth lookup,
  a retraction), the path the pinhole and rotation changes touch.
- ``keyframes``: :func:`fit_identity_keyframes` on 5 keyframes at the 2K level: identity error
  (neutral-expression mesh against the truth's, mm, face region, as ``bench_track.py``), the
  RMS of ``(alpha - alpha*) / sigma_alpha``, the joint cost at the start and end, the LM steps
  tried, the Schur solves' and the whole fit's time.
- ``appearance``: :func:`fit_appearance` with its joint steps (order 2, the ``sensor`` image of
  ``bench_fit_appearance.py``, the full model at 640x480 and the 2K level at 160x120): the colour
  RMS of the fit, the albedo RMS error, the joint steps tried and accepted, their time, and the
  final energy.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
MEASURES = ("track", "keyframes", "appearance")


def _frames(frames_dir: Path):
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    s = read_synth_frames(frames_dir).sequences[0]
    return list(s.frames()), s.truth(), s.vertices()


def measure_track(build: Path, frames_dir: Path) -> dict:
    import numpy as np

    from femtools.fitting.build import load_fit_build
    from femtools.tracking.identity import fit_identity_first
    from femtools.tracking.options import TrackOptions
    from femtools.tracking.tracker import Tracker

    fb = load_fit_build(build)
    frames, _, V = _frames(frames_dir)
    o = TrackOptions(level="2000")
    first = fit_identity_first(fb.level("2000"), frames[0], o)
    cpu = wall = None
    for _ in range(3):
        tr = Tracker(fb, o, identity=first)
        c, w, tracks = [], [], []
        for fr in frames:
            c0, w0 = time.process_time(), time.perf_counter()
            tracks.append(tr.push(fr))
            c.append((time.process_time() - c0) * 1e3)
            w.append((time.perf_counter() - w0) * 1e3)
        cpu = np.array(c) if cpu is None else np.minimum(cpu, c)
        wall = np.array(w) if wall is None else np.minimum(wall, w)
    reg = fb.full.face_region
    posed = [np.linalg.norm(ft.vertices(fb.full.model, first.alpha) - np.asarray(V[i], float), axis=1)[reg].mean()
             for i, ft in enumerate(tracks)]
    return {"cpu_ms_per_frame": float(np.median(cpu[1:])), "wall_ms_per_frame": float(np.median(wall[1:])),
            "posed_mm": float(np.mean(posed[1:])), **_problem_evaluation(fb, frames[5], tracks[5], first)}


def _problem_evaluation(fb, frame, ft, identity) -> dict:
    """CPU microseconds of one evaluation of a frame's objective with every term (landmarks, depth,
    colour), its depth and colour lookups and a retraction: the per-frame path that the pinhole
    and rotation changes touch, without the tracker's other work."""
    import numpy as np

    from femtools.fitting.init import inner_landmarks
    from femtools.tracking.problem import TrackProblem
    from femtools.tracking.rig import ExpressionRig, FrameData

    rig = ExpressionRig(fb.level("2000"), identity.alpha, identity.albedo_coeffs)
    fd = FrameData.from_frame(frame)
    L = inner_landmarks(frame)
    ok = np.isfinite(L).all(axis=1)
    X = rig.shape(ft.beta) @ ft.R.T + ft.t
    v = np.flatnonzero(rig.face_region & (rig.normals(X)[:, 2] < 0))
    q = fd.depth_points(X[v])
    keep = np.isfinite(q).all(axis=1)
    v, q = v[keep], q[keep]
    n = rig.normals(X)[v]
    color = {"vertices": v, "shading": fd.colors(X[v]), "weight": 1.0, "loss": "huber", "scale": 0.1}
    pr = TrackProblem(rig, fd.color_camera, rig.landmarks[ok], L[ok], v, q, n, w_landmark=1.0, w_depth=1.0,
                      depth_loss="huber", depth_scale=2.0, lambda_exp=1.0, color=color, frame=fd, R0=ft.R)
    x = np.concatenate([np.zeros(3), ft.t, ft.beta])
    dx = np.full(x.size, 1e-4)
    reps = 200
    c0 = time.process_time()
    for _ in range(reps):
        pr.blocks(x, True)
        pr.blocks(x, False)
        fd.depth_points(X[v])
        pr.retract(x, dx)
    return {"evaluation_cpu_us": (time.process_time() - c0) / reps * 1e6, "rows": int(v.size)}


def measure_keyframes(build: Path, frames_dir: Path) -> dict:
    import numpy as np

    from femtools.fitting.build import load_fit_build
    from femtools.tracking.keyframes import fit_identity_keyframes, select_keyframes
    from femtools.tracking.options import TrackOptions

    fb = load_fit_build(build)
    frames, truth, _ = _frames(frames_dir)
    t0 = time.perf_counter()
    kf = fit_identity_keyframes(fb.level("2000"), [frames[i] for i in select_keyframes(len(frames), 5)],
                                TrackOptions(level="2000"))
    secs = time.perf_counter() - t0
    m, reg, n0 = fb.full.model, fb.full.face_region, fb.full.model.U_exp[0]
    a_true = truth["alpha"][0]
    err = np.linalg.norm(m.synthesize(kf.alpha, n0) - m.synthesize(a_true, n0), axis=1)[reg].mean()
    return {"identity_mm": float(err),
            "alpha_rms_sigma": float(np.sqrt(np.mean(((kf.alpha - a_true) / m.sigma_alpha) ** 2))),
            "cost_start": kf.info["cost_start"], "cost_end": kf.info["cost_end"], "lm_steps": kf.info["lm_steps"],
            "schur_solve_ms": kf.info["schur_solve_ms"], "fit_s": secs}


def measure_appearance(build: Path, frames_dir: Path) -> dict:
    import numpy as np

    sys.path.insert(0, str(HERE))
    import bench_fit_appearance as bfa

    import femtools.fitting.appearance_joint as aj
    from femtools.fitting.appearance import AppearanceOptions, fit_appearance, pixel_samples
    from femtools.geometry.camera import Camera
    from femtools.geometry.raycast import Renderer

    levels = bfa._load(build)
    _, _, model = levels["full"]
    rng = np.random.default_rng(0)
    c_true = rng.standard_normal(model.n_components)
    big, small, mask = bfa._images(*levels["full"][:2], model.synthesize(c_true), 2, rng)
    L = bfa._light(2)
    seen = {}
    inner = aj.refine_joint

    def spy(*args, **kw):
        t0 = time.perf_counter()
        out = inner(*args, **kw)
        seen.update(steps=out[2]["steps"], accepted=len(out[2]["energy_history"]) - 1,
                    joint_ms=(time.perf_counter() - t0) * 1e3)
        return out

    aj.refine_joint = spy
    out = {}
    kinect = Camera.kinect_v1()
    for case, (Vc, Fc, mc), cam, img, m in (("full@640", levels["full"], kinect, big["sensor"], None),
                                          ("2K@160", levels["2K"], kinect.scaled(0.25), small["sensor"], mask)):
        s = pixel_samples(Renderer(cam, Fc).cast(Vc, bfa._pose()), Fc, img, mask=m)
        fit = fit_appearance(s, mc, AppearanceOptions(order=2))
        _, _, a_err, _, _ = bfa._errors(fit, s, mc, c_true, L, mc.synthesize(c_true))
        out[case] = {"colour_rms": float(fit.lighting.residual_rms), "albedo_rms": float(a_err),
                     "joint_steps": seen["steps"], "joint_accepted": seen["accepted"], "joint_ms": seen["joint_ms"],
                     "energy": float(fit.albedo.energy)}
    return out


def _worker(args) -> None:
    fn = {"track": measure_track, "keyframes": measure_keyframes, "appearance": measure_appearance}[args.worker]
    print(json.dumps(fn(Path(args.build), Path(args.frames_dir))))


def _run(checkout: Path, what: str, args, frames_dir: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(checkout))
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, args.blas_threads)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", what, "--build", str(args.build),
           "--frames-dir", str(frames_dir)]
    res = subprocess.run(cmd, env=env, cwd=checkout, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k} "))
        else:
            out[prefix + k] = v
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--build", default="out", type=Path)
    p.add_argument("--base", type=Path, help="the other checkout (its repository root)")
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--only", default=",".join(MEASURES))
    p.add_argument("--blas-threads", default="1")
    p.add_argument("--worker", choices=MEASURES, help=argparse.SUPPRESS)
    p.add_argument("--frames-dir", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        return _worker(args)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", args.blas_threads)
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage

    checkouts = {"after": HERE.parent}
    if args.base:
        checkouts = {"before": args.base.resolve(), **checkouts}
    with tempfile.TemporaryDirectory() as tmp:
        frames_dir = Path(tmp) / "frames"
        synth_frames_stage(args.build, frames_dir, preset_options("default", n_sequences=1, n_frames=args.frames,
                                                                   scale=1.0, seed=0, qa=False))
        for what in [w for w in args.only.split(",") if w]:
            runs = {name: [] for name in checkouts}
            for _ in range(args.rounds):
                for name, path in checkouts.items():
                    runs[name].append(_flat(_run(path, what, args, frames_dir)))
            print(f"\n## {what} ({args.rounds} rounds, " + ", ".join(f"{n}: {p}" for n, p in checkouts.items()) + ")\n")
            cols = list(checkouts) + (["after / before"] if args.base else [])
            print("| figure | " + " | ".join(cols) + " |")
            print("|---" * (len(cols) + 1) + "|")
            for key in runs["after"][-1]:
                timed = key.endswith(("_ms", "_s", "_us", "per_frame"))
                vals = [min(r[key] for r in runs[n]) if timed else runs[n][-1][key] for n in checkouts]
                row = [key + (" (min)" if timed else "")] + [f"{v:.4g}" if timed else f"{v:.6g}" for v in vals]
                if args.base:
                    row.append(f"{vals[1] / vals[0]:.3f}" if vals[0] else "-")
                print("| " + " | ".join(row) + " |")

if __name__ == "__main__":
    main()
