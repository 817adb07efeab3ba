"""Physical appearance (issue 20): the one-frame fit with the light and albedo constraints against
without, on frames whose albedo the model spans and on frames whose albedo it does not.

Variants (``femtools.fitting.fit.FitOptions`` with these ``AppearanceOptions``):

- ``free``: ``light_normals=0, albedo_in_range=False`` (the fit before issue 20);
- ``light``: the irradiance constraint alone (``albedo_in_range=False``);
- ``physical``: the default (irradiance >= 0 on 4096 camera-facing normals, albedo in [0, 1] on
  the face region).

Cases:

- ``synth``: ``femtools synth-frames`` frames of a femtools build (``--build``; independent
  frames, yaw up to 45 deg, Kinect noise, 640x480: ``bench_fit.frames``), whose albedo is the
  model's and whose light is synth-frames' ambient + directional;
- ``ict``: frames of held-out ICT-FaceKit persons with an albedo of their own, outside the model's
  span (``ict_fit_case.py``: the ICT build cached in ``--ict-work``, the frames rendered here in
  memory with their light and albedo); skipped when the ICT data is absent;
- ``ict-stripes``: the same frames with the green albedo replaced by vertical stripes of 0.05
  and 0.95 (:func:`striped_green`): the case where the unconstrained fit's green light turns
  negative on part of the camera-facing hemisphere.

Per frame and variant: ``minE/med``, the smallest over the channels of the minimum irradiance
over 20000 random camera-facing normals divided by the channel's median there; ``out[0,1]``, the fraction
of face-region vertices with an albedo channel outside [0, 1]; ``light err``, the relative RMS of
the irradiance over those normals against the truth after the one overall scale ``k`` that
``albedo x light`` leaves free (``k`` fitted by least squares); ``albedo RMS``, per-vertex RGB over
the face region against the truth (times ``k``); landmark RMS (px), depth RMS (mm), vertex error
and point-to-surface medians (mm, face region, against the true posed mesh). Ratios are
``physical / free`` of the medians over frames. Variants interleave frame by frame.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_fit_light.py --build out [--frames 8] [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

VARIANTS = {"free": dict(light_normals=0, albedo_in_range=False), "light": dict(albedo_in_range=False),
            "physical": {}}
COLS = ("minE/med", "out[0,1]", "light err", "albedo RMS", "lm px", "depth mm", "v2v mm", "p2s mm", "s/fit")


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--build", type=Path, default=Path("out"), help="a femtools build for the synth case")
    p.add_argument("--work", type=Path, default=Path("/tmp/femtools_bench_fit_light"), help="synth-frames cache")
    p.add_argument("--ict-work", type=Path, default=Path("/tmp/femtools_bench_ict_fit"),
                   help="bench_fit_ict.py's cache folder (its build is reused; built there when absent)")
    p.add_argument("--frames", type=int, default=8, help="frames per case")
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--cases", default="synth,ict,ict-stripes", help="comma list of synth, ict, ict-stripes")
    p.add_argument("--quick", action="store_true", help="3 frames per case")
    return p.parse_args()


def light_figures(sh_fit, sh_true):
    """``(min E / median over channels' worst, relative RMS error after the free scale, scale k)``."""
    from femtools.geometry import sh

    # random camera-facing normals, not the constraint's lattice: the figure shows the dips between its normals
    N = np.random.default_rng(0).standard_normal((40000, 3))
    N = N[N[:, 2] <= 0] / np.linalg.norm(N[N[:, 2] <= 0], axis=1, keepdims=True)
    E, T = sh.irradiance(N, sh_fit), sh.irradiance(N, sh_true)
    k = float(np.sum(E * T) / np.sum(E * E))
    return float(np.min(E.min(axis=0) / np.median(E, axis=0))), float(np.sqrt(np.mean((k * E - T) ** 2) / np.mean(T ** 2))), k


def figures(build, frame, albedo_true, sh_true, V_true, F_true, appearance):
    from dataclasses import replace

    from ict_fit_case import surface_distance

    from femtools.fitting.fit import FitOptions, fit_frame

    full = build.full
    region = np.asarray(full.face_region)
    o = FitOptions()
    t0 = time.perf_counter()
    r = fit_frame(build, frame, replace(o, appearance=replace(o.appearance, **appearance)))
    dt = time.perf_counter() - t0
    P = r.vertices(full.model)[region]
    min_e, l_err, k = light_figures(r.sh, sh_true)
    alb = r.albedo(full.albedo)[region]
    out = float(np.mean(((alb < 0) | (alb > 1)).any(axis=1)))
    a_err = float(np.sqrt(np.mean((k * alb - albedo_true[region]) ** 2)))
    return (min_e, out, l_err, a_err, r.landmark_rms_px, r.depth_rms_mm,
            float(np.median(np.linalg.norm(P - V_true[region], axis=1))),
            float(np.median(surface_distance(P, V_true, F_true))), dt)


def synth_case(a):
    from bench_fit import frames

    from femtools.fitting.appearance_linear import albedo_vertices
    from femtools.fitting.build import load_fit_build

    b = load_fit_build(a.build)
    fr, truth, V = frames(a.build, a.work, a.frames, a.seed)
    F = b.full.faces
    for k, f in enumerate(fr):
        # synth-frames renders the model's albedo clipped to [0, 1]: that is the truth
        yield b, f, np.clip(albedo_vertices(b.full.albedo, truth["albedo_coeffs"][k]), 0, 1), truth["sh"][k], V[k], F


def striped_green(albedo: np.ndarray, V: np.ndarray) -> np.ndarray:
    """The frame's albedo with its green channel replaced by vertical stripes of 0.05 and 0.95
    (about 38 mm a period across the face, ICT model axes): far outside the model's smooth span."""
    A = np.array(albedo, dtype=np.float64)
    A[:, 1] = 0.5 + 0.45 * np.sign(np.sin(V[:, 0] / 6.0))
    return A


def ict_case(a, stripes: bool = False):
    import ict_fit_case
    from ict_fit_case import ICT_NPZ, IctFrameRenderer, frame_specs, ict_build

    from femtools.datasets.ict import load_ict
    from femtools.fitting.build import load_fit_build

    if not ICT_NPZ.is_file():
        print(f"ict case skipped: {ICT_NPZ} absent")
        return
    b = load_fit_build(ict_build(a.ict_work))
    ict = load_ict(ICT_NPZ)
    r = IctFrameRenderer(ict, b.full.semantics)
    own = ict_fit_case.frame_albedo
    if stripes:  # the renderer looks the albedo up in its module: swap it there for these frames
        ict_fit_case.frame_albedo = lambda V, lm, seed: striped_green(own(V, lm, seed), V)
    try:
        outs = [r.render(spec, seed=0) for spec in frame_specs(ict, a.frames, seed=0)]
    finally:
        ict_fit_case.frame_albedo = own
    for o in outs:
        yield b, o["frame"], np.asarray(o["albedo"], np.float64), o["sh"], np.asarray(o["vertices"], np.float64), o["faces"]


def main():
    a = _args()
    if a.quick:
        a.frames = 3
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores (shared with other jobs), python "
          f"{platform.python_version()}, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")
    cases = {"synth": synth_case, "ict": ict_case, "ict-stripes": lambda a: ict_case(a, stripes=True)}
    for case in a.cases.split(","):
        table = {v: [] for v in VARIANTS}
        for i, (b, f, alb, sh_true, V, F) in enumerate(cases[case](a)):
            for name, app in VARIANTS.items():
                row = figures(b, f, alb, sh_true, V, F, app)
                table[name].append(row)
                print(f"{case} frame {i} {name:>8}: " + "  ".join(f"{c} {x:.3f}" for c, x in zip(COLS, row)), flush=True)
        if not table["free"]:
            continue
        print(f"\n{case}: medians over {len(table['free'])} frames (minE/med: the worst frame's)")
        print(f"{'variant':>10} " + " ".join(f"{c:>10}" for c in COLS))
        med = {}
        for name, rows in table.items():
            t = np.array(rows, float)
            med[name] = np.r_[t[:, 0].min(), t[:, 1].max(), np.median(t[:, 2:], axis=0)]
            print(f"{name:>10} " + " ".join(f"{x:10.3f}" for x in med[name]))
        ratio = med["physical"][2:] / med["free"][2:]
        print(f"{'phys/free':>10} {'':>10} {'':>10} " + " ".join(f"{x:10.3f}" for x in ratio) + "\n")


if __name__ == "__main__":
    main()
