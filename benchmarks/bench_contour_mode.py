"""Which landmarks are these? Both kinds of jaw landmarks, fitted in both contour modes (issue 20).

Frames: ``femtools synth-frames`` of BUILD, independent frames (every frame a new person,
expression, light and pose), yaw up to 45 degrees, 640x480 Kinect-like, written twice from the
same seed: with ``landmarks.contour = silhouette`` (the jaw points on the visible outline, as
2-D detectors give them) and ``fixed`` (each jaw point one fixed vertex projected, as 3-D
annotations give them). Every frame is fitted (stage 1 of the default schedule: landmarks,
contours, depth and priors; ``--no-depth`` adds a landmark-only fit) with
``contour_mode = silhouette`` and ``fixed``.

Per kind x mode x |yaw| bin it prints the median over frames of:

- contour RMS, px: the fit's own contour residual (point-to-line in silhouette mode,
  point-to-point in fixed mode), what a fit reports;
- jaw error, px: the RMS distance between the true jaw points (noise-free) and the fitted
  model's projection of the vertices they came from: the same measure for both modes;
- landmark RMS, px (the 49 inner landmarks);
- vertex error, mm: median over the face region of the fitted full-model mesh against the true
  one; and after a similarity alignment of the two (Umeyama with scale: without depth a fit's
  distance and size are one unknown, which the first figure then mostly measures).

The matched pairs (silhouette/silhouette, fixed/fixed) are the baseline the mismatched ones are
compared with, as ratios.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_contour_mode.py --build out --quick
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

BINS = ((0.0, 15.0), (15.0, 30.0), (30.0, 45.01))
KINDS = ("silhouette", "fixed")


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--build", type=Path, default=Path("out"), help="a femtools build (default: out)")
    p.add_argument("--work", type=Path, default=Path("/tmp/femtools_bench_contour_mode"), help="frames")
    p.add_argument("--frames", type=int, default=18, help="frames per kind")
    p.add_argument("--quick", action="store_true", help="6 frames per kind")
    p.add_argument("--seed", type=int, default=20)
    p.add_argument("--no-depth", action="store_true", help="also fit without depth (landmarks and contours only)")
    return p.parse_args()


def frames(build: Path, work: Path, kind: str, n: int, seed: int):
    from femtools.options import replace_flat
    from femtools.rgbd.synth_frames import SynthFramesOptions, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    out = work / f"frames_{kind}_{n}_{seed}"
    if not (out / "synth_frames.json").is_file():
        o = SynthFramesOptions()
        for k, v in {"n_sequences": 1, "n_frames": n, "motion": "independent", "seed": seed, "qa": False,
                     "pose_yaw_deg": 45.0, "pose_pitch_deg": 10.0, "landmarks_contour": kind}.items():
            o = replace_flat(o, k, v, where=k)
        synth_frames_stage(build, out, o)
    s = read_synth_frames(out).sequences[0]
    return list(s.frames()), s.truth(), np.asarray(s.vertices(), np.float64)


def measure(b, frame, truth, k, V, options):
    """(contour RMS px, jaw error px, landmark RMS px, vertex median mm, aligned vertex median mm) of one fit."""
    from femtools.fitting.fit import fit_frame
    from femtools.solvers.rigid import umeyama

    full = b.full
    r = fit_frame(b, frame, options)
    st1 = r.levels[-1].stage1
    Vf = r.vertices(full.model)
    idx, uv = truth["landmark_vertices"][k][49:], truth["landmarks_true"][k][49:]
    ok = (idx >= 0) & np.isfinite(uv).all(axis=1)
    jaw = np.linalg.norm(frame.color_camera.project(Vf[idx[ok]]) - uv[ok], axis=1)
    A, B = Vf[full.face_region], V[k][full.face_region]
    e = np.linalg.norm(A - B, axis=1)
    T = umeyama(A, B, scale=True)
    e_al = np.linalg.norm(T.s * A @ T.R.T + T.t - B, axis=1)
    return (st1.contour_rms_px, float(np.sqrt(np.mean(jaw ** 2))), st1.landmark_rms_px, float(np.median(e)),
            float(np.median(e_al)))


def main():
    a = _args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from femtools.fitting.build import load_fit_build
    from femtools.fitting.energies import FitTermsOptions
    from femtools.fitting.fit import FitOptions

    n = 6 if a.quick else a.frames
    b = load_fit_build(a.build)
    depths = (True, False) if a.no_depth else (True,)
    data = {kind: frames(a.build, a.work, kind, n, a.seed) for kind in KINDS}
    yaws = np.abs(data["fixed"][1]["angles_deg"][:, 1])
    print(f"build {a.build}: {b.full.n_vertices} vertices, levels {', '.join(b.levels)}; {n} frames per kind, "
          f"|yaw| " + ", ".join(f"{y:.0f}" for y in yaws) + " deg")
    rows = {}
    for depth in depths:
        for kind in KINDS:
            fr, truth, V = data[kind]
            for mode in KINDS:
                o = FitOptions(appearance_levels=(), photometric_levels=(), use_depth=depth,
                               terms=FitTermsOptions(contour_mode=mode))
                rows[depth, kind, mode] = [measure(b, f, truth, k, V, o) for k, f in enumerate(fr)]
                print(f"depth={depth!s:5} landmarks={kind:10} mode={mode:10} done", flush=True)
    print(f"\n{'depth':>5} {'landmarks':>10} {'mode':>10} {'|yaw| deg':>9} {'n':>2} {'contour RMS px':>14} "
          f"{'jaw err px':>10} {'landmark RMS px':>15} {'vertex mm':>9} {'aligned mm':>10}")
    for (depth, kind, mode), r in rows.items():
        r = np.array(r)
        for lo, hi in BINS + ((0.0, 45.01),):
            sel = (yaws >= lo) & (yaws < hi)
            if not sel.any():
                continue
            m = np.median(r[sel], axis=0)
            label = "all" if (lo, hi) == (0.0, 45.01) else f"{lo:.0f}-{min(hi, 45):.0f}"
            print(f"{depth!s:>5} {kind:>10} {mode:>10} {label:>9} {sel.sum():2d} {m[0]:14.2f} {m[1]:10.2f} "
                  f"{m[2]:15.2f} {m[3]:9.3f} {m[4]:10.3f}")
    print("\nmismatched / matched (medians over all frames): contour RMS, jaw error, vertex error (aligned)")
    for depth in depths:
        for kind in KINDS:
            other = KINDS[1 - KINDS.index(kind)]
            mis, mat = np.median(rows[depth, kind, other], axis=0), np.median(rows[depth, kind, kind], axis=0)
            print(f"depth={depth!s:5} {kind} landmarks, {other} mode / {kind} mode: contour {mis[0] / mat[0]:.2f}x  "
                  f"jaw {mis[1] / mat[1]:.2f}x  vertex {mis[3] / mat[3]:.2f}x ({mis[4] / mat[4]:.2f}x)")


if __name__ == "__main__":
    main()
