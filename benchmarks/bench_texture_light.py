"""The light re-estimate for de-lighting (femtools.fitting.texture_light), its settings tried side by side.

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_texture_light.py [--work /tmp/femtools_bench_texture]
        [--ict-build /tmp/i20_ict/build] [--frames 6] [--synth-frames 4]
        [--full-build /tmp/speed/build_new --full-frame /tmp/speed/frames/seq_000 [--only-full]]

The frames of ``bench_texture.py`` (its ICT single frames, albedo outside the model's span, and its
synth-frames, inside; ``--work`` holds the latter's cached small build and frames, made there by
``bench_texture.py`` when absent), each fitted once (``fit_frame``, default options). For every
setting of :func:`~femtools.fitting.texture_light.relight` (residual ridge weight, bump width,
white-light prior, pull towards the fit's light, the cells the solve pools the texels in: 0 = every
texel its own, the unpooled solve), the frame is de-lit by the re-estimated light
(``relight=False`` texture path with that light) and scored as ``bench_texture.py`` scores its de-lit
texture: RMS against the true albedo over the seen visible face vertices after one gain per
channel; median over the frames, with the median seconds of the ``relight`` call (the same seen face
texels each setting). The baselines: the fit's own light, and the true light.

``--full-build``: the full-size build's frame fitted, and the default (pooled) solve timed against the
same on every texel (``cell_mm=0``) on its seen face texels, with their irradiance's largest relative
difference.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: (residual_weight, width_mm, white_weight, fit_weight, cell_mm); the first is the default, the next four
#: the same solve on every texel (cell 0: unpooled) and in other cells
SETTINGS = ((1e-4, 25.0, 0.0, 0.0, 5.0), (1e-4, 25.0, 0.0, 0.0, 0.0), (1e-4, 25.0, 0.0, 0.0, 2.5),
            (1e-4, 25.0, 0.0, 0.0, 8.0), (1e-4, 25.0, 0.0, 0.0, 12.0),
            (1e-6, 25.0, 0.0, 0.0, 5.0), (1e-5, 25.0, 0.0, 0.0, 5.0), (1e-3, 25.0, 0.0, 0.0, 5.0),
            (1e-4, 15.0, 0.0, 0.0, 5.0), (1e-4, 60.0, 0.0, 0.0, 5.0), (1e-4, 25.0, 0.01, 0.0, 5.0),
            (1e-4, 25.0, 1.0, 0.0, 5.0), (1e-4, 25.0, 0.0, 1e-3, 5.0), (1e9, 25.0, 1.0, 0.0, 5.0))


def _cases(a):
    import bench_texture as bt
    from ict_fit_case import IctFrameRenderer, frame_specs

    from femtools.fitting.build import load_fit_build
    from femtools.fitting.fit import FitOptions, fit_frame
    from femtools.rgbd.open import open_sequence
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    o = FitOptions()
    b, ict = bt.ict_inputs(a)
    rend = IctFrameRenderer(ict, b.full.semantics)
    ict_rows = []
    for spec in frame_specs(ict, a.frames, seed=0):
        out = rend.render(spec, seed=0)
        ict_rows.append((out["frame"], fit_frame(b, out["frame"], o), out["albedo"], out["sh"]))
    work = Path(a.work)
    if not (work / f"synth_frames_n{a.synth_frames}" / "synth_frames.json").is_file():
        bt.synth_case(work, a.synth_frames)
    sb = load_fit_build(work / "small_build")
    seq = read_synth_frames(work / f"synth_frames_n{a.synth_frames}").sequences[0]
    truth, frames = seq.truth(), open_sequence(seq.frames_dir)
    synth_rows = [(frames[i], fit_frame(sb, frames[i], o), sb.full.albedo.synthesize(truth["albedo_coeffs"][i]),
                   truth["sh"][i]) for i in range(len(frames))]
    return [("ICT (out of span)", b, ict_rows), ("synth-frames (in span)", sb, synth_rows)]


def _sweep(name, b, rows):
    import bench_texture as bt

    from femtools.fitting.association import DepthMap
    from femtools.fitting.fit import FitOptions
    from femtools.fitting.texture import frame_texture, level_atlas, pca_texture
    from femtools.fitting.texture_fit import fit_textures
    from femtools.fitting.texture_light import relight, texel_sh_basis

    full, off = b.full, replace(FitOptions().texture, relight=False)
    atlas = level_atlas(b, full)
    prep = []
    for f, r, A, sh_true in rows:
        V = full.model.synthesize(r.alpha, r.beta)
        dm = DepthMap.from_frame(f)
        ft = frame_texture(atlas, V, r.R, r.t, f.color_camera, f.rgb, r.sh, off, depth_map=dm)
        prep.append((f, r, A, sh_true, V, dm, ft, atlas.texels(pca_texture(b, r.albedo_coeffs)),
                     texel_sh_basis(atlas, V, r.R, r.t, 2), atlas.points(V)))

    def score(p, sh):
        f, r, A, _, V, dm = p[:6]
        tex = fit_textures(b, full, V, r.R, r.t, sh, r.albedo_coeffs, f.color_camera, f.rgb, off, depth_map=dm,
                           atlas=atlas)
        return bt.frame_scores(full, atlas, tex, A, V, r.R, r.t, f.color_camera)["delit"]

    print(f"\n{name}: fit's light {np.median([score(p, p[1].sh) for p in prep]):.4f}, true light "
          f"{np.median([score(p, p[3]) for p in prep]):.4f} (median de-lit RMS)")
    print("| residual_weight | width mm | white_weight | fit_weight | cell mm | de-lit RMS (median) | relight s "
          "(median) | per frame |")
    print("|---|---|---|---|---|---|---|---|")
    for rw, width, ww, fw, cell in SETTINGS:
        s, dt = [], []
        for p in prep:
            use = p[6].confidence * atlas.region > 0  # the seen face texels, as relit_frame_texture passes them
            t0 = time.perf_counter()
            rl = relight(p[6].lit[use], p[6].confidence[use], p[8][use], p[7][use], p[9][use], p[1].sh,
                         width_mm=width, residual_weight=rw, white_weight=ww, fit_weight=fw, cell_mm=cell)
            dt.append(time.perf_counter() - t0)
            s.append(score(p, rl.sh))
        print(f"| {rw:g} | {width:g} | {ww:g} | {fw:g} | {cell:g} | {np.median(s):.4f} | {np.median(dt):.3f} | "
              f"{' '.join(f'{x:.4f}' for x in s)} |", flush=True)


def _full_build(build: str, frame: str) -> None:
    """The full-size build's frame: the default (pooled) solve against the same on every texel
    (``cell_mm=0``), timed in turn, and the largest relative difference of their irradiance at the texels."""
    from femtools.fitting import fit_stage as fs
    from femtools.fitting.association import DepthMap
    from femtools.fitting.fit import FitOptions, fit_frame
    from femtools.fitting.texture import frame_texture, level_atlas, pca_texture
    from femtools.fitting.texture_light import _pool, relight, texel_sh_basis

    b, f = fs._open_inputs(build, frame, None, None)
    o = FitOptions()
    r = fit_frame(b, f, o)
    atlas = level_atlas(b, b.full)
    V = b.full.model.synthesize(r.alpha, r.beta)
    ft = frame_texture(atlas, V, r.R, r.t, f.color_camera, f.rgb, r.sh, o.texture, depth_map=DepthMap.from_frame(f))
    rows = np.flatnonzero(ft.confidence * atlas.region > 0)
    args = (ft.lit[rows], ft.confidence[rows], texel_sh_basis(atlas, V, r.R, r.t, 2, rows=rows),
            atlas.texels(pca_texture(b, r.albedo_coeffs), rows), atlas.points(V, rows), r.sh)
    pool = _pool(*args[:5], 25.0, 5.0)
    print(f"\nfull build: {atlas.n_texels} covered texels, {len(rows)} seen face texels, {len(pool.F)} cells, "
          f"{pool.F.shape[1]} bumps")
    out = {}
    for cell in (5.0, 0.0, 5.0):
        t0 = time.perf_counter()
        out[cell] = relight(*args, cell_mm=cell)
        print(f"relight cell_mm={cell:g}: {time.perf_counter() - t0:.3f} s", flush=True)
    E0, E1 = args[2] @ out[0.0].sh, args[2] @ out[5.0].sh
    print(f"irradiance pooled / unpooled - 1: max {np.abs(E1 / E0 - 1).max():.2e}, "
          f"median {np.median(np.abs(E1 / E0 - 1)):.2e}; lit RMS {out[5.0].rms:.6f} against {out[0.0].rms:.6f}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--work", default="/tmp/femtools_bench_texture")
    p.add_argument("--ict-build", default="/tmp/i20_ict/build")
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--synth-frames", type=int, default=4)
    p.add_argument("--full-build", help="also: the pooled solve against the unpooled on this build's frame")
    p.add_argument("--full-frame", help="the frame (sequence folder) of --full-build")
    p.add_argument("--only-full", action="store_true", help="only the --full-build comparison")
    a = p.parse_args()
    if a.full_build:
        _full_build(a.full_build, a.full_frame)
    if a.only_full:
        return 0
    for name, b, rows in _cases(a):
        _sweep(name, b, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
