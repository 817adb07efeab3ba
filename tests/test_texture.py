"""The face's own texture (issue 21): de-lit texels against the true albedo of a synth frame, unseen
texels from the PCA albedo, no seam, the coverage warning, the build without a uv stage, and the
files ``femtools fit`` writes."""

from __future__ import annotations

import json
import os
from dataclasses import replace

import numpy as np
import pytest

from femtools.fitting.texture import (
    TextureOptions,
    channel_gain,
    complete_texture,
    frame_texture,
    level_atlas,
    pca_texture,
    seam_step,
)
from femtools.fitting.texture_fit import fit_textures


@pytest.fixture(scope="module")
def case(small_build, tmp_path_factory):
    """The small build, the atlas of its full level, a synth sequence of 2 frames at 640x480 (the small
    preset's are 160x120: a face 40 px wide, whose albedo detail the pixels blur) and its truth (true
    geometry, pose, lighting and albedo)."""
    from femtools.fitting.build import load_fit_build
    from femtools.rgbd.open import open_sequence
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    b = load_fit_build(small_build)
    out = tmp_path_factory.mktemp("texture_frames") / "frames"
    synth_frames_stage(small_build, out, preset_options("small", qa=False, n_frames=2, scale=1.0))
    seq = read_synth_frames(out).sequences[0]
    truth = seq.truth()
    frames = open_sequence(seq.frames_dir)
    atlas = level_atlas(b, b.full)
    return {"build": b, "atlas": atlas, "truth": truth, "frames": frames, "vertices": seq.vertices(mmap=False)}


def _true_texture(case, i=0, options=None, coeffs=None):
    """``fit_textures`` of frame ``i`` at its true parameters (camera-frame true vertices, identity pose)."""
    from femtools.fitting.association import DepthMap

    b, tr, f = case["build"], case["truth"], case["frames"][i]
    V = np.asarray(case["vertices"][i], np.float64)
    return fit_textures(b, b.full, V, np.eye(3), np.zeros(3), tr["sh"][i],
                        tr["albedo_coeffs"][i] if coeffs is None else coeffs, f.color_camera, f.rgb,
                        options or TextureOptions(), depth_map=DepthMap.from_frame(f), atlas=case["atlas"])


def _rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)))


def test_delit_texels_match_the_true_albedo(case):
    b, atlas, tr = case["build"], case["atlas"], case["truth"]
    tex = _true_texture(case)
    truth = atlas.points(b.full.albedo.synthesize(tr["albedo_coeffs"][0]))
    seen = tex.frame.seen & atlas.region
    assert seen.sum() > 2000
    delit = tex.frame.delit[seen] * tex.gain
    lit = tex.frame.lit[seen]
    # the shading dominates the lit colours (even after a gain per channel); dividing it out leaves the
    # sensor's noise (0.01), 8 bits and the pixels' blur
    assert _rms(delit, truth[seen]) < 0.03
    assert _rms(lit * channel_gain(lit, np.ones(len(lit)), truth[seen]), truth[seen]) > 0.03
    np.testing.assert_allclose(tex.gain, 1.0, atol=0.05)  # true light and albedo: no scale to take up


def test_wrong_lighting_fails_the_same_bound(case):
    """The bound above is one a de-lighting can miss: with a light from the other side it does."""
    b, atlas, tr, f = case["build"], case["atlas"], case["truth"], case["frames"][0]
    sh = np.array(tr["sh"][0], np.float64)
    sh[1:4] *= -1.0  # the first band mirrored: the light from the opposite direction
    V = np.asarray(case["vertices"][0], np.float64)
    ft = frame_texture(atlas, V, np.eye(3), np.zeros(3), f.color_camera, f.rgb, sh)
    truth = atlas.points(b.full.albedo.synthesize(tr["albedo_coeffs"][0]))
    seen = ft.seen & atlas.region
    g = channel_gain(ft.delit, ft.confidence, truth, atlas.region)
    assert _rms(ft.delit[seen] * g, truth[seen]) > 0.03


@pytest.mark.parametrize("shading", ["vertex", "pixel"])
def test_texels_facing_away_left_out_early_change_nothing(case, shading):
    """``frame_texture`` works per texel on those that may face the camera only (the atlas's ``face``): the
    same result as over every texel (an atlas without ``face``), the head turned 70 deg so that more of it
    faces away."""
    from femtools.fitting.texture import _facing_texels

    atlas, tr, f = case["atlas"], case["truth"], case["frames"][0]
    V = np.asarray(case["vertices"][0], np.float64)
    a = np.radians(70.0)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    c = V.mean(axis=0)
    Vr = (V - c) @ Ry.T + c
    I3, z3 = np.eye(3), np.zeros(3)
    from femtools.geometry.surface import vertex_normals

    assert len(_facing_texels(atlas, Vr, vertex_normals(Vr, atlas.faces))) < 0.8 * atlas.n_texels
    got = frame_texture(atlas, Vr, I3, z3, f.color_camera, f.rgb, tr["sh"][0], shading=shading)
    want = frame_texture(replace(atlas, face=None), Vr, I3, z3, f.color_camera, f.rgb, tr["sh"][0], shading=shading)
    assert got.seen.sum() > 1000
    for name in ("lit", "irradiance", "delit", "confidence", "blend"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-12, atol=1e-12, err_msg=name)
    assert got.coverage == pytest.approx(want.coverage) and got.sharpness == pytest.approx(want.sharpness)


