"""Accuracy of the face's own texture against the true albedo (issue 21, "Accuracy against truth").

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_texture.py [--work /tmp/femtools_bench_texture]
        [--ict-build /tmp/i20_ict/build] [--frames 6] [--sequence 12] [--synth-frames 4]

Two cases with known per-vertex albedo:

1. **synth-frames** (in the model's span): the ``small`` preset build (cached in ``--work/small_build``) and
   ``femtools synth-frames`` at 640x480 (``--synth-frames`` frames, truth: each frame's albedo
   coefficients, so the per-vertex albedo is the build's albedo model at them).
2. **ICT** (outside the span): the ICT-FaceKit build of ``benchmarks/ict_fit_case.py`` (``--ict-build``,
   read only, e.g. the one ``bench_fit_ict.py`` cached; made in ``--work/ict`` when absent) and frames
   rendered by its ``IctFrameRenderer``: ``--frames`` single frames (``frame_specs``: yaw 0..45, random
   expression, a smooth albedo of their own, not the model's PCA) and one sequence of ``--sequence``
   frames of one person, neutral, yaw evenly over -35..35 deg, pitch and roll 0, 0.9 m.

Every frame is fitted (``fit_frame``, default options) and its textures made as ``femtools fit`` makes
them (:func:`femtools.fitting.texture_fit.fit_textures`). Each texture is sampled at the model's UVs
(:func:`femtools.uv.bake.sample_texture`) over the **visible face vertices** (face region, visible and
front-facing in the fitted mesh, ``Renderer.visible_vertices``) and compared with the true albedo after
one least-squares gain per channel (the albedo / light scale ambiguity): RMS over vertices and channels.
The lit and de-lit textures are compared where they hold a value (the seen texels), the completed
texture and the PCA albedo over all visible face vertices. The sequence is fused
(:class:`femtools.tracking.texture_fuse.TextureFusion`, each frame de-lit by its own fit; the completion
by the frames' mean albedo coefficients) and scored per face-region texel of the atlas: the share of
texels within 0.025 (RMS over the channels) of the true albedo interpolated there. The seam: the mean
colour step between neighbouring face-region texels across the boundary of the seen region
(:func:`femtools.fitting.texture.seam_step`) against the step elsewhere, for the completed texture and
for a hard switch between the de-lit texture and the PCA albedo. The figure (lit | de-lit | completed |
fused | PCA | truth, one frame's atlas crop) goes to ``benchmarks/results/texture_ict.png``. For the
ICT single frames the de-lit RMS is also taken with the true mesh and light, each alone and both (the
fit's share of the error). The textures are de-lit by the light re-estimated for the texture
(``TextureOptions.relight``, :mod:`femtools.fitting.texture_light`); the ICT frames and the sequence are
also scored de-lit by the fit's own light (``relight=False``: ``delit_fit_light``,
``fused_share_within_fit_light``), the baseline in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--work", default="/tmp/femtools_bench_texture")
    p.add_argument("--ict-build", default="/tmp/i20_ict/build")
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--sequence", type=int, default=12)
    p.add_argument("--synth-frames", type=int, default=4)
    p.add_argument("--figure", default=str(Path(__file__).resolve().parent / "results" / "texture_ict.png"))
    return p.parse_args()


TARGET = 0.025


def gain_rms(pred: np.ndarray, truth: np.ndarray) -> float:
    """RMS of ``g * pred - truth`` over rows and channels, ``g`` the least-squares gain per channel."""
    ok = np.isfinite(pred).all(axis=1)
    p, t = pred[ok], truth[ok]
    if len(p) < 10:
        return float("nan")
    g = (p * t).sum(0) / np.maximum((p * p).sum(0), 1e-12)
    return float(np.sqrt(np.mean((g * p - t) ** 2)))


def visible_face(level, V, R, t, camera) -> np.ndarray:
    from femtools.geometry.camera import Pose
    from femtools.geometry.raycast import Renderer

    vis = Renderer(camera, level.faces, nthreads=1).visible_vertices(V, Pose(R, t), front_facing=True)
    return vis & np.asarray(level.face_region, bool)


def frame_scores(level, atlas, tex, truth_A: np.ndarray, V, R, t, camera) -> dict:
    """The RMS of each texture against the truth at the visible face vertices (module docstring)."""
    from femtools.uv.bake import sample_texture

    rows = np.flatnonzero(visible_face(level, V, R, t, camera))
    uv = np.asarray(level.uv)[rows]
    T = truth_A[rows]
    atlas_seen = tex.confidence > 0
    seen = sample_texture(atlas_seen.astype(float), uv) > 0.999  # all four bilinear neighbours seen
    delit = atlas.image(np.nan_to_num(tex.frame.delit * tex.gain))
    return {
        "lit": gain_rms(np.where(seen[:, None], sample_texture(tex.lit, uv), np.nan), T),
        "delit": gain_rms(np.where(seen[:, None], sample_texture(delit, uv), np.nan), T),
        "completed_seen": gain_rms(np.where(seen[:, None], sample_texture(tex.texture, uv), np.nan), T),
        "completed": gain_rms(sample_texture(tex.texture, uv), T),
        "pca": gain_rms(sample_texture(tex.albedo_pca, uv), T),
        "constant": float(np.sqrt(np.mean((T - T.mean(0)) ** 2))),
        "visible_vertices": int(len(rows)), "seen_vertices": int(seen.sum()),
    }


def hard_seam(atlas, tex):
    """The seam step of a hard switch: the de-lit colour where seen, the PCA albedo elsewhere."""
    from femtools.fitting.texture import seam_step

    seen = tex.frame.seen
    D = np.where(seen[:, None], np.nan_to_num(tex.frame.delit * tex.gain), atlas.texels(tex.albedo_pca))
    return seam_step(atlas, np.clip(atlas.image(D, base=tex.albedo_pca), 0, 1), seen)


def fit_and_texture(build, atlas, frame, options):
    from femtools.fitting.association import DepthMap
    from femtools.fitting.texture_fit import fit_textures

    full = build.full
    r = fit_frame_cached(build, frame, options)
    depth = DepthMap.from_frame(frame) if np.isfinite(frame.depth).any() else None
    V = full.model.synthesize(r.alpha, r.beta)
    tex = fit_textures(build, full, V, r.R, r.t, r.sh, r.albedo_coeffs, frame.color_camera, frame.rgb,
                       options.texture, shading=options.appearance.shading, depth_map=depth, atlas=atlas)
    return r, V, tex


def _texture(b, atlas, f, r, V, texture_options):
    from femtools.fitting.association import DepthMap
    from femtools.fitting.texture_fit import fit_textures

    return fit_textures(b, b.full, V, r.R, r.t, r.sh, r.albedo_coeffs, f.color_camera, f.rgb, texture_options,
                        depth_map=DepthMap.from_frame(f), atlas=atlas)


def fit_frame_cached(build, frame, options):
    from femtools.fitting.fit import fit_frame

    return fit_frame(build, frame, options)


def synth_case(work: Path, n: int) -> list[dict]:
    from femtools.fitting.build import load_fit_build
    from femtools.fitting.fit import FitOptions
    from femtools.fitting.texture import level_atlas
    from femtools.pipeline import PipelineOptions, run_pipeline
    from femtools.rgbd.open import open_sequence
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    bdir = work / "small_build"
    run_pipeline(bdir, PipelineOptions(preset="small"))
    fdir = work / f"synth_frames_n{n}"
    if not (fdir / "synth_frames.json").is_file():
        synth_frames_stage(bdir, fdir, preset_options("small", qa=False, n_frames=n, scale=1.0))
    b = load_fit_build(bdir)
    atlas = level_atlas(b, b.full)
    seq = read_synth_frames(fdir).sequences[0]
    truth = seq.truth()
    frames = open_sequence(seq.frames_dir)
    o = FitOptions()
    rows = []
    for i in range(len(frames)):
        f = frames[i]
        A = b.full.albedo.synthesize(truth["albedo_coeffs"][i])
        r, V, tex = fit_and_texture(b, atlas, f, o)
        s = frame_scores(b.full, atlas, tex, A, V, r.R, r.t, f.color_camera)
        s.update(frame=i, coverage=tex.record["coverage"], seam=tex.record["seam"]["boundary_step"],
                 seam_interior=tex.record["seam"]["interior_step"])
        rows.append(s)
        print("synth", i, json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in s.items()}))
    return rows


def ict_inputs(a):
    from ict_fit_case import ICT_NPZ, ict_build

    from femtools.datasets.ict import load_ict
    from femtools.fitting.build import load_fit_build

    bdir = Path(a.ict_build)
    if not (bdir / "pyramid").is_dir():
        bdir = ict_build(Path(a.work) / "ict")
    return load_fit_build(bdir), load_ict(ICT_NPZ)


def sequence_specs(n: int):
    from ict_fit_case import FrameSpec

    return [FrameSpec(index=i, person_seed=4242, yaw_deg=float(y), pitch_deg=0.0, roll_deg=0.0, distance_mm=900.0,
                      expression={}) for i, y in enumerate(np.linspace(-35.0, 35.0, n))]


def ict_case(a, figure: Path) -> dict:
    from ict_fit_case import IctFrameRenderer, frame_specs

    from femtools.fitting.fit import FitOptions
    from femtools.fitting.texture import level_atlas
    from femtools.tracking.texture_fuse import TextureFusion

    b, ict = ict_inputs(a)
    full = b.full
    atlas = level_atlas(b, full)
    rend = IctFrameRenderer(ict, full.semantics)
    o = FitOptions()
    singles = []
    fig_frame = None
    for spec in frame_specs(ict, a.frames, seed=0):
        out = rend.render(spec, seed=0)
        f = out["frame"]
        r, V, tex = fit_and_texture(b, atlas, f, o)
        s = frame_scores(full, atlas, tex, out["albedo"], V, r.R, r.t, f.color_camera)
        hs = hard_seam(atlas, tex)
        s.update(_oracles(b, atlas, f, r, V, out))
        s["delit_fit_light"] = frame_scores(full, atlas, _texture(b, atlas, f, r, V, replace(o.texture, relight=False)),
                                            out["albedo"], V, r.R, r.t, f.color_camera)["delit"]
        s.update(frame=spec.index, yaw=spec.yaw_deg, coverage=tex.record["coverage"], gain=tex.record["gain"],
                 seam=tex.record["seam"]["boundary_step"], seam_interior=tex.record["seam"]["interior_step"],
                 seam_hard=hs["boundary_step"], seconds=r.seconds)
        singles.append(s)
        print("ict", spec.index, json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in s.items()}))
        if fig_frame is None and abs(spec.yaw_deg) > 15:
            fig_frame = (tex, out["albedo"])
    # the sequence: one person, yaw -35..35, fused
    fits = []
    for spec in sequence_specs(a.sequence):
        out = rend.render(spec, seed=1)
        r, V, tex = fit_and_texture(b, atlas, out["frame"], o)
        fits.append((r, tex, out, V))
    truth_A = fits[0][2]["albedo"]
    coeffs = np.mean([r.albedo_coeffs for r, _, _, _ in fits], axis=0)
    from femtools.fitting.texture import pca_texture

    T = atlas.points(truth_A)
    reg = atlas.region
    # the old fusion (each frame de-lit by the fit's own light, a weighted mean): the baseline of the ratio
    off = replace(o.texture, relight=False)
    fusion = TextureFusion(atlas, pca_texture(b, coeffs), off)
    for r, _, out, V in fits:
        fusion.add(_texture(b, atlas, out["frame"], r, V, off).frame, out["frame"].index)
    old = atlas.texels(fusion.result().texture)
    g_old = _g(old[reg], T[reg])
    old_share = float((np.sqrt(np.mean((g_old * old - T) ** 2, axis=1))[reg] <= TARGET).mean())
    # each frame de-lit by its own re-estimated light (fit_textures), as TrackTexture fuses them
    fusion = TextureFusion(atlas, pca_texture(b, coeffs), o.texture)
    for r, tex, out, V in fits:
        fusion.add(tex.frame, out["frame"].index)
    fused = fusion.result()
    D = atlas.texels(fused.texture)
    g = (D[reg] * T[reg]).sum(0) / (D[reg] ** 2).sum(0)
    err = np.sqrt(np.mean((g * D - T) ** 2, axis=1))
    seq_single = [gain_rms(atlas.texels(tex.texture)[reg], T[reg]) for _, tex, _, _ in fits]
    seq = {"frames": len(fits), "fused_share_within": float((err[reg] <= TARGET).mean()),
           "fused_share_within_fit_light": old_share,
           "fused_rms_region": float(np.sqrt(np.mean(err[reg] ** 2))),
           "fused_coverage": fused.record["coverage"],
           "single_completed_rms_region_median": float(np.median(seq_single)),
           "single_share_within_median": float(np.median([
               (np.sqrt(np.mean((_g(atlas.texels(tex.texture)[reg], T[reg]) * atlas.texels(tex.texture)[reg]
                                 - T[reg]) ** 2, axis=1)) <= TARGET).mean() for _, tex, _, _ in fits])),
           "pca_share_within": float((np.sqrt(np.mean((_g(atlas.texels(fused.albedo_pca)[reg], T[reg])
                                                        * atlas.texels(fused.albedo_pca)[reg] - T[reg]) ** 2,
                                                       axis=1)) <= TARGET).mean()),
           "seam": fused.record["seam"]}
    print("sequence", json.dumps(seq))
    if fig_frame is not None:
        _figure(figure, atlas, fig_frame[0], fused, fig_frame[1])
    return {"singles": singles, "sequence": seq}


def _oracles(b, atlas, f, r, V, out) -> dict:
    """The de-lit RMS with the true geometry and light, each alone and both: where the fit's error comes from."""
    from femtools.fitting.association import DepthMap
    from femtools.fitting.fit import FitOptions
    from femtools.fitting.texture_fit import fit_textures

    full = b.full
    Vf = V @ r.R.T + r.t
    res = {}
    for name, Vc, sh in (("delit_true_both", out["vertices"], out["sh"]), ("delit_true_light", Vf, out["sh"]),
                         ("delit_true_geometry", out["vertices"], r.sh)):
        tex = fit_textures(b, full, Vc, np.eye(3), np.zeros(3), sh, r.albedo_coeffs, f.color_camera, f.rgb,
                           replace(FitOptions().texture, relight=False), depth_map=DepthMap.from_frame(f), atlas=atlas)
        res[name] = frame_scores(full, atlas, tex, out["albedo"], Vf, np.eye(3), np.zeros(3), f.color_camera)["delit"]
    return res


