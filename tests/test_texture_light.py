"""The lighting re-estimated for de-lighting (issue 21, femtools.fitting.texture_light) on frames whose
albedo lies outside the model's span: one frame, and two fused (femtools.tracking.texture_fuse)."""

from __future__ import annotations

import numpy as np
import pytest

from femtools.fitting.texture import TextureOptions, channel_gain, frame_texture, level_atlas, pca_texture
from femtools.fitting.texture_light import relight, relit_frame_texture, texel_sh_basis

OFF = TextureOptions(relight=False)


def _off_span(V: np.ndarray, A: np.ndarray) -> np.ndarray:
    """The PCA albedo plus smooth colour fields over the face (no PCA component holds them)."""
    X = V - V.mean(axis=0)
    r = np.random.default_rng(3)
    fields = np.sin(X @ r.uniform(-1, 1, (3, 3)).T / 30.0 + r.uniform(0, 6, 3))
    return np.clip(A + 0.08 * fields @ r.uniform(0.3, 1.0, (3, 3)), 0.02, 1.0)


@pytest.fixture(scope="module")
def off_span_frames(small_build, small_frames):
    """Two frames of the small synth sequence re-rendered with an out-of-span albedo, their true
    geometry and light, and the light the PCA albedo alone explains them by (a fit's light)."""
    from femtools.fitting.build import load_fit_build
    from femtools.geometry.camera import Pose
    from femtools.geometry.raycast import Renderer
    from femtools.rgbd.open import open_sequence
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    b = load_fit_build(small_build)
    seq = read_synth_frames(small_frames).sequences[0]
    tr, frames, Vs = seq.truth(), open_sequence(seq.frames_dir), seq.vertices(mmap=False)
    atlas = level_atlas(b, b.full)
    coeffs = tr["albedo_coeffs"][0]
    pca = pca_texture(b, coeffs)
    V0 = np.asarray(Vs[0], np.float64)
    A = _off_span(V0, b.full.albedo.synthesize(coeffs))
    out = []
    for i in (0, len(frames) - 1):
        f, V = frames[i], np.asarray(Vs[i], np.float64)
        cam = f.color_camera.scaled(4.0)  # 640 x 480: the small frames' 160 x 120 blur more than the light errs
        I3, z3 = np.eye(3), np.zeros(3)
        img = Renderer(cam, b.full.faces, nthreads=1).render(V, Pose(I3, z3), albedo=A,
                                                                         coeffs=tr["sh"][i], background=0.0)
        rgb = np.clip(np.nan_to_num(img.color), 0, 1)
        ft = frame_texture(atlas, V, I3, z3, cam, rgb, tr["sh"][i], OFF)
        B = texel_sh_basis(atlas, V, I3, z3, 2)
        P = atlas.texels(pca)
        w = ft.confidence * atlas.region
        use = w > 0
        sh_pca = np.stack([_wls(P[use, c:c + 1] * B[use], ft.lit[use, c], w[use]) for c in range(3)], axis=1)
        out.append(dict(cam=cam, V=V, rgb=rgb, sh=tr["sh"][i], sh_pca=sh_pca, B=B, coeffs=coeffs))
    return b, atlas, pca, atlas.points(A), out


def _wls(A, b, w):
    """The weighted least-squares solution of ``A x = b``."""
    sw = np.sqrt(w)[:, None]
    return np.linalg.lstsq(A * sw, b * sw[:, 0], rcond=None)[0]


def _delit_rms(ft, atlas, truth, pca) -> float:
    use = ft.seen & atlas.region
    g = channel_gain(ft.delit, ft.confidence, truth, use)
    return float(np.sqrt(np.mean((ft.delit[use] * g - truth[use]) ** 2)))


def test_relit_light_de_lights_an_off_span_albedo_better(off_span_frames):
    b, atlas, pca, truth, frames = off_span_frames
    I3, z3 = np.eye(3), np.zeros(3)
    for fr in frames[:1]:
        cam, rgb, V = fr["cam"], fr["rgb"], fr["V"]
        true = _delit_rms(frame_texture(atlas, V, I3, z3, cam, rgb, fr["sh"], OFF), atlas, truth, pca)
        old = _delit_rms(frame_texture(atlas, V, I3, z3, cam, rgb, fr["sh_pca"], OFF), atlas, truth, pca)
        ft, rl = relit_frame_texture(atlas, V, I3, z3, cam, rgb, fr["sh_pca"], pca, OFF)
        new = _delit_rms(ft, atlas, truth, pca)
        assert rl is not None and rl.rms < rl.rms_fit  # the residual explains what the PCA albedo could not
        assert old > 1.5 * true  # the case: the PCA's light is off
        assert new < 0.7 * old, (true, old, new)


