"""Benchmark of the photometric refinement (issue 9, stage 5, paper III-A): time and vertex error.

Usage::

    .venv/bin/femtools synth-frames out /tmp/photometric/frames --n-sequences 1 --n-frames 4 \\
        --motion independent --seed 3 --no-qa
    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_fit_photometric.py --build out \\
        --frames /tmp/photometric/frames [--n 4] [--repeat 1] [--sweep]

Frames: a ``femtools synth-frames`` output at 640x480 (Kinect v1 noise, colour noise 0.01 and
8-bit steps, order-2 SH light, one person and pose per frame); without ``--frames`` they are
written to a temporary folder with the options above. The 160x120 image is the fit's own image
pyramid level of each frame (:func:`femtools.fitting.frame_pyramid.downsample_frame`: 4x4 block
means, as ``femtools fit`` pairs it with the 2K level).

Per case (the 2K level at 160x120, the full model at 640x480) and frame: stage 1
(:func:`fit_landmarks_depth`, default options, from the rigid start), the appearance at its
geometry (:func:`fit_appearance`, default options: order-1 SH, as ``femtools fit``), then
:func:`refine_photometric` (default options) with

- ``fitted``: the fitted albedo and lighting (what ``femtools fit`` does);
- ``true``: the true albedo (``AlbedoModel.synthesize`` of the true coefficients, as
  synth-frames renders it) and the true order-2 SH (the refinement alone, appearance exact).

Reported: ms per refinement (minimum over ``--repeat``; the 2-core VM is shared), LM steps and
rounds, colour samples, and the vertex error against the true posed full-resolution mesh over the
face region (:func:`~femtools.fitting.landmarks_depth.face_region`), median and p95 pooled over
the frames, before (stage 1) and after. A level's ``alpha, beta`` are scored on the full model
(level vertices are rows of it).

``--sweep`` adds variants of the refinement on the full model at 640x480, with the fitted and with
the true appearance: the sample kinds (pixel / point / vertex), the image blur of the point
samples, the normal derivative, the colour sigma, the loss, the view-cosine gate, the rounds, the
kept terms' weights and a sample budget.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import _blas  # benchmarks/_blas.py, beside this script


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--build", default="out", help="a finished femtools build (default: out)")
    p.add_argument("--frames", default=None, help="a femtools synth-frames output at 640x480 (default: written here)")
    p.add_argument("--n", type=int, default=4, help="frames used")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--sweep", action="store_true")
    _blas.add_option(p)
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
_blas.limit(ARGS)

import numpy as np  # noqa: E402


def frames_of(build: Path, frames_dir: Path | None, tmp: Path, n: int):
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    if frames_dir is None:
        frames_dir = tmp / "frames"
        synth_frames_stage(build, frames_dir, preset_options("default", n_sequences=1, n_frames=n, seed=3,
                                                             motion="independent", qa=False))
    seq = read_synth_frames(frames_dir).sequences[0]
    return list(seq.frames())[:n], seq.truth(), np.asarray(seq.vertices(), np.float64)


def prepare(level, frame):
    """Stage 1 and the fitted appearance at its geometry (as ``femtools fit`` does)."""
    from femtools.fitting.appearance import AppearanceOptions, fit_appearance
    from femtools.fitting.appearance_linear import albedo_vertices
    from femtools.fitting.appearance_pixels import face_samples
    from femtools.fitting.landmarks_depth import fit_landmarks_depth

    s1 = fit_landmarks_depth(level.model, frame, level.semantics)
    o = AppearanceOptions()
    # every face pixel (no occlusion test, no budget): the frames have no occluder
    samples = face_samples(level, frame, s1.R, s1.t, s1.alpha, s1.beta, o, occlusion_mm=0.0, max_pixels=None)
    app = fit_appearance(samples, level.albedo, o)
    return s1, albedo_vertices(level.albedo, app.albedo_coeffs), app.sh


def errors(fit, full, truth_V):
    return np.linalg.norm(fit.vertices(full.model) - truth_V, axis=1)[full.face_region]


def run(level, frame, s1, albedo, sh, options, repeat):
    from femtools.fitting.photometric import refine_photometric

    best, fit = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        fit = refine_photometric(level, frame, s1, albedo, sh, options, pairs=s1.depth_pairs)
        best = min(best, time.perf_counter() - t0)
    return best, fit


def _samples(level, frame, fit, options):
    from femtools.fitting.photometric_samples import color_samples
    from femtools.geometry.raycast import Renderer

    V = level.model.synthesize(fit.alpha, fit.beta)
    return len(color_samples(Renderer(frame.color_camera, level.faces), V, fit.pose, level.face_region,
                             kind=options.samples, min_view_cos=options.min_view_cos))


def table(build, frames, truth, Vt, repeat):
    from femtools.fitting.frame_pyramid import downsample_frame
    from femtools.fitting.photometric import PhotometricOptions

    o = PhotometricOptions()
    full = build.full
    print("\n1. refine_photometric (default options) after stage 1 and the appearance fit; vertex error over the "
          "face region vs truth, mm")
    print(f"{'level':>6} {'image':>8} {'appearance':>10} {'ms':>7} {'LM steps':>8} {'rounds':>6} {'samples':>7} "
          f"{'before med':>10} {'p95':>6} {'after med':>9} {'p95':>6} {'conv':>5}")
    cached = {}
    for name, scale in (("2000", 0.25), ("full", 1.0)):
        level = build.level(name)
        prepared = []
        for i, fr in enumerate(frames):
            f = downsample_frame(fr, scale)
            s1, alb, sh = prepare(level, f)
            prepared.append((f, s1, alb, sh, level.albedo.synthesize(truth["albedo_coeffs"][i]), truth["sh"][i]))
        cached[name] = prepared
        for which in ("fitted", "true"):
            before, after, ts, it, rd, ns, conv = [], [], [], [], [], [], 0
            for i, (f, s1, alb, sh, alb_t, sh_t) in enumerate(prepared):
                a, s = (alb, sh) if which == "fitted" else (alb_t, sh_t)
                t, fit = run(level, f, s1, a, s, o, repeat)
                before.append(errors(s1, full, Vt[i]))
                after.append(errors(fit, full, Vt[i]))
                ts.append(t)
                it.append(fit.iterations)
                rd.append(fit.rounds)
                ns.append(_samples(level, f, fit, o))
                conv += fit.converged
            b, e = np.concatenate(before), np.concatenate(after)
            cam = prepared[0][0].color_camera
            print(f"{name:>6} {cam.width}x{cam.height:<4} {which:>10} {1e3 * np.mean(ts):7.0f} {np.mean(it):8.1f} "
                  f"{np.mean(rd):6.1f} {np.mean(ns):7.0f} {np.median(b):10.3f} {np.percentile(b, 95):6.3f} "
                  f"{np.median(e):9.3f} {np.percentile(e, 95):6.3f} {conv}/{len(prepared)}")
    return cached


def sweep(build, cached, Vt):
    from dataclasses import replace

    from femtools.fitting.photometric import PhotometricOptions

    full = build.full
    base = PhotometricOptions()
    variants = {
        f"defaults (pixel samples, cauchy 0.05, sigma {base.color_sigma:g})": {},
        "point samples (image gradients)": dict(samples="point"),
        "point samples, image blur 1 px": dict(samples="point", smooth_px=1.0),
        "vertex samples (Face2Face)": dict(samples="vertex"),
        "no normal derivative": dict(normal_jacobian=False),
        "color_sigma 0.02": dict(color_sigma=0.02),
        "color_sigma 0.08": dict(color_sigma=0.08),
        "linear loss": dict(loss="linear"),
        "huber 0.05": dict(loss="huber"),
        "min_view_cos 0": dict(min_view_cos=0.0),
        "min_view_cos 0.5": dict(min_view_cos=0.5),
        "rounds 2": dict(rounds=2),
        "depth_weight 0.5": dict(depth_weight=0.5),
        "landmark_weight 0 (depth, colour, priors)": dict(landmark_weight=0.0),
        "max_samples 500": dict(max_samples=500),
    }
    print("\n2. variants, full model at 640x480: vertex error median / p95 mm, mean ms and LM steps")
    print(f"{'variant':>46} {'fitted appearance':>17} {'true appearance':>15} {'ms':>6} {'LM steps':>8}")
    for label, kw in variants.items():
        o = replace(base, **kw)
        E, ts, it = {"fitted": [], "true": []}, [], []
        for i, (f, s1, alb, sh, alb_t, sh_t) in enumerate(cached["full"]):
            for which, a, c in (("fitted", alb, sh), ("true", alb_t, sh_t)):
                t, fit = run(build.full, f, s1, a, c, o, 1)
                E[which].append(errors(fit, full, Vt[i]))
                ts.append(t)
                it.append(fit.iterations)
        cols = [f"{np.median(np.concatenate(v)):.3f} / {np.percentile(np.concatenate(v), 95):.3f}" for v in E.values()]
        print(f"{label:>46} {cols[0]:>17} {cols[1]:>15} {1e3 * np.mean(ts):6.0f} {np.mean(it):8.1f}")


def main(args):
    from femtools.fitting.build import load_fit_build

    build = load_fit_build(args.build, levels=["full", "2000"])
    with tempfile.TemporaryDirectory() as tmp:
        frames, truth, Vt = frames_of(Path(args.build), None if args.frames is None else Path(args.frames),
                                      Path(tmp), args.n)
        print(f"{len(frames)} frames, yaw {np.round(truth['angles_deg'][:len(frames), 1], 1).tolist()} deg; "
              f"build {args.build}: full {build.full.n_vertices} vertices, 2K level {build.level(2000).n_vertices}")
        cached = table(build, frames, truth, Vt, args.repeat)
        if args.sweep:
            sweep(build, cached, Vt)


if __name__ == "__main__":
    main(ARGS)