def _g(p, t):
    return (p * t).sum(0) / np.maximum((p * p).sum(0), 1e-12)


def _figure(path: Path, atlas, tex, fused, truth_A):
    """lit | de-lit | completed | fused | PCA | truth (in the de-lit colour scale: one gain per channel),
    cropped to the face region's texels."""
    from femtools.uv.bake import write_png

    reg = atlas.image(atlas.region, False).astype(bool)
    rows, cols = np.nonzero(reg)
    crop = (slice(rows.min(), rows.max() + 1), slice(cols.min(), cols.max() + 1))
    delit = atlas.image(np.nan_to_num(tex.frame.delit * tex.gain))
    seen = tex.frame.seen & atlas.region
    T = atlas.points(truth_A)
    g = _g(T[seen], (tex.frame.delit * tex.gain)[seen])  # the truth in the de-lit texture's colour scale
    truth = atlas.image(T * g)
    panels = [tex.lit, delit, tex.texture, fused.texture, tex.albedo_pca, truth]
    gap = np.ones((rows.max() - rows.min() + 1, 6, 3))
    out = []
    for p in panels:
        out += [np.clip(np.asarray(p, np.float64)[crop], 0, 1), gap]
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.concatenate(out[:-1], axis=1)
    write_png(path, np.repeat(np.repeat(img, 3, axis=0), 3, axis=1))  # 3x: the face spans ~150 texels
    print(f"figure: {path}")


