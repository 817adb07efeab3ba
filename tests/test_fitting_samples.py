"""The one sample path of the appearance fits (femtools.fitting.appearance_pixels.face_samples) and the
rules it shares with the photometric stage's samples: the face region, the occlusion test with its
fallback, the even subset. On the photometric tests' scene (a shaded ~3K-vertex face at 320x240,
depth at 160x120) and its frame with a patch held in front of the face."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from test_fitting_photometric import CAM, _occluded, scene  # noqa: F401  (scene: the fixture)

from femtools.errors import NoDataError
from femtools.fitting.appearance import AppearanceOptions
from femtools.fitting.appearance_pixels import (
    drop_covered,
    even_subset,
    face_hits,
    face_pixel_mask,
    face_samples,
    pixel_samples,
)
from femtools.fitting.params import unpack
from femtools.geometry.camera import Pose
from femtools.geometry.raycast import Renderer

BOX = (130, 190, 100, 160)  # the patch, colour pixels (c0, c1, r0, r1)


def _truth(s):
    return unpack(s.x, s.model)


def _samples(s, frame, **kw):
    R, t, a, b = _truth(s)
    kw = {"occlusion_mm": 10.0, "max_pixels": None, **kw}
    return face_samples(s.level, frame, R, t, a, b, kw.pop("appearance", AppearanceOptions()), **kw)


def _in_box(pixels, margin=0):
    rows, cols = np.divmod(np.asarray(pixels), CAM.width)
    return (cols >= BOX[0] - margin) & (cols < BOX[1] + margin) & (rows >= BOX[2] - margin) & (rows < BOX[3] + margin)


def test_face_hits_are_the_triangles_inside_the_region(scene):  # noqa: F811
    s = scene
    R, t, a, b = _truth(s)
    F = s.model.faces
    hits = Renderer(CAM, F).cast(s.model.synthesize(a, b), Pose(R, t))
    on = face_hits(hits, F, s.level.face_region)
    corners_in = s.level.face_region[F[hits.hit_face]]
    np.testing.assert_array_equal(on, corners_in.all(axis=1))
    assert on.any() and not on.all() and (corners_in.any(axis=1) & ~on).any()  # straddling triangles left out
    mask = face_pixel_mask(s.level, hits)
    assert mask.sum() == on.sum() and mask.reshape(-1)[hits.pixels[on]].all()


def test_drop_covered_keeps_enough_or_nothing_changes():
    X = np.arange(30.0).reshape(10, 3)
    keep = np.array([True] * 8 + [False] * 2)
    seen = []

    def covered(P):
        seen.append(len(P))
        return P[:, 0] < 9.0  # the first three points

    out = drop_covered(keep, X, covered)
    np.testing.assert_array_equal(out, [False] * 3 + [True] * 5 + [False] * 2)
    assert seen == [8]  # asked about the candidates only
    assert keep.sum() == 8  # a new array
    # fewer than min_kept left: unchanged, not emptied
    np.testing.assert_array_equal(drop_covered(keep, X, covered, min_kept=6), keep)
    np.testing.assert_array_equal(drop_covered(keep, X, covered, min_kept=5), out)
    np.testing.assert_array_equal(drop_covered(keep, X, None), keep)
    assert not drop_covered(np.zeros(10, bool), X, covered).any() and seen == [8, 8, 8]


def test_even_subset_spreads_over_all_and_keeps_the_ends():
    np.testing.assert_array_equal(even_subset(10, 4), [0, 3, 6, 9])
    np.testing.assert_array_equal(even_subset(5, 9), np.arange(5))
    sub = even_subset(1000, 37)
    assert len(sub) == 37 and sub[0] == 0 and sub[-1] == 999 and np.ptp(np.diff(sub)) <= 1


def test_face_samples_leave_out_what_the_depth_shows_covered(scene):  # noqa: F811
    s = scene
    fr = _occluded(s, BOX)
    every = _samples(s, fr, occlusion_mm=0.0)
    kept = _samples(s, fr)
    assert _in_box(every.pixels).sum() > 200
    # every pixel away from the patch is kept (the depth pixels are 2x2 colour pixels: its edge blurs)
    away = ~_in_box(every.pixels, margin=3)
    assert np.isin(every.pixels[away], kept.pixels).all()
    assert np.isin(every.pixels[_in_box(every.pixels)], kept.pixels).mean() < 0.05
    # the same pixels as pixel_samples on the face mask with the test off, and the frame's colours
    R, t, a, b = _truth(s)
    hits = Renderer(CAM, s.model.faces).cast(s.model.synthesize(a, b), Pose(R, t))
    plain = pixel_samples(hits, s.model.faces, fr.rgb, mask=face_pixel_mask(s.level, hits), min_view_cos=0.2)
    np.testing.assert_array_equal(every.pixels, plain.pixels)
    np.testing.assert_array_equal(kept.colors, fr.rgb.reshape(-1, 3)[kept.pixels])
    # grazing pixels are left out, and the lighting-fit options reach the samples
    assert _samples(s, fr, min_view_cos=0.0).n_pixels > kept.n_pixels
    assert _samples(s, fr, appearance=AppearanceOptions(shading="pixel")).shading == "pixel"
    # the budget: at most max_pixels, spread over the kept ones
    few = _samples(s, fr, max_pixels=500)
    assert few.n_pixels == 500 and np.isin(few.pixels, kept.pixels).all()
    assert few.pixels[0] == kept.pixels[0] and few.pixels[-1] == kept.pixels[-1]


def test_face_samples_keep_the_face_when_the_test_would_leave_too_few(scene):  # noqa: F811
    s = scene
    f = s.frame
    ref = _samples(s, f, occlusion_mm=0.0)
    # depth 60 mm nearer everywhere: every pixel "covered", so none is dropped
    near = replace(f, depth=np.asarray(f.depth) - 60.0)
    np.testing.assert_array_equal(_samples(s, near).pixels, ref.pixels)
    # no depth: no test
    none = replace(f, depth=np.full(f.depth.shape, np.nan))
    np.testing.assert_array_equal(_samples(s, none).pixels, ref.pixels)
    # and a mesh outside the image has no sample at all
    R, t, a, b = _truth(s)
    with pytest.raises(NoDataError):
        face_samples(s.level, f, R, t + np.array([5000.0, 0.0, 0.0]), a, b, AppearanceOptions(),
                     occlusion_mm=10.0, max_pixels=None)