def test_unseen_texels_are_the_pca_albedo(case):
    from scipy import ndimage

    b, atlas, tr = case["build"], case["atlas"], case["truth"]
    o = TextureOptions()
    tex = _true_texture(case, options=o)
    pca = np.clip(pca_texture(b, tr["albedo_coeffs"][0]), 0, 1)
    seen_img = atlas.image(tex.frame.seen, False).astype(bool)
    far = ndimage.distance_transform_edt(~seen_img) > o.blend_texels + 1
    assert far.sum() > 1000
    np.testing.assert_allclose(tex.texture[far], pca[far], atol=1e-6)
    outside = ~atlas.image(np.ones(atlas.n_texels), 0.0).astype(bool)  # texels no triangle covers
    np.testing.assert_allclose(tex.texture[outside], pca[outside], atol=1e-6)
    np.testing.assert_allclose(tex.albedo_pca, pca, atol=1e-6)


def test_no_seam_where_the_seen_region_ends(case):
    """A PCA albedo far from the de-lit colours (the model's mean, not the person's): the completed
    texture changes across the seen region's edge no more than inside; a hard switch does not."""
    atlas = case["atlas"]
    n = len(case["truth"]["albedo_coeffs"][0])
    tex = _true_texture(case, coeffs=np.full(n, 2.5))
    seen = tex.frame.seen
    soft = seam_step(atlas, tex.texture, seen)
    hard_img = atlas.image(np.where(seen[:, None], np.nan_to_num(tex.frame.delit * tex.gain),
                                    atlas.texels(tex.albedo_pca)), base=tex.albedo_pca)
    hard = seam_step(atlas, np.clip(hard_img, 0, 1), seen)
    assert soft["boundary_pairs"] > 100
    # a difference of ~0.3 spread over the blend: a per-texel step below 0.012 (a hard switch: ~0.2)
    assert soft["boundary_step"] < min(0.1 * hard["boundary_step"], 0.012)
    true = _true_texture(case)  # the person's own PCA albedo: the edge is no steeper than the face elsewhere
    s = seam_step(atlas, true.texture, true.frame.seen)
    assert s["boundary_step"] < 1.5 * s["interior_step"] + 0.001


def test_completion_without_any_seen_texel_is_the_pca(case):
    atlas = case["atlas"]
    pca = np.full((atlas.height, atlas.width, 3), 0.4)
    out = complete_texture(atlas, np.full((atlas.n_texels, 3), np.nan), np.zeros(atlas.n_texels), pca, 16.0)
    np.testing.assert_allclose(out, 0.4)


def test_coverage_warning(case):
    tex = _true_texture(case, options=TextureOptions(min_coverage=0.99))
    assert tex.record["coverage"] < 0.99
    assert len(tex.warnings) == 1 and "face region's texels" in tex.warnings[0]
    assert not _true_texture(case, options=TextureOptions(min_coverage=0.0)).warnings


def test_fit_writes_the_textures(small_build, small_frames, tmp_path):
    from click.testing import CliRunner

    from femtools_cli.main import main

    out = tmp_path / "fit"
    res = CliRunner().invoke(main, ["fit", str(small_build), str(small_frames / "seq_000"), str(out),
                                    "--set", "texture_min_coverage=0.99"])
    assert res.exit_code in (0, 5), res.output
    for name in ("texture.png", "texture_lit.png", "texture_confidence.png", "albedo_pca.png", "fit.obj",
                 "fit.mtl", "texture.json"):
        assert (out / name).is_file(), name
    assert not (out / "fit.png").exists()
    assert "map_Kd texture.png" in (out / "fit.mtl").read_text()
    rec = json.loads((out / "fit.json").read_text())
    assert 0 < rec["texture"]["coverage"] < 0.99
    assert any("face region's texels" in w for w in rec["warnings"])
    assert "face region's texels" in res.output


def _build_without_uv(small_build, tmp_path):
    d = tmp_path / "no_uv"
    d.mkdir()
    for entry in os.listdir(small_build):
        if entry != "uv":
            os.symlink(small_build / entry, d / entry)
    return d


def test_a_build_without_uv_is_refused_naming_the_command(small_build, small_frames, tmp_path):
    from click.testing import CliRunner

    from femtools_cli.main import main

    d = _build_without_uv(small_build, tmp_path)
    res = CliRunner().invoke(main, ["fit", str(d), str(small_frames / "seq_000"), str(tmp_path / "out")])
    assert res.exit_code == 2, res.output
    assert "no uv stage" in res.output and "femtools uv" in res.output and "texture_enabled=false" in res.output
    assert not (tmp_path / "out").exists()


def test_options_are_checked():
    from femtools.errors import OptionsError

    with pytest.raises(OptionsError):
        replace(TextureOptions(), blend_texels=0.0)
    with pytest.raises(OptionsError):
        TextureOptions(min_view_cos=1.0)
