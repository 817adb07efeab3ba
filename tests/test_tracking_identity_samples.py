"""The tracker's identity frames and keyframes take their lighting and albedo pixels as ``femtools fit``
does (femtools.tracking.identity.frame_samples: the occlusion test and the pixel budget of FitOptions),
on small-build synth frames (320x240: at 160x120 the face has too few pixels for the test) with the
mouth covered by synth-frames' occluder."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from femtools.fitting.appearance import fit_appearance
from femtools.fitting.appearance_linear import albedo_vertices
from femtools.fitting.appearance_pixels import face_samples
from femtools.fitting.fit import FitOptions
from femtools.tracking import identity, keyframes
from femtools.tracking.identity import fit_frame_appearance, frame_samples
from femtools.tracking.options import TrackOptions


@pytest.fixture(scope="module")
def occluded(small_build, tmp_path_factory):
    from femtools.fitting.build import load_fit_build
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    out = tmp_path_factory.mktemp("occluded_frames") / "frames"
    synth_frames_stage(small_build, out, preset_options("small", qa=False, n_frames=2, seed=3, scale=0.5,
                                                        occluder_enabled=True))
    s = read_synth_frames(out).sequences[0]
    fb = load_fit_build(small_build)
    level = fb.level(2000)
    frames, truth = list(s.frames()), s.truth()

    def geometry(i):
        return truth["R"][i], truth["t"][i], truth["alpha"][i], truth["beta"][i]

    def albedo_error(c):
        true = albedo_vertices(level.albedo, truth["albedo_coeffs"][0])
        return float(np.abs(albedo_vertices(level.albedo, c) - true)[level.face_region].mean())

    return SimpleNamespace(level=level, frames=frames, geometry=geometry, albedo_error=albedo_error)


def test_identity_frame_pixels_leave_out_the_occluder(occluded):
    s, o = occluded, TrackOptions().appearance
    frame, g = s.frames[0], s.geometry(0)
    fo = FitOptions()
    got = frame_samples(s.level, frame, *g, o)
    ref = face_samples(s.level, frame, *g, o, occlusion_mm=fo.occlusion_mm, max_pixels=fo.appearance_max_pixels)
    np.testing.assert_array_equal(got.pixels, ref.pixels)
    every = face_samples(s.level, frame, *g, o, occlusion_mm=0.0, max_pixels=None)
    dropped = np.setdiff1d(every.pixels, got.pixels)
    assert len(dropped) > 50 and np.isin(got.pixels, every.pixels).all()
    # what was dropped is the occluder's blue, not skin
    rgb = frame.rgb.reshape(-1, 3)
    assert np.median(rgb[dropped, 2] - rgb[dropped, 0]) > 0.1 > np.median(rgb[got.pixels, 2] - rgb[got.pixels, 0])
    # so the albedo at the true geometry is nearer the truth than from every face pixel
    app = fit_frame_appearance(s.level, frame, *g, o)
    plain = fit_appearance(every, s.level.albedo, o)
    assert s.albedo_error(app.albedo_coeffs) < s.albedo_error(plain.albedo_coeffs), \
        (s.albedo_error(app.albedo_coeffs), s.albedo_error(plain.albedo_coeffs))


def test_keyframe_albedo_takes_the_same_pixels(occluded, monkeypatch):
    s, o = occluded, TrackOptions()
    kfs = []
    for i in range(len(s.frames)):
        R, t, _, beta = s.geometry(i)
        kfs.append(SimpleNamespace(frame=s.frames[i], R=R, t=t, beta=beta))
    alpha = s.geometry(0)[2]
    c, light = keyframes._joint_albedo(kfs, alpha, s.level, o)
    assert len(light) == len(kfs)

    def every_pixel(level, frame, R, t, alpha, beta, options):
        return face_samples(level, frame, R, t, alpha, beta, options, occlusion_mm=0.0, max_pixels=None)

    monkeypatch.setattr(identity, "frame_samples", every_pixel)
    c_plain, _ = keyframes._joint_albedo(kfs, alpha, s.level, o)
    assert s.albedo_error(c) < s.albedo_error(c_plain), (s.albedo_error(c), s.albedo_error(c_plain))
