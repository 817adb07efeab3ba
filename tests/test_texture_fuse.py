"""The texture fused over frames (issue 21): the weighted mean, its coverage, ``femtools track``'s files."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from femtools.fitting.texture import TextureOptions, channel_gain, frame_texture, level_atlas, pca_texture
from femtools.tracking.texture_fuse import TextureFusion


@pytest.fixture(scope="module")
def two_frames(small_build, small_frames):
    """Frame textures of the small synth sequence's first and last frames at their true parameters."""
    from femtools.fitting.association import DepthMap
    from femtools.fitting.build import load_fit_build
    from femtools.rgbd.open import open_sequence
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    b = load_fit_build(small_build)
    seq = read_synth_frames(small_frames).sequences[0]
    tr, frames, Vs = seq.truth(), open_sequence(seq.frames_dir), seq.vertices(mmap=False)
    atlas = level_atlas(b, b.full)
    out = []
    for i in (0, len(frames) - 1):
        f = frames[i]
        out.append(frame_texture(atlas, np.asarray(Vs[i], np.float64), np.eye(3), np.zeros(3), f.color_camera, f.rgb,
                                 tr["sh"][i], depth_map=DepthMap.from_frame(f)))
    return b, atlas, tr, out


def test_fusion_is_the_weighted_mean_and_covers_more(two_frames):
    b, atlas, tr, (a, c) = two_frames
    pca = pca_texture(b, tr["albedo_coeffs"][0])
    fusion = TextureFusion(atlas, pca, TextureOptions())
    fusion.add(a, 0)
    fusion.add(c, 3)
    fused = fusion.result()
    P = atlas.texels(pca)
    ga = channel_gain(a.delit, a.confidence, P, atlas.region)
    gc = channel_gain(c.delit, c.confidence, P, atlas.region)
    wc = np.clip(c.sharpness / a.sharpness, 0.1, 10.0)
    both = np.flatnonzero(a.seen & c.seen)
    assert both.size > 100
    k = both[:50]
    want = (a.confidence[k, None] * a.delit[k] * ga + wc * c.confidence[k, None] * c.delit[k] * gc) / \
        (a.confidence[k, None] + wc * c.confidence[k, None])
    np.testing.assert_allclose(fused.delit[k], want, rtol=1e-9)
    assert fused.record["coverage"] >= max(a.coverage, c.coverage)
    assert fused.record["coverage"] > min(a.coverage, c.coverage) + 0.005  # the frames saw different texels
    np.testing.assert_array_equal(fused.count[both], 2)
    truth = atlas.points(b.full.albedo.synthesize(tr["albedo_coeffs"][0]))
    seen = (fused.count > 0) & atlas.region
    assert np.sqrt(np.mean((fused.delit[seen] - truth[seen]) ** 2)) < 0.05  # 160x120 frames: blur dominates


def test_track_writes_the_fused_texture(small_build, small_frames, tmp_path):
    from femtools.tracking.options import TrackOptions
    from femtools.tracking.stage import track_stage

    out = tmp_path / "track"
    r = track_stage(small_build, small_frames / "seq_000", out, TrackOptions(video=False))
    for name in ("texture.png", "texture_coverage.png", "texture_figure.png", "albedo_pca.png", "texture.json"):
        assert (out / name).is_file(), name
    rec = json.loads((out / "texture.json").read_text())
    assert 1 <= rec["n_frames"] <= r.track["frames"] and 0 < rec["coverage"] <= 1
    assert r.paths["texture"] == out / "texture.png"


def test_track_without_uv_is_refused_before_tracking(small_build, small_frames, tmp_path):
    from femtools.errors import InputError
    from femtools.tracking.options import TrackOptions
    from femtools.tracking.stage import track_stage

    d = tmp_path / "no_uv"
    d.mkdir()
    for entry in os.listdir(small_build):
        if entry != "uv":
            os.symlink(small_build / entry, d / entry)
    with pytest.raises(InputError, match="no uv stage.*femtools uv"):
        track_stage(d, small_frames / "seq_000", tmp_path / "out", TrackOptions(video=False))
    assert not (tmp_path / "out").exists()


def test_photos_write_the_fused_texture(small_build, tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_photos_identity import synthetic_photos

    from femtools.rgbd.folder import write_folder
    from femtools.tracking.photos_stage import fit_photos_stage

    frames, _ = synthetic_photos(small_build, 2, 0, scales=(1.0,))
    r = fit_photos_stage(small_build, write_folder(tmp_path / "photos", frames), tmp_path / "out")
    rec = json.loads((tmp_path / "out" / "texture.json").read_text())
    assert rec["n_frames"] == 2 and rec["coverage"] > max(f["coverage"] for f in rec["frames"]) - 1e-9
    assert r.paths["texture"] == tmp_path / "out" / "texture.png" and r.paths["texture"].is_file()
    assert r.paths["record"].name == "photos.json"
