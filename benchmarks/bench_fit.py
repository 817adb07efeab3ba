"""The whole one-frame fit (`fit_frame`): hierarchical schedule against a flat fit at full
resolution, on synth-frames frames with their truth (issue 9).

For each frame it prints the time (total and per level and stage), the vertex error of the
full-resolution fit against the true posed mesh over the face region (median / p95 mm), the
albedo error (RMS per-vertex RGB over the face region, and that of the mean albedo) and the
lighting error (RMS irradiance over the front hemisphere of normals, relative to its RMS).
Frames: ``femtools synth-frames`` with independent frames (every frame a new person, expression,
light and pose), yaw up to 45 degrees, Kinect noise, 640x480; made once in ``--work``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_fit.py --build out --frames 8

``--occlusion`` also fits a frame with the mouth covered (synth-frames' occluder) and writes its
fit report to ``WORK/occluded_fit`` (figures in ``qa/figures``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--build", type=Path, default=Path("out"), help="a femtools build (default: out)")
    p.add_argument("--work", type=Path, default=Path("/tmp/femtools_bench_fit"), help="frames and outputs")
    p.add_argument("--frames", type=int, default=8, help="number of frames")
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--schedules", default="hierarchical,to-full,flat", help="comma list of the names in "
                   "schedules() (hierarchical: the default auto schedule)")
    p.add_argument("--occlusion", action="store_true", help="also fit a frame with the mouth covered")
    return p.parse_args()


def frames(build: Path, work: Path, n: int, seed: int, occluder: bool = False):
    from femtools.options import replace_flat
    from femtools.rgbd.synth_frames import SynthFramesOptions, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    out = work / ("frames_occluded" if occluder else f"frames_{n}_{seed}")
    if not (out / "synth_frames.json").is_file():
        o = SynthFramesOptions()
        for k, v in {"n_sequences": 1, "n_frames": n, "motion": "independent", "seed": seed, "qa": False,
                     "pose_yaw_deg": 45.0, "occluder_enabled": occluder}.items():
            o = replace_flat(o, k, v, where=k)
        synth_frames_stage(build, out, o)
    s = read_synth_frames(out).sequences[0]
    return list(s.frames()), s.truth(), np.asarray(s.vertices(), np.float64)


def schedules():
    from femtools.fitting.appearance import AppearanceOptions
    from femtools.fitting.fit import FitOptions
    from femtools.fitting.photometric import PhotometricOptions

    deep = dict(level_schedule=("2000", "4000", "full"), image_widths=(160, 320, 640), rounds=(5, 2, 2),
                iterations_per_round=(6, 4, 3))
    flat = dict(level_schedule=("full",), image_widths=(640,), rounds=(5,), iterations_per_round=(6,))
    return {
        # the default: auto = 2K at 160x120, then 4K at 640x480
        "hierarchical": FitOptions(),
        "hierarchical-no-photometric": FitOptions(photometric_levels=()),
        # issue 20: each level's own nearest landmark vertices instead of the full model's rows
        "hierarchical-level-landmarks": FitOptions(landmarks_from_full=False),
        "hierarchical-albedo-smooth-8": FitOptions(photometric=PhotometricOptions(albedo_smooth_mm=8.0)),
        "hierarchical-order-1": FitOptions(appearance=AppearanceOptions(order=1)),
        # issue 20's physical appearance off: the light and the albedo unbounded, as before it; the light bound only
        "hierarchical-unbounded": FitOptions(appearance=AppearanceOptions(order=2, light_normals=0,
                                                                          albedo_in_range=False)),
        "hierarchical-light-bound-only": FitOptions(appearance=AppearanceOptions(order=2, albedo_in_range=False)),
        "hierarchical-alternation-only": FitOptions(appearance=AppearanceOptions(order=2, joint_iterations=0)),
        # 2K, 4K and full at 160 / 320 / 640 (the previous default)
        "to-full": FitOptions(**deep),
        "to-full-no-photometric": FitOptions(**deep, photometric_levels=()),
        "flat": FitOptions(**flat),
        "flat-no-photometric": FitOptions(**flat, photometric_levels=()),
        "two-level": FitOptions(level_schedule=("2000", "full"), image_widths=(160, 640), rounds=(5, 2),
                                iterations_per_round=(6, 4)),
        "to-8000": FitOptions(level_schedule=("2000", "4000", "8000"), image_widths=(160, 320, 640), rounds=(5, 2, 2),
                              iterations_per_round=(6, 4, 3)),
        "four-level": FitOptions(level_schedule=("2000", "4000", "8000", "full"), image_widths=(160, 320, 640),
                                 rounds=(5, 2, 1, 2), iterations_per_round=(6, 4, 3)),
    }


def lighting_error(sh_fit, sh_true) -> float:
    from femtools.geometry import sh

    rng = np.random.default_rng(0)
    N = rng.standard_normal((4000, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    N = N[N[:, 2] < 0]  # normals facing the camera (OpenCV: -z)
    E, T = sh.irradiance(N, sh_fit), sh.irradiance(N, sh_true)
    return float(np.sqrt(np.mean((E - T) ** 2) / np.mean(T ** 2)))


def main():
    a = _args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from femtools.fitting.appearance_linear import albedo_vertices
    from femtools.fitting.build import load_fit_build
    from femtools.fitting.fit import fit_frame

    b = load_fit_build(a.build)
    fr, truth, V = frames(a.build, a.work, a.frames, a.seed)
    region = b.full.face_region
    full = b.full
    print(f"build {a.build}: {full.n_vertices} vertices, levels {', '.join(b.levels)}; {len(fr)} frames "
          f"{fr[0].color_camera.width}x{fr[0].color_camera.height}, yaw "
          + ", ".join(f"{y:+.0f}" for y in truth["angles_deg"][:, 1]) + " deg")
    fit_frame(b, fr[0], schedules()["hierarchical"])  # warm-up (imports, first ray-cast scene)
    names = a.schedules.split(",")
    table = {name: [] for name in names}
    # schedules interleaved frame by frame, so that a change of the shared machine's load hits all alike
    for k, f in enumerate(fr):
        for name in names:
            o = schedules()[name]
            rows = table[name]
            t0 = time.perf_counter()
            r = fit_frame(b, f, o)
            dt = time.perf_counter() - t0
            e = np.linalg.norm(r.vertices(full.model) - V[k], axis=1)[region]
            alb_true = albedo_vertices(full.albedo, truth["albedo_coeffs"][k])[region]
            alb = r.albedo(full.albedo)
            a_err = float(np.sqrt(np.mean((alb[region] - alb_true) ** 2))) if alb is not None else np.nan
            a_mean = float(np.sqrt(np.mean((full.albedo.mean[region] - alb_true) ** 2)))
            l_err = lighting_error(r.sh, truth["sh"][k]) if r.sh is not None else np.nan
            per = {lv.level: {s: round(v * 1e3) for s, v in lv.timings.items() if s != "pyramid"} for lv in r.levels}
            rows.append((dt, np.median(e), np.percentile(e, 95), a_err, a_mean, l_err, r.status))
            print(f"{name:>28} frame {k}: {dt * 1e3:6.0f} ms  median {np.median(e):.3f}  p95 {np.percentile(e, 95):.3f} mm  "
                  f"albedo {a_err:.4f} (mean {a_mean:.4f})  light {l_err:.4f}  {r.status}  {per}")
    print(f"\n{'schedule':>28} {'ms/fit (median)':>16} {'median mm':>10} {'p95 mm':>7} {'albedo RMS':>11} "
          f"{'(mean albedo)':>13} {'light err':>9} {'converged':>9}")
    for name, rows in table.items():
        t = np.array([r[:6] for r in rows], float)
        conv = sum(r[6] == "converged" for r in rows)
        print(f"{name:>28} {np.median(t[:, 0]) * 1e3:16.0f} {np.median(t[:, 1]):10.3f} {np.median(t[:, 2]):7.3f} "
              f"{np.nanmedian(t[:, 3]):11.4f} {np.median(t[:, 4]):13.4f} {np.nanmedian(t[:, 5]):9.4f} "
              f"{conv:>5}/{len(rows)}")
    if a.occlusion:
        from femtools.fitting.fit_stage import fit_stage

        fo, to, Vo = frames(a.build, a.work, 1, a.seed + 1, occluder=True)
        for name in ("hierarchical",):
            r = fit_stage(b, fo[0], a.work / "occluded_fit", schedules()[name])
            e = np.linalg.norm(r.fit.vertices(full.model) - Vo[0], axis=1)[region]
            print(f"\noccluded mouth ({name}): median {np.median(e):.3f} p95 {np.percentile(e, 95):.3f} mm, "
                  f"{r.fit.status}; report {r.paths['report']}")


if __name__ == "__main__":
    main()