def test_relit_frame_texture_keeps_the_fit_light_when_too_little_is_seen(off_span_frames):
    b, atlas, pca, truth, frames = off_span_frames
    fr = frames[0]
    cam = fr["cam"]
    rgb = np.zeros_like(fr["rgb"])  # black: every texel below the saturation test passes, none lit
    I3, z3 = np.eye(3), np.zeros(3)
    far = fr["V"] + np.array([0.0, 0.0, 1e6])  # behind the far plane of nothing: no texel projects
    ft, rl = relit_frame_texture(atlas, far, I3, z3, cam, rgb, fr["sh_pca"], pca, OFF)
    assert rl is None and not ft.seen.any()


def test_fusion_of_relit_frames_is_nearer_the_truth(off_span_frames):
    from femtools.tracking.texture_fuse import TextureFusion, _frame

    b, atlas, pca, truth, frames = off_span_frames
    I3, z3 = np.eye(3), np.zeros(3)
    errs = {}
    for relit in (False, True):
        fusion = TextureFusion(atlas, pca, TextureOptions(relight=relit))
        for j, fr in enumerate(frames):
            fusion.add(_frame(fusion, fr["V"], I3, z3, fr["cam"], fr["rgb"], fr["sh_pca"], shading="vertex"), j)
        fused = fusion.result()
        use = np.isfinite(fused.delit).all(axis=1) & atlas.region
        g = channel_gain(fused.delit, use.astype(float), truth, use)
        errs[relit] = float(np.sqrt(np.mean((fused.delit[use] * g - truth[use]) ** 2)))
    assert errs[True] < 0.7 * errs[False], errs


def test_fit_textures_de_light_by_the_relit_light_by_default(off_span_frames):
    """``femtools fit``'s texture path (``fit_textures``, default options) on a frame whose albedo is outside
    the span, given the light the PCA albedo explains it by: nearer the truth than with ``relight=false``."""
    from femtools.fitting.texture_fit import fit_textures

    b, atlas, pca, truth, frames = off_span_frames
    fr = frames[0]
    I3, z3 = np.eye(3), np.zeros(3)
    assert TextureOptions().relight
    tex = {o.relight: fit_textures(b, b.full, fr["V"], I3, z3, fr["sh_pca"], fr["coeffs"], fr["cam"], fr["rgb"], o,
                                   atlas=atlas) for o in (TextureOptions(), OFF)}
    assert tex[True].record["relight"] is not None and tex[False].record["relight"] is None
    err = {k: _delit_rms(t.frame, atlas, truth, pca) for k, t in tex.items()}
    assert err[True] < 0.7 * err[False], err


def test_pooled_solve_gives_the_per_texel_light(off_span_frames):
    """The alternation on the cells' moments (default ``cell_mm``) and on every texel (``cell_mm=0``) give
    the same irradiance within a fraction of a percent; the per-texel solve explains the colours as well."""
    b, atlas, pca, truth, frames = off_span_frames
    fr = frames[0]
    I3, z3 = np.eye(3), np.zeros(3)
    ft = frame_texture(atlas, fr["V"], I3, z3, fr["cam"], fr["rgb"], fr["sh_pca"], OFF)
    rows = np.flatnonzero(ft.confidence * atlas.region > 0)
    args = (ft.lit[rows], ft.confidence[rows], fr["B"][rows], atlas.texels(pca, rows), atlas.points(fr["V"], rows),
            fr["sh_pca"])
    n = 4  # alternations: the same few for both (the unpooled solve costs seconds per alternation)
    pooled, exact = relight(*args, iterations=n), relight(*args, cell_mm=0.0, iterations=n)
    E0, E1 = args[2] @ exact.sh, args[2] @ pooled.sh
    assert np.abs(E1 / E0 - 1).max() < 0.01, np.abs(E1 / E0 - 1).max()
    assert np.abs(pooled.rms - exact.rms) < 0.05 * exact.rms
    assert exact.rms_fit == pytest.approx(pooled.rms_fit, rel=1e-9)  # no residual: no pooling in it
    far = relight(*args, cell_mm=1e4, iterations=n)  # one cell: the residual a constant, the light takes the rest
    assert np.abs(args[2] @ far.sh / E0 - 1).max() > 3 * np.abs(E1 / E0 - 1).max()
