"""The contour modes on the ICT frames of ``bench_fit_ict.py`` (issue 20, "Which landmarks are these?").

The frames (held-out ICT persons, Kinect-like, ``bench_fit_ict.py``'s cache in ``--work``, made
by it when missing) carry jaw landmarks on the silhouette. Here they are also given the 3-D
convention: the jaw points replaced by ICT's own 17 jaw landmark vertices, projected from the
true mesh whether hidden or not, with 1.5 px noise (``contour: fixed``). Each frame is fitted
(stage 1 of the default schedule: appearance and photometric stages off) with:

- ``silhouette`` landmarks, ``silhouette`` mode (the matched pair of bench_fit_ict);
- ``fixed`` landmarks, ``silhouette`` mode (the mismatch);
- ``fixed`` landmarks, ``fixed`` mode with the build's derived fixed vertices
  (``femtools.fitting.build.build_fixed_contours``: the frontal outline of the mean face);
- ``fixed`` landmarks, ``fixed`` mode with ICT's jaw vertices registered as the fixed vertices
  (``core_rows.use_fixed_contours``: what a semantics naming them would give).

Printed per variant: contour RMS px (the fit's own), landmark RMS px, vertex error (median mm,
face region, vertex to vertex: the topology is the kit's), and the distance of the derived fixed
vertices from ICT's on the mean face.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_contour_mode_ict.py --work /tmp/femtools_bench_ict_fit
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, default=Path("/tmp/femtools_bench_ict_fit"), help="bench_fit_ict's work folder")
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--identities", type=int, default=60)
    p.add_argument("--expressions", type=int, default=29)
    return p.parse_args()


def main():
    a = _args()
    here = Path(__file__).resolve().parent
    sys.path[:0] = [str(here), str(here.parent)]
    from bench_fit_ict import make_frames
    from ict_fit_case import ICT_NPZ, ict_build

    from femtools.datasets.ict import load_ict
    from femtools.fitting.build import load_fit_build
    from femtools.fitting.core_rows import fixed_contours, use_fixed_contours
    from femtools.fitting.energies import FitTermsOptions
    from femtools.fitting.fit import FitOptions, fit_frame
    from femtools.rgbd.folder import read_folder

    ict = load_ict(ICT_NPZ)
    build = load_fit_build(ict_build(a.work, n_identities=a.identities, n_expressions=a.expressions))
    folder = a.work / f"frames_s{a.seed}_n{a.frames}"
    _, truth, _ = make_frames(build, ict, folder, a.frames, a.seed)
    full = build.full
    jaw = np.asarray(ict.landmarks68[:17], np.int64)
    derived = {k: fixed_contours(lv.model, lv.semantics).copy() for k, lv in build.levels.items()}
    mean = full.model.synthesize(full.model.mu_alpha, full.model.mu_beta)
    off = np.linalg.norm(mean[jaw] - mean[derived["full"]], axis=1)
    print(f"derived fixed vertices against ICT's jaw vertices on the mean face: median {np.median(off):.1f} mm, "
          f"max {off.max():.1f} mm")
    ict_on = {k: np.searchsorted(lv.level_to_full, jaw) for k, lv in build.levels.items()}
    for k, lv in build.levels.items():  # ICT's jaw vertices on every level (nearest where decimated away)
        hit = lv.level_to_full[np.minimum(ict_on[k], len(lv.level_to_full) - 1)] == jaw
        if not hit.all():
            d = np.linalg.norm(mean[lv.level_to_full][None] - mean[jaw][:, None], axis=2)
            ict_on[k] = np.where(hit, ict_on[k], d.argmin(axis=1))
    rng = np.random.default_rng(a.seed)
    frames = list(read_folder(folder))
    rows = {}
    for k, fr in enumerate(frames):
        Vc = truth["vertices"][k]
        U = fr.color_camera.project(Vc[jaw]) + rng.normal(0.0, 1.5 * fr.color_camera.width / 640.0, (17, 2))
        L = np.array(fr.landmarks)
        L[:17] = U
        fixed_frame = fr.with_landmarks(L, fr.landmark_scheme, "fixed")
        variants = {"silhouette pts / silhouette": (fr, "silhouette", derived),
                    "fixed pts / silhouette": (fixed_frame, "silhouette", derived),
                    "fixed pts / fixed (derived)": (fixed_frame, "fixed", derived),
                    "fixed pts / fixed (ICT's)": (fixed_frame, "fixed", ict_on)}
        for name, (f, mode, vertices) in variants.items():
            for lk, lv in build.levels.items():
                use_fixed_contours(lv.model, vertices[lk])
            o = FitOptions(appearance_levels=(), photometric_levels=(),
                           terms=replace(FitTermsOptions(), contour_mode=mode))
            r = fit_frame(build, f, o)
            st1 = r.levels[-1].stage1
            e = np.linalg.norm(r.vertices(full.model) - Vc, axis=1)[full.face_region]
            rows.setdefault(name, []).append((st1.contour_rms_px, st1.landmark_rms_px, float(np.median(e))))
        print(f"frame {k} done", flush=True)
    print(f"\n{'landmarks / mode':>30} {'contour RMS px':>14} {'landmark RMS px':>15} {'vertex mm':>9}  (medians)")
    for name, r in rows.items():
        m = np.median(np.array(r), axis=0)
        print(f"{name:>30} {m[0]:14.2f} {m[1]:15.2f} {m[2]:9.3f}")


if __name__ == "__main__":
    main()
