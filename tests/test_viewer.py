"""The reports' 3-D viewer: the vendored three.js against its pins, the scene format, the report's
files, and (in Chromium) the ready contract, pixels and positions read back from the page."""

from __future__ import annotations

import base64
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.reporting.report import Report
from femtools.reporting.viewer3d import ASSETS, Scene, encode_array, split_uv_seams
from tests import browser_util as bu

ROOT = Path(__file__).resolve().parents[1]


def _vendor_script():
    spec = importlib.util.spec_from_file_location("vendor_three", ROOT / "scripts" / "vendor_three.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_vendored_files_match_the_pins(tmp_path):
    vt = _vendor_script()
    assert vt.check() == []
    names = {name for name, _ in vt.FILES.values()}
    assert names == {Path(a).name for a in ASSETS if a.startswith("vendor/")}
    # the check sees a changed file
    for name in names:
        (tmp_path / name).write_bytes((vt.VENDOR / name).read_bytes())
    (tmp_path / "three.min.js").write_bytes(b"//" + (vt.VENDOR / "three.min.js").read_bytes())
    assert [p for p in vt.check(tmp_path) if "three.min.js" in p]


def test_package_data_ships_the_viewer():
    import fnmatch
    import tomllib

    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["femtools.reporting"]
    for a in ASSETS:
        assert any(fnmatch.fnmatch(f"viewer/{a}", g) for g in globs), a


def test_vendor_script_refuses_a_tarball_that_is_not_the_pinned_one():
    vt = _vendor_script()
    with pytest.raises(SystemExit, match="sha512"):
        vt.extract(b"not a tarball")


def tiny_scene():
    """Two triangles with colours and a layer, a point cloud, a polyline, a camera with a photo."""
    V = np.array([[-40.0, -30.0, 0.0], [40.0, -30.0, 0.0], [40.0, 30.0, 0.0], [-40.0, 30.0, 0.0]]) + [0.123, 0.456, 600.789]
    F = np.array([[0, 1, 2], [0, 2, 3]])
    colors = np.array([[200, 40, 40], [40, 200, 40], [40, 40, 200], [200, 200, 40]], dtype=np.uint8)
    scene = Scene(up=(0, -1, 0), front=(0, 0, -1))
    scene.add_mesh("quad", V, F, colors=colors, layers={"grey": np.full((4, 3), 0.5)})
    scene.add_points("cloud", V + [0, 0, 5.0], colors=np.zeros((4, 3), np.uint8), size_px=4)
    scene.add_lines("edge", V, [[0, 1], [1, 2], [2, 3], [3, 0]])
    photo = np.zeros((60, 80, 3), np.uint8)
    photo[:30, :40] = [250, 250, 250]  # the top-left quarter: the camera view shows it there
    scene.set_camera(np.array([[100.0, 0, 39.5], [0, 100.0, 29.5], [0, 0, 1]]), 80, 60, image=photo)
    return scene, V


def test_scene_arrays_round_trip_and_summary():
    scene, V = tiny_scene()
    spec = json.loads(scene.to_js("tiny").split(" = ", 2)[-1].rstrip(";\n"))
    mesh = spec["meshes"][0]
    got = np.frombuffer(base64.b64decode(mesh["vertices"]["b64"]), "<f4").reshape(mesh["vertices"]["shape"])
    assert np.abs(got - V).max() < 1e-3
    half = encode_array(V, "float16")
    assert half["dtype"] == "f2" and len(base64.b64decode(half["b64"])) == V.size * 2
    assert scene.summary()["meshes"]["quad"] == {"vertices": 4, "faces": 2, "colors": True, "textured": False,
                                                 "layers": ["grey"]}


def test_scene_refuses_bad_input():
    scene = Scene()
    V = np.zeros((3, 3))
    with pytest.raises(InputError, match="indices"):
        scene.add_mesh("m", V, [[0, 1, 3]])
    with pytest.raises(InputError, match=r"\(n, 3\)"):
        scene.add_mesh("m", np.zeros((3, 2)), [[0, 1, 2]])
    with pytest.raises(InputError, match="NaN"):
        scene.add_mesh("m", np.full((3, 3), np.nan), [[0, 1, 2]])
    with pytest.raises(InputError, match="texture needs"):
        scene.add_mesh("m", V, [[0, 1, 2]], texture=np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        scene.add_mesh("m", V, [[0, 1, 2]], colors=np.full((3, 3), 2.0))
    scene.add_mesh("m", V, [[0, 1, 2]])
    with pytest.raises(InputError, match="already used"):
        scene.add_points("m", V)
    with pytest.raises(InputError, match="rotation"):
        scene.set_camera(np.eye(3), 4, 4, R=np.ones((3, 3)))
    with pytest.raises(InputError, match="targets"):
        scene.set_animation("m", [0.0, 1.0], np.zeros((2, 4, 3)), np.zeros((2, 2)))


def test_split_uv_seams():
    V = np.arange(12.0).reshape(4, 3)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    UV = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]])
    F_uv = np.array([[0, 1, 2], [4, 2, 3]])  # vertex 0 has two uvs: a seam
    V2, F2, uv2, src = split_uv_seams(V, F, UV, F_uv)
    assert V2.shape == (5, 3) and np.array_equal(V2, V[src])
    assert np.array_equal(V2[F2], V[F]) and np.array_equal(uv2[F2], UV[F_uv])