def _median(rows, key):
    v = [r[key] for r in rows if np.isfinite(r[key])]
    return float(np.median(v)) if v else float("nan")


def main(a) -> int:
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores (shared), python {platform.python_version()}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    synth = synth_case(work, a.synth_frames)
    ict = ict_case(a, Path(a.figure))
    keys = ("lit", "delit", "completed_seen", "completed", "pca", "constant", "coverage", "seam", "seam_interior")
    print("\n| case | " + " | ".join(keys) + " |")
    print("|---|" + "---|" * len(keys))
    for name, rows in (("synth-frames (in span)", synth), ("ICT (out of span)", ict["singles"])):
        print(f"| {name} | " + " | ".join(f"{_median(rows, k):.4f}" for k in keys) + " |")
    print(f"ICT hard-switch seam step (median): {_median(ict['singles'], 'seam_hard'):.4f}")
    print("ICT de-lit with the truth (median): " + ", ".join(
        f"{k} {_median(ict['singles'], k):.4f}" for k in ("delit_true_both", "delit_true_light", "delit_true_geometry")))
    print(f"ICT de-lit with the fit's own light (relight off, median): {_median(ict['singles'], 'delit_fit_light'):.4f}")
    print(f"sequence: {json.dumps(ict['sequence'])}")
    (work / "results.json").write_text(json.dumps({"synth": synth, "ict": ict}, indent=1, default=float))
    print(f"total {time.perf_counter() - t0:.0f} s; results {work / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(_args()))
