"""Benchmark of the one-frame fit on frames rendered from another model (issue 9, "Frames rendered from
another model"): a femtools build from ICT-FaceKit identities fitted to Kinect-like frames of ICT faces
it has not seen. Target of the issue: point-to-surface median <= 1.0 mm over the face region.

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_fit_ict.py [--work /tmp/femtools_bench_ict_fit]
        [--frames 6] [--seed 0] [--variants default,no_photometric,no_depth,no_depth_no_photometric] [--identities 60]
        [--expressions 29] [--try 'NAME:FLAT=VALUE;FLAT=VALUE'] [--blas-threads 1]

What it does (the case is ``benchmarks/ict_fit_case.py``; its docstring has the details):

1. **Build** (cached in ``--work/build``; a rerun resumes and skips every stage): ``femtools build`` on
   real-data inputs made from the ICT Face Model Light: ``--identities`` x ``--expressions`` in
   FaceWarehouse layout (seed 0), an ICT person with open eyes and mouth as the BFM-2009-layout donor
   (smooth synthetic albedo PCA), the kit's 68 iBUG vertices as the landmark files, and the ICT
   semantics (49 inner landmarks from the iBUG vertices, 17 contour lines cut through the jaw
   points, upper face) imported from a text item file (``--semantics``), so the real-data build
   runs its semantics stage and the pyramid (8000/4000/2000) carries them.
2. **Frames** (cached in ``--work/frames_s<seed>_n<frames>``, a generic RGB-D folder that ``femtools
   fit`` reads, with ``truth.npz``): per frame a held-out ICT person (all 100 identity modes drawn,
   not a training identity nor the donor) with a random expression of 4 raw ICT blendshapes
   (weights 0.15-0.6; the model holds only combined, weight-1 expressions), yaw evenly over 0..45
   deg with alternating sign, pitch +-10, roll +-5, head at 0.8-1.1 m; own smooth albedo, SH
   lighting, Kinect v1 colour and depth cameras and sensor noise of ``synth-frames``; ibug68
   landmarks with the jaw points on the silhouette, 1.5 px noise. Fitted as read back from disk.
3. **Fits**: ``fit_frame(build, frame, options)`` per variant (``default``: FitOptions(); ``no_photometric``:
   photometric_levels=(); ``no_depth``: use_depth=False; ``no_depth_no_photometric``: both).
   Error: distance from each fitted full-resolution vertex of the face region
   (``FitLevel.face_region``, 3564 of 11248 vertices) to the true posed ICT surface (open3d
   closest point, ``femtools.geometry.surface.SurfaceQuery``), pooled over the frames; also the
   vertex-to-vertex error (the topology is the kit's on both sides, so vertex i is the same point:
   this one counts sliding along the surface too) and the offset of the face-region centroid along
   the optical axis (the scale-distance ambiguity of a fit without depth).
   **Model floor**: the true mesh projected onto the model with known correspondence
   (``femtools.model.projection.project``, rigid, face-region rows, no prior): what the 50 x 25
   model can represent of the held-out face at best (its vertex error split the same way).
   ``--try`` adds a variant of flat option names, as ``femtools fit --set`` takes them (repeatable;
   ``;`` between assignments, as list values hold commas).

BLAS: the fit's matrices are small; multi-threaded OpenBLAS stalls on the shared 2-core VM, so the
benchmark runs with ``OPENBLAS_NUM_THREADS=1`` unless ``--blas-threads`` says otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import _blas  # benchmarks/_blas.py, beside this script

VARIANTS = {
    "default": {},
    "no_photometric": {"photometric_levels": ()},
    "no_depth": {"use_depth": False},
    "no_depth_no_photometric": {"use_depth": False, "photometric_levels": ()},
}


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--work", default="/tmp/femtools_bench_ict_fit", help="cache folder of the build and frames")
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--seed", type=int, default=0, help="seed of the frames (persons, expressions, poses, noise)")
    p.add_argument("--variants", default="default,no_photometric,no_depth,no_depth_no_photometric", help=f"of {', '.join(VARIANTS)}")
    p.add_argument("--identities", type=int, default=60, help="ICT identities of the model (id_dims 50 needs > 50)")
    p.add_argument("--expressions", type=int, default=29, help="neutral + combined ICT expressions (1..29)")
    p.add_argument("--try", dest="tries", action="append", default=[],
                   help="an extra variant NAME:FLAT=VALUE;FLAT=VALUE of flat FitOptions names (as fit --set)")
    _blas.add_option(p)
    return p.parse_args()


ARGS = _args() if __name__ == "__main__" else None
_blas.limit(ARGS)
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402


def make_frames(build, ict, folder: Path, n: int, seed: int):
    """Render ``n`` frames into ``folder`` (generic RGB-D layout + ``truth.npz`` + ``specs.json``), unless
    the folder already holds these frames. Returns ``(specs, truth dict)``."""
    import hashlib

    from ict_fit_case import IctFrameRenderer, frame_specs

    from femtools.rgbd.folder import write_folder

    specs = frame_specs(ict, n, seed=seed)
    # the jaw landmarks come from the build's contour lines: new lines, new frames
    lines = np.concatenate([np.asarray(c, np.int64) for c in build.full.semantics.contours])
    doc = {"specs": [s.summary() for s in specs], "contours_sha1": hashlib.sha1(lines.tobytes()).hexdigest()}
    rec = folder / "specs.json"
    if rec.is_file() and (folder / "truth.npz").is_file() and json.loads(rec.read_text()) == doc:
        t = np.load(folder / "truth.npz")
        return specs, {k: t[k] for k in t.files}, 0.0
    t0 = time.perf_counter()
    r = IctFrameRenderer(ict, build.full.semantics)
    outs = [r.render(s, seed=seed) for s in specs]
    seconds = (time.perf_counter() - t0) / n
    write_folder(folder, [o["frame"] for o in outs])
    truth = {"vertices": np.stack([o["vertices"] for o in outs]), "faces": outs[0]["faces"],
             "landmark_vertices": np.stack([o["landmark_vertices"] for o in outs]),
             "depth_kept": np.array([o["depth_kept"] for o in outs]),
             "R": np.stack([o["pose"].R for o in outs]), "t": np.stack([o["pose"].t for o in outs])}
    np.savez_compressed(folder / "truth.npz", **truth)
    rec.write_text(json.dumps(doc, indent=1))
    return specs, truth, seconds


def floor(model, V_true: np.ndarray, region: np.ndarray) -> np.ndarray:
    """Face-region rows of the model's best rigid + alpha, beta fit to the true mesh (known correspondence)."""
    import warnings

    from femtools.model.projection import ProjectionWarning, project

    rows = np.flatnonzero(region)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ProjectionWarning)
        p = project(model, V_true[rows], vertices=rows, rigid=True, max_iter=100)
    return model.synthesize(p.alpha, p.beta)[rows] @ p.R.T + p.t