def test_report_writes_the_viewer_files(tmp_path):
    scene, _ = tiny_scene()
    r = Report("viewer")
    r.add_viewer("tiny", scene, caption="A quad")
    with pytest.raises(InputError, match="already"):
        r.add_viewer("tiny", scene)
    with pytest.raises(InputError, match="Scene"):
        r.add_viewer("other", {"meshes": []})
    index = r.write(tmp_path / "rep")
    folder = index.parent
    for a in ASSETS:
        assert (folder / "viewer" / Path(a).name).read_bytes() == (ROOT / "femtools/reporting/viewer" / a).read_bytes()
    assert (folder / "viewer" / "scene_tiny.js").is_file()
    page = index.read_text()
    assert 'data-femtools-scene="tiny"' in page and "viewer/scene_tiny.js" in page and 'type="module"' not in page
    block = [b for b in json.loads((folder / "report.json").read_text())["blocks"] if b["type"] == "viewer"][0]
    assert block["scene"]["camera"] == {"width": 80, "height": 60, "image": True} and "b64" not in json.dumps(block)


def animated_scene():
    """A textured quad (uv, a 4x4 texture) animated over three frames by two targets and a pose."""
    V = np.array([[0.0, 0, 0], [50, 0, 0], [50, 50, 0], [0, 50, 0]])
    rng = np.random.default_rng(3)
    targets, weights = rng.normal(size=(2, 4, 3)), np.array([[0.0, 0.0], [1.0, -2.0], [0.5, 3.0]])
    R = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0]), np.eye(3)])
    t = np.array([[0.0, 0, 0], [10, 0, 0], [0, 0, 0]])
    scene = Scene()
    scene.add_mesh("face", V, [[0, 1, 2], [0, 2, 3]], uv=V[:, :2] / 50, texture=rng.integers(0, 255, (4, 4, 3), dtype=np.uint8))
    scene.set_animation("face", [0.0, 0.5, 1.0], targets, weights, R=R, t=t, precision="float16")
    return scene, V, targets, weights, R, t


@pytest.mark.browser
def test_tiny_scene_in_chromium(browser, tmp_path):
    scene, V = tiny_scene()
    r = Report("viewer")
    r.add_viewer("tiny", scene)
    anim, V0, targets, weights, R, t = animated_scene()
    # a report script (as the model explorer is): loaded after the scenes, told when its viewer is ready
    probe = tmp_path / "probe.js"
    probe.write_text('document.querySelector(\'[data-femtools-scene="anim"]\').addEventListener("femtools-viewer-ready",'
                     ' function (e) { document.body.setAttribute("data-probe", e.detail.positions("face").length); });')
    r.add_viewer("anim", anim, scripts=[probe])
    with pytest.raises(InputError, match="clashes"):
        r.add_viewer("x", anim, scripts=[ROOT / "femtools/reporting/viewer/femtools_viewer.js"])
    index = r.write(tmp_path / "rep")
    page, log = bu.open_page(browser, index)
    try:
        assert bu.wait_ready(page, "tiny") == 2
        orbit = bu.canvas_pixels(page, "tiny")
        assert bu.not_blank(orbit)
        assert np.abs(bu.viewer_positions(page, "tiny", "quad") - V).max() < 1e-3
        # switching to the grey layer changes the pixels; the camera view shows the photo's white half
        page.select_option('select[data-mesh="quad"]', "grey")
        grey = bu.canvas_pixels(page, "tiny")
        assert grey.shape == orbit.shape and np.abs(grey.astype(int) - orbit).sum() > 0
        page.click('[data-femtools-scene="tiny"] button[data-action="view-from-camera"]')
        cam = bu.canvas_pixels(page, "tiny")
        h, w = cam.shape[:2]
        assert abs(w / h - 80 / 60) < 0.02
        bright = cam[..., :3].astype(int).sum(axis=-1) > 600
        assert bright[h // 10, w // 10] and not bright[9 * h // 10, w // 10] and not bright[h // 10, 9 * w // 10]
        # the animation: frame 1 held from 0.5 s to 1 s, its basis in float16 (about 5e-4 relative)
        assert bu.wait_ready(page, "anim") == 2
        assert page.get_attribute("body", "data-probe") == "12"
        page.evaluate("window.femtoolsViewers.anim.setTime(0.7)")
        want = V0 + np.einsum("k,knd->nd", weights[1], targets)
        assert np.abs(bu.viewer_positions(page, "anim", "face") - want).max() < 0.05
        world = bu.viewer_positions(page, "anim", "face", world=True)
        assert np.abs(world - (want @ R[1].T + t[1])).max() < 0.05
        assert log.errors == [], log.errors
    finally:
        page.close()
