"""Focal-length estimation in the colour-only fit (issue 19): error against yaw and face size.

Synthetic photos of known focal (:mod:`focal_case`: synth-frames' faces, lights, shading and
landmarks in a 1280x960 camera of focal ``--focal``, no depth; the face widths of 100, 200 and
400 px put the face at about 1.4, 0.7 and 0.35 m), each fitted twice from a focal
``--start`` times the true one: with ``estimate_focal`` and without (the wrong focal kept, what a
photo without EXIF gets). Per cell of yaw x face width (px at yaw 0, set by the distance) it
prints, as medians over ``--seeds`` faces:

- ``f err``: the relative error of the estimated focal (before the fall-back), and ``rel std``
  the standard deviation the fit reports for it (``FocalEstimate.std_log``);
- ``fallback``: the share of photos where the fit kept the start (``focal_max_rel_std``);
- ``id err``: the identity error, mm: the fitted shape in the model frame (``alpha, beta``)
  against the true one over the face region, after a rigid alignment (Umeyama, no scale), with
  the estimation / without, and their ratio;
- ``lm``: the landmark RMS of the fit, px, with / without.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_focal.py --build out [--quick]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--build", type=Path, default=Path("out"), help="a femtools build (default: out)")
    p.add_argument("--focal", type=float, default=1200.0, help="true focal, px (1280x960 image)")
    p.add_argument("--start", type=float, default=0.7, help="the fit's starting focal / the true one")
    p.add_argument("--seeds", type=int, default=3, help="faces per cell")
    p.add_argument("--noise", type=float, default=1.0, help="landmark noise, px")
    p.add_argument("--yaws", default="0,15,30,45")
    p.add_argument("--widths", default="100,200,400", help="face widths, px")
    p.add_argument("--max-rel-std", type=float, default=None, help="focal_max_rel_std (default: the option's)")
    p.add_argument("--quick", action="store_true", help="one face per cell, yaws 0,45, widths 100,400")
    return p.parse_args()


def identity_error(fb, fit, V_model_true) -> float:
    """Median distance, mm, over the face region after a rigid alignment of the model-frame shapes."""
    from femtools.solvers.rigid import umeyama

    m, region = fb.full.model, fb.full.face_region
    S = m.synthesize(fit.alpha, fit.beta)[region]
    T = V_model_true[region]
    return float(np.median(np.linalg.norm(umeyama(S, T).apply(S) - T, axis=1)))


def main() -> None:
    a = _args()
    from focal_case import photo_camera, render_photo, with_focal

    from femtools.fitting.build import load_fit_build
    from femtools.fitting.fit import FitOptions, fit_frame
    from femtools.rgbd.synth_frames import read_build

    yaws = (0, 45) if a.quick else tuple(float(v) for v in a.yaws.split(","))
    widths = (100, 400) if a.quick else tuple(float(v) for v in a.widths.split(","))
    seeds = 1 if a.quick else a.seeds
    t0 = time.perf_counter()
    inputs, fb = read_build(a.build), load_fit_build(a.build)
    extra = {} if a.max_rel_std is None else {"focal_max_rel_std": a.max_rel_std}
    on, off = FitOptions(use_depth=False, estimate_focal=True, **extra), FitOptions(use_depth=False)
    print(f"build {a.build}, true focal {a.focal:g} px, start {a.start:g} x, landmark noise {a.noise:g} px, "
          f"focal_max_rel_std {on.focal_max_rel_std:g}, {seeds} face(s) per cell (set-up {time.perf_counter() - t0:.1f} s)")
    print("| yaw deg | face px | f err (median, max) | rel std | fallback | id err with / without mm (ratio) "
          "| lm with / without px |")
    print("|---|---|---|---|---|---|---|")
    t_fit = {"on": 0.0, "off": 0.0}
    for yaw in yaws:
        for w in widths:
            rows = []
            for seed in range(seeds):
                frame, V_true, _ = render_photo(inputs, photo_camera(a.focal, 1280, 960), yaw_deg=yaw, face_px=w,
                                                seed=100 + seed, noise_px=a.noise)
                start = with_focal(frame, a.start * a.focal)
                t = time.perf_counter()
                r_on = fit_frame(fb, start, on)
                t_fit["on"] += time.perf_counter() - t
                t = time.perf_counter()
                r_off = fit_frame(fb, start, off)
                t_fit["off"] += time.perf_counter() - t
                fe = r_on.focal
                rows.append((fe.estimate_px / a.focal - 1.0, fe.std_log, not fe.used, identity_error(fb, r_on, V_true),
                             identity_error(fb, r_off, V_true), r_on.landmark_rms_px, r_off.landmark_rms_px))
            R = np.array(rows, dtype=float)
            med = np.median(R, axis=0)
            worst = R[np.argmax(np.abs(R[:, 0])), 0]
            print(f"| {yaw:g} | {w:g} | {100 * med[0]:+.1f} %, {100 * worst:+.1f} % | {med[1]:.3f} | "
                  f"{int(R[:, 2].sum())}/{len(R)} | {med[3]:.2f} / {med[4]:.2f} ({med[3] / med[4]:.2f}) | "
                  f"{med[5]:.2f} / {med[6]:.2f} |")
    n = len(yaws) * len(widths) * seeds
    print(f"fit time per photo: with {t_fit['on'] / n:.2f} s, without {t_fit['off'] / n:.2f} s "
          f"(ratio {t_fit['on'] / max(t_fit['off'], 1e-9):.2f}); total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