def stats(e: np.ndarray) -> tuple[float, float]:
    return float(np.median(e)), float(np.percentile(e, 95))


def variant_options(tries) -> dict:
    """``{name: FitOptions}`` of the ``--try`` variants (flat names, ``femtools.options.replace_flat``)."""
    from femtools.fitting.fit import FitOptions
    from femtools.options import replace_flat

    out = {}
    for t in tries:
        name, _, body = t.partition(":")
        o = FitOptions()
        for item in (x.strip() for x in body.split(";") if x.strip()):
            key, _, value = item.partition("=")
            o = replace_flat(o, key.strip(), value.strip(), where=f"--try {name}: {item}")
        out[name.strip()] = o
    return out


def main(a) -> int:
    from ict_fit_case import ICT_NPZ, VertexErrorSplit, ict_build, surface_distance, vertex_error_split

    from femtools.datasets.ict import load_ict
    from femtools.fitting.build import load_fit_build
    from femtools.fitting.fit import FitOptions, fit_frame
    from femtools.rgbd.folder import read_folder

    if not ICT_NPZ.is_file():
        print(f"ICT-FaceKit light model absent: {ICT_NPZ}", file=sys.stderr)
        return 2
    variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        print(f"unknown variant(s) {', '.join(unknown)}; choose from {', '.join(VARIANTS)}", file=sys.stderr)
        return 2
    from femtools.errors import OptionsError

    try:
        options = {v: FitOptions(**VARIANTS[v]) for v in variants} | variant_options(a.tries)
    except OptionsError as e:
        print(f"bench_fit_ict: {e}", file=sys.stderr)
        return 2
    variants = list(options)
    work = Path(a.work)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores (shared with other jobs), python "
          f"{platform.python_version()}, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")
    t0 = time.perf_counter()
    build_dir = ict_build(work, n_identities=a.identities, n_expressions=a.expressions)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    build = load_fit_build(build_dir)
    t_load = time.perf_counter() - t0
    full = build.full
    region = np.asarray(full.face_region)
    ict = load_ict(ICT_NPZ)
    folder = work / f"frames_s{a.seed}_n{a.frames}"
    specs, truth, t_render = make_frames(build, ict, folder, a.frames, a.seed)
    frames = list(read_folder(folder))
    F_true = truth["faces"]
    print(f"build: {build_dir} ({full.model.n_vertices} vertices, {full.model.id_dims} x {full.model.exp_dims} dims, "
          f"levels {', '.join(build.levels)}; {t_build:.1f} s incl. a resumed or fresh pipeline), opened in "
          f"{t_load:.2f} s; face region {int(region.sum())} vertices")
    print(f"frames: {folder} ({frames[0].color_camera.width}x{frames[0].color_camera.height}, "
          f"{'cached' if t_render == 0 else f'{t_render:.2f} s each to render'}), mean depth kept "
          f"{truth['depth_kept'].mean():.2f} of the face's pixels")

    keys = ("p2s", "v2v", "split", "dz", "sec", "cpu", "status", "frame_med")
    rows = {v: {k: [] for k in keys} for v in variants + ["model floor"]}
    per_frame = []
    for i, (spec, fr) in enumerate(zip(specs, frames)):
        V_true = np.asarray(truth["vertices"][i], dtype=np.float64)
        line = {"frame": i, "yaw": spec.yaw_deg, "distance_mm": spec.distance_mm,
                "missing_landmarks": int(np.isnan(fr.landmarks[:, 0]).sum())}
        fits = {}
        for v in variants:
            t, c = time.perf_counter(), time.process_time()
            res = fit_frame(build, fr, options[v])
            fits[v] = (res.vertices(full.model)[region], time.perf_counter() - t, time.process_time() - c, res.status)
        t, c = time.perf_counter(), time.process_time()
        fits["model floor"] = (floor(full.model, V_true, region), time.perf_counter() - t, time.process_time() - c,
                               "projection")
        for v, (P, sec, cpu, status) in fits.items():
            d = surface_distance(P, V_true, F_true)
            r = rows[v]
            r["p2s"].append(d)
            r["split"].append(vertex_error_split(P, V_true, F_true, region))
            r["v2v"].append(r["split"][-1].total)
            r["dz"].append(float(P[:, 2].mean() - V_true[region, 2].mean()))
            r["sec"].append(sec)
            r["cpu"].append(cpu)
            r["status"].append(status)
            r["frame_med"].append(float(np.median(d)))
            line[v] = round(float(np.median(d)), 3)
            line[v + " dz"] = round(r["dz"][-1], 2)
        per_frame.append(line)
        print(f"  frame {i} done ({', '.join(f'{v} {line[v]:.2f} mm' for v in fits)})", flush=True)

    n = len(frames)
    print(f"\nPoint-to-surface distance of the fitted face region (FitLevel.face_region of the full level) to the "
          f"true posed ICT mesh, pooled over {n} frames (yaw 0..45 deg, 0.8-1.1 m, 640x480, Kinect noise)")
    head = (f"{'variant':>24} {'p2s median':>10} {'p2s p95':>8} {'worst frame median':>18} {'v2v median':>10} "
            f"{'|dz| median':>11} {'s/fit median':>12} {'s/fit max':>9} {'CPU s median':>12}  status")
    print(head)
    summary = {}
    for v, r in rows.items():
        p2s, v2v = np.concatenate(r["p2s"]), np.concatenate(r["v2v"])
        (m, p95), (vm, _) = stats(p2s), stats(v2v)
        sp = VertexErrorSplit.pooled(r["split"])
        st = {s: r["status"].count(s) for s in dict.fromkeys(r["status"])}
        summary[v] = {"p2s_median_mm": m, "p2s_p95_mm": p95, "worst_frame_median_mm": max(r["frame_med"]),
                      "v2v_median_mm": vm, "v2v_p95_mm": stats(v2v)[1],
                      "normal_median_mm": float(np.median(sp.normal)), "normal_p95_mm": stats(sp.normal)[1],
                      "tangential_median_mm": float(np.median(sp.tangential)),
                      "tangential_p95_mm": stats(sp.tangential)[1],
                      "abs_dz_median_mm": float(np.median(np.abs(r["dz"]))),
                      "seconds_median": float(np.median(r["sec"])), "seconds_max": float(np.max(r["sec"])),
                      "cpu_seconds_median": float(np.median(r["cpu"])),
                      "status": st}
        print(f"{v:>24} {m:10.3f} {p95:8.3f} {max(r['frame_med']):18.3f} {vm:10.3f} "
              f"{np.median(np.abs(r['dz'])):11.2f} {np.median(r['sec']):12.2f} {np.max(r['sec']):9.2f} "
              f"{np.median(r['cpu']):12.2f}  "
              f"{', '.join(f'{k} {c}' for k, c in st.items())}")
    print("\nVertex-to-vertex error split at each true vertex (true surface normal): median / p95, mm, pooled")
    print(f"{'variant':>24} {'v2v':>13} {'normal':>13} {'tangential':>13} {'p2s':>13}")
    for v, sm in summary.items():
        print(f"{v:>24} " + " ".join(f"{sm[k + '_median_mm']:6.2f} /{sm[k + '_p95_mm']:5.2f}"
                                      for k in ("v2v", "normal", "tangential", "p2s")))
    print("\nPer frame: point-to-surface median / centroid offset along the optical axis (fit - truth), mm")
    cols = list(rows)
    print(f"{'frame':>5} {'yaw':>6} {'dist mm':>7} {'lm miss':>7} " + " ".join(f"{c:>15}" for c in cols))
    for line in per_frame:
        print(f"{line['frame']:>5} {line['yaw']:6.1f} {line['distance_mm']:7.0f} {line['missing_landmarks']:7d} "
              + " ".join(f"{line[c]:8.3f} /{line[c + ' dz']:+6.1f}" for c in cols))
    target = summary.get("default", {}).get("p2s_median_mm")
    if target is not None:
        print(f"\nissue 9 target (point-to-surface median <= 1.0 mm, default options): "
              f"{'met' if target <= 1.0 else 'NOT met'} ({target:.3f} mm)")
    fl = summary["model floor"]["v2v_median_mm"]
    for v in variants:
        sm = summary[v]
        ok = sm["v2v_median_mm"] <= fl + 0.3 and sm["p2s_median_mm"] <= 0.5
        print(f"issue 20 targets, {v}: vertex median {sm['v2v_median_mm']:.3f} mm against floor + 0.3 = {fl + 0.3:.3f}, "
              f"point-to-surface median {sm['p2s_median_mm']:.3f} against 0.5: {'met' if ok else 'NOT met'}")
    print(f"\nfemtools fit reads the same frames: .venv/bin/femtools fit {build_dir} {folder} OUT --frame-index 0")
    out = work / f"results_s{a.seed}_n{a.frames}.json"
    out.write_text(json.dumps({"summary": summary, "per_frame": per_frame,
                               "specs": [s.summary() for s in specs]}, indent=1))
    print(f"results: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(ARGS))
