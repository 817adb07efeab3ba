"""Benchmark of the multi-photo identity fit (issue 19): identity error against the number of photos.

Usage::

    .venv/bin/python benchmarks/bench_photos_identity.py [--build out] [--seeds 4] [--photos 1,3,7]
                                                         [--level full] [--quick] [--blas-threads 1]

Photos: synthetic colour photos of one identity per seed (``femtools synth-frames``' renderer and
draws: the identity, albedo, expression per photo and lighting per photo from the model priors,
Kinect-like colour sensor noise, the landmark noise of synth-frames, 1.5 px at 640x480), depth
dropped. The yaws spread evenly over -45..45 deg (one photo: frontal), pitch and roll small random;
the photos alternate between 640x480 and 480x360 cameras, so each photo keeps its own camera.

Each count of photos is fitted jointly (:func:`femtools.tracking.photos.fit_photos`). The identity
error is the one of ``benchmarks/bench_track.py``: the mean vertex distance over the face region of
the neutral-expression mesh ``S(alpha_hat, U_exp[0])`` to the truth's, mm (both in the model frame,
no alignment). Printed: per count, the identity error (mean over seeds, and each seed's), the
albedo error (mean |RGB| over the face region, [0, 1]), the landmark RMS, the time; then the
ratio of the identity error with the most photos to that with one, per seed.

``--quick``: 2 seeds, photo counts 1 and 3 and 7 at the 2000 level.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _blas  # noqa: E402  benchmarks/_blas.py, beside this script


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--build", default="out", help="a finished femtools build (default: out)")
    p.add_argument("--seeds", type=int, default=4, help="people (one seed each)")
    p.add_argument("--photos", default="1,3,7", help="photo counts, comma-separated")
    p.add_argument("--level", default="full", help="pyramid level fitted")
    p.add_argument("--quick", action="store_true", help="2 seeds at the 2000 level")
    _blas.add_option(p)
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
_blas.limit(ARGS)

import numpy as np  # noqa: E402

#: image scales of the photos, taken in turn (640x480, 480x360)
SCALES = (1.0, 0.75)


def synthetic_photos(build, n: int, seed: int, *, yaw_deg: float = 45.0, scales=SCALES, exp_scale: float = 1.0):
    """``n`` colour photos of one synthetic person and their truth.

    Parameters
    ----------
    build : path-like
        A finished femtools build.
    n : int
        Photos; their yaws spread evenly over ``-yaw_deg..yaw_deg`` (one: frontal).
    seed : int
        The person (identity, albedo) and every other draw.

    Returns
    -------
    frames : list of Frame
        Depth all NaN; landmarks (inner49_contour17) with synth-frames' noise.
    truth : dict
        ``alpha``, ``albedo_coeffs``, ``beta (n, K_exp)``, ``yaw_deg (n,)``.
    """
    from femtools.rgbd.synth_frames import read_build
    from femtools.rgbd.synth_frames_options import preset_options
    from femtools.rgbd.synth_frames_render import FrameSynthesizer
    from femtools.rgbd.synth_frames_sample import head_pose, sample_face, sample_light, streams

    inp = read_build(build)
    synths = {s: FrameSynthesizer(inp, preset_options("default", scale=s, qa=False)) for s in sorted(set(scales))}
    o = preset_options("default", qa=False)
    rngs = streams(seed, 1)[0]
    m = inp.model
    face = sample_face(rngs["face"], m, inp.albedo.n_components, o.faces)
    yaws = np.zeros(1) if n == 1 else np.linspace(-yaw_deg, yaw_deg, n)
    frames, betas = [], []
    for i, yaw in enumerate(yaws):
        synth = synths[scales[i % len(scales)]]
        cam = synth.color_camera
        beta = m.mu_beta + exp_scale * m.sigma_beta * rngs["face"].standard_normal(m.exp_dims)
        light = sample_light(rngs["light"], o.light)
        pitch, roll = rngs["pose"].uniform(-10, 10), rngs["pose"].uniform(-5, 5)
        z = rngs["pose"].uniform(650, 900)
        centre = np.array([rngs["pose"].uniform(-0.1, 0.1) * cam.width / cam.fx * z, 0.0, z])
        p = {**face, "beta": beta, "sh": light["coeffs"], "angles_deg": np.array([pitch, yaw, roll]),
             "head_centre_cam": centre, "pose": head_pose(pitch, yaw, roll, centre, synth.centre_model)}
        out = synth.render(m.synthesize(face["alpha"], beta), p, rngs, index=i, timestamp=None,
                           source=f"photo_{i:02d}.png")
        fr = out["frame"]
        frames.append(replace(fr, depth=np.full_like(fr.depth, np.nan)))
        betas.append(beta)
    return frames, {"alpha": face["alpha"], "albedo_coeffs": face["albedo_coeffs"], "beta": np.array(betas),
                    "yaw_deg": yaws}


def identity_error_mm(fb, alpha, alpha_true) -> float:
    """Mean vertex distance over the face region of the neutral meshes, mm (bench_track's)."""
    full = fb.full
    n0 = full.model.U_exp[0]
    d = np.linalg.norm(full.model.synthesize(alpha, n0) - full.model.synthesize(alpha_true, n0), axis=1)
    return float(d[full.face_region].mean())


def scaled_identity_error_mm(fb, alpha, alpha_true) -> float:
    """The same after the similarity (scale included) that best aligns the fitted neutral face region
    to the truth's (:func:`femtools.solvers.rigid.umeyama`): without depth a photo cannot tell a
    larger face from a farther one, so the size is the part photos leave to the prior."""
    from femtools.solvers.rigid import umeyama

    full = fb.full
    n0, reg = full.model.U_exp[0], full.face_region
    A, B = full.model.synthesize(alpha, n0)[reg], full.model.synthesize(alpha_true, n0)[reg]
    T = umeyama(A, B, scale=True)
    return float(np.linalg.norm(T.s * A @ T.R.T + T.t - B, axis=1).mean())


def albedo_error(fb, coeffs, coeffs_true) -> float:
    from femtools.fitting.appearance_linear import albedo_vertices

    full = fb.full
    if coeffs is None:
        return float("nan")
    A = albedo_vertices(full.albedo, coeffs_true)
    return float(np.abs(albedo_vertices(full.albedo, coeffs) - A)[full.face_region].mean())


def run(build, counts, seeds, options):
    """Rows ``(count, seed, identity mm, after similarity mm, albedo, landmark RMS px, seconds, lm steps)``."""
    from femtools.fitting.build import load_fit_build
    from femtools.tracking.photos import fit_photos

    fb = load_fit_build(build, levels=sorted({options.level, "full"}))
    rows = []
    for seed in seeds:
        for n in counts:
            frames, truth = synthetic_photos(build, n, seed)
            t = time.perf_counter()
            r = fit_photos(fb, frames, options)
            secs = time.perf_counter() - t
            rows.append((n, seed, identity_error_mm(fb, r.alpha, truth["alpha"]),
                         scaled_identity_error_mm(fb, r.alpha, truth["alpha"]),
                         albedo_error(fb, r.albedo_coeffs, truth["albedo_coeffs"]), r.landmark_rms_px, secs,
                         r.convergence.get("lm_steps", 0)))
    return rows


def main(args):
    from femtools.tracking.photos import PhotosOptions

    build = Path(args.build)
    if not (build / "pyramid").is_dir():
        sys.exit(f"{build} is not a finished build (run `femtools build {build}` or `make demo`)")
    seeds = range(2 if args.quick else args.seeds)
    counts = [int(c) for c in args.photos.split(",") if c]
    options = PhotosOptions(level="2000" if args.quick else args.level)
    t0 = time.perf_counter()
    rows = run(build, counts, seeds, options)
    print(f"# bench_photos_identity: build {build}, level {options.level}, seeds {len(seeds)}, photos {counts}, "
          f"yaw -45..45 deg, {time.perf_counter() - t0:.0f} s\n")
    print("| photos | identity error mm (mean) | per seed | after similarity mm (mean) | per seed | albedo error (RGB) "
          "| landmark RMS px | fit s | LM steps |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n in counts:
        r = np.array([x[2:] for x in rows if x[0] == n], float)
        per, per_s = (", ".join(f"{v:.2f}" for v in r[:, j]) for j in (0, 1))
        print(f"| {n} | {r[:, 0].mean():.3f} | {per} | {r[:, 1].mean():.3f} | {per_s} | {r[:, 2].mean():.4f} | "
              f"{r[:, 3].mean():.2f} | {r[:, 4].mean():.2f} | {r[:, 5].mean():.0f} |")
    lo, hi = min(counts), max(counts)
    ratios = [next(x[2] for x in rows if x[0] == hi and x[1] == s) / next(x[2] for x in rows if x[0] == lo and x[1] == s)
              for s in seeds]
    print(f"\nidentity error {hi} photos / {lo} photo, per seed: " + ", ".join(f"{v:.2f}" for v in ratios)
          + f"; mean {np.mean(ratios):.2f}")
    ratios = [next(x[3] for x in rows if x[0] == hi and x[1] == s) / next(x[3] for x in rows if x[0] == lo and x[1] == s)
              for s in seeds]
    print(f"after similarity, {hi} / {lo}, per seed: " + ", ".join(f"{v:.2f}" for v in ratios)
          + f"; mean {np.mean(ratios):.2f}")


if __name__ == "__main__":
    main(ARGS)
