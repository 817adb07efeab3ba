"""The fit report's 3-D view (femtools.fitting.fit_view): the depth points and their residuals, and
a real ``femtools fit`` report opened from disk in Chromium (ready, not blank, the camera view, the
mesh read back against fit.obj)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

from femtools.fitting.fit_view import MAX_POINTS, depth_points, residual_colors, signed_residual
from femtools.geometry.camera import Camera, Pose
from tests import browser_util as bu


def _plane(z=500.0, n=11, size=200.0):
    xs, ys = np.meshgrid(np.linspace(-size / 2, size / 2, n), np.linspace(-size / 2, size / 2, n))
    V = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    # wound so the normals point towards the camera (-z), as a face seen from it
    F = np.concatenate([np.stack([a, c, b], 1), np.stack([a, d, c], 1)])
    return V, F


def test_signed_residual_is_positive_in_front_of_the_surface():
    V, F = _plane()
    P = np.array([[0.0, 0, 498.0], [10, 10, 503.0], [20, -5, 500.0]])
    np.testing.assert_allclose(signed_residual(P, V, F), [2.0, -3.0, 0.0], atol=1e-6)
    c = residual_colors(np.array([0.0, 4.0, -4.0, 8.0, 50.0]))
    assert c.dtype == np.uint8 and (c[0] > 240).all()  # zero: white
    assert c[1, 0] > c[1, 2] and c[2, 2] > c[2, 0]  # positive red, negative blue
    assert tuple(c[4]) == (158, 158, 158)  # far from the surface: grey, not the face


def test_depth_points_are_cropped_and_thinned():
    cam = Camera(200.0, 200.0, 79.5, 59.5, 160, 120)
    depth = np.full((120, 160), 500.0)
    depth[:, :20] = 2000.0  # a wall far behind the face: dropped
    depth[0, 30] = np.nan
    frame = SimpleNamespace(depth=depth, depth_camera=cam, depth_to_color=Pose(np.eye(3), np.array([1.0, 0, 0])))
    V, _ = _plane(z=500.0, size=400.0)
    P, pix = depth_points(frame, V, max_points=MAX_POINTS)
    assert len(P) == 140 * 120 - 1 and np.all(pix[:, 1] >= 20)  # the wall and the hole dropped
    r, c = pix[0]
    np.testing.assert_allclose(P[0], [(c - 79.5) / 200 * 500 + 1.0, (r - 59.5) / 200 * 500, 500.0])
    P2, pix2 = depth_points(frame, V, max_points=1000)
    assert 0 < len(P2) <= 1000 and len(np.unique(np.diff(np.unique(pix2[:, 1])))) == 1  # one stride


@pytest.fixture(scope="module")
def fit_out(small_build, small_frames, tmp_path_factory):
    """``femtools fit`` of the small build's first synthetic frame, through the command line."""
    from femtools_cli.main import main

    out = tmp_path_factory.mktemp("viewer_fit") / "fit"
    r = CliRunner().invoke(main, ["fit", str(small_build), str(small_frames / "seq_000"), str(out)],
                           catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return out


def test_fit_report_records_the_view(fit_out):
    rep = json.loads((fit_out / "qa" / "report.json").read_text())
    (block,) = [b for b in rep["blocks"] if b["type"] == "viewer"]
    scene = block["scene"]
    assert scene["meshes"]["mesh"]["textured"] == (fit_out / "texture.png").is_file()
    assert 0 < scene["points"]["depth"]["points"] <= MAX_POINTS
    assert scene["camera"]["image"]
    for name in ("three.min.js", "OrbitControls.js", "LICENSE", "femtools_viewer.js", "scene_fit.js"):
        assert (fit_out / "qa" / "viewer" / name).is_file()


@pytest.mark.browser
def test_fit_report_in_chromium(browser, fit_out, small_frames):
    from femtools.mesh import read_obj

    page, log = bu.open_page(browser, fit_out / "qa" / "index.html")
    try:
        obj = read_obj(fit_out / "fit.obj")
        assert bu.wait_ready(page, "fit") == len(obj.faces)
        orbit = bu.canvas_pixels(page, "fit")
        assert bu.not_blank(orbit)
        src = np.asarray(page.evaluate("Array.from(window.femtoolsViewers.fit.arrays.mesh_source.data)"), np.int64)
        V = bu.viewer_positions(page, "fit", "mesh")
        assert V.shape == (len(src), 3) and set(src.tolist()) == set(range(len(obj.V)))
        assert np.abs(V - obj.V[src]).max() < 1e-3  # fit.obj: mm in the colour camera, 6 decimals
        page.click('[data-femtools-scene="fit"] button[data-action="view-from-camera"]')
        camera = bu.canvas_pixels(page, "fit")
        cam = json.loads((fit_out / "fit.json").read_text())["camera"]
        h, w = camera.shape[:2]
        assert abs(w / h - cam["width"] / cam["height"]) < 0.02
        assert bu.not_blank(camera)
        # the photo behind the mesh: the view's corners are the frame's corners (the face is central)
        from PIL import Image

        from femtools.rgbd.open import open_frame

        rgb = open_frame(small_frames / "seq_000").rgb
        seen = np.asarray(Image.fromarray(camera[..., :3]).resize((cam["width"], cam["height"]), Image.BILINEAR)) / 255.0
        for rows, cols in ((slice(2, 12), slice(2, 12)), (slice(-12, -2), slice(-12, -2))):
            assert np.abs(seen[rows, cols] - rgb[rows, cols]).mean() < 0.08
            assert np.abs(seen[rows, cols] - np.array([0xF4, 0xF5, 0xF7]) / 255).mean() > 0.08  # not the orbit background
        assert log.errors == [], log.errors
    finally:
        page.close()
