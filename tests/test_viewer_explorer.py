"""The build report's model explorer (femtools/pipeline/explorer.py, viewer/explorer.js): the
shipped fields recombine to BilinearModel.synthesize, the level rule, and (in Chromium) the page's
sliders, toggles and JavaScript synthesis on the small build's report."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from femtools.pipeline import explorer as ex
from femtools.pyramid.artifacts import read_pyramid
from tests import browser_util as bu

NAME = ex.VIEWER_NAME


def _params(model, a, b):
    """``alpha, beta`` of slider values ``a (K,)``, ``b (L,)`` in prior standard deviations."""
    alpha, beta = model.mu_alpha.copy(), model.mu_beta.copy()
    alpha[:len(a)] += np.asarray(a) * model.sigma_alpha[:len(a)]
    beta[:len(b)] += np.asarray(b) * model.sigma_beta[:len(b)]
    return alpha, beta


def _scene_arrays(scene) -> dict:
    """The scene's extra arrays decoded as the page decodes them (float16 widened)."""
    spec = json.loads(scene.to_js(NAME).split(" = ", 2)[-1].rstrip(";\n"))
    dt = {"f4": "<f4", "f2": "<f2", "u1": "u1", "u4": "<u4"}
    return {k: np.frombuffer(base64.b64decode(d["b64"]), dt[d["dtype"]]).reshape(d["shape"]).astype(np.float64)
            for k, d in spec["arrays"].items()}


def _shipped_fields(arrays) -> np.ndarray:
    K, L, _ = arrays["explorer_dims"].astype(int)
    half = arrays["explorer_half"].astype(bool)
    out = np.empty((half.size, arrays["explorer_fields32"].shape[1]))
    out[~half] = arrays["explorer_fields32"]
    if half.any():
        out[half] = arrays["explorer_fields16"]
    return out.reshape(K + 1, L + 1, -1, 3)


@pytest.fixture(scope="module")
def level(small_build):
    pyramid = read_pyramid(small_build / "pyramid")
    data = ex.explorer_data(pyramid, 2000, small_build / "register")
    return pyramid, data, pyramid.level(2000).model()


def test_shipped_fields_recombine_to_synthesize(level):
    _, data, model = level
    K, L, M = data.dims
    assert (K, L) == (min(ex.N_IDENTITY, model.id_dims), min(ex.N_EXPRESSION, model.exp_dims)) and M > 0
    shipped = _shipped_fields(_scene_arrays(ex.explorer_scene(data)))
    rng = np.random.default_rng(4)
    settings = [(np.zeros(K), np.zeros(L)), (rng.normal(size=K), rng.normal(size=L)),
                (np.full(K, ex.SLIDER_SIGMAS), np.full(L, -ex.SLIDER_SIGMAS))]
    for a, b in settings:
        want = model.synthesize(*_params(model, a, b))
        assert np.abs(ex.recombine(data.fields, a, b) - want).max() < 1e-4
        assert np.abs(ex.recombine(shipped, a, b) - want).max() < 1e-3


def test_half_fields_bound_holds_and_budget_is_kept(level):
    _, data, _ = level
    assert data.half.any() and not data.half[0, 0]  # the mean face needs float32
    assert data.half_bound_mm <= ex.HALF_BUDGET_MM
    f16 = data.fields.astype(np.float32).astype(np.float16).astype(np.float64)
    mixed = np.where(data.half[:, :, None, None], f16, data.fields.astype(np.float32))
    K, L, _ = data.dims
    corner = (np.full(K, ex.SLIDER_SIGMAS), np.full(L, ex.SLIDER_SIGMAS))
    assert np.abs(ex.recombine(mixed, *corner) - ex.recombine(data.fields, *corner)).max() <= data.half_bound_mm + 1e-5
    none, bound = ex.half_fields(data.fields, budget_mm=0.0)
    assert not none.any() and bound == 0.0


def test_level_rule(small_build):
    pyramid = read_pyramid(small_build / "pyramid")
    assert ex.choose_level(pyramid, None, 0)[0].level == 2000
    assert ex.choose_level(pyramid, None, 0, max_target=1500)[0].level == 1000
    # nothing fits: the coarsest level
    data, _, size = ex.choose_level(pyramid, None, ex.REPORT_BUDGET_BYTES)
    assert data.level == 500 and size > 0 and data.distances == {}


def test_a_registration_of_another_model_is_refused(small_build, tmp_path):
    import shutil

    from femtools.errors import InputError

    reg = tmp_path / "register"
    shutil.copytree(small_build / "register", reg)
    np.save(reg / "step2_distance_mm.npy", np.zeros(7))
    with pytest.raises(InputError, match=r"step2_distance_mm.npy.*one distance per model vertex"):
        ex.explorer_data(read_pyramid(small_build / "pyramid"), 1000, reg)


def test_build_report_holds_the_explorer(small_build):
    report = small_build / "report"
    page = (report / "index.html").read_text()
    assert f'data-femtools-scene="{NAME}"' in page and "viewer/explorer.js" in page
    assert (report / "viewer" / "explorer.js").read_bytes() == ex.EXPLORER_SCRIPT.read_bytes()
    total = sum(p.stat().st_size for p in report.rglob("*") if p.is_file())
    assert total < ex.REPORT_BUDGET_BYTES
    block = [b for b in json.loads((report / "report.json").read_text())["blocks"] if b["type"] == "viewer"][0]
    assert block["scripts"] == ["explorer.js"]
    assert set(block["scene"]["meshes"]["face"]["layers"]) == {
        "segments", "registration-landmarks", "registration-dense", "registration-laplacian"}


# ---------------------------------------------------------------------------------------- browser
def _set_sliders(page, values: dict) -> dict:
    """Move sliders as a user does (value, then an input event), wait two frames; the values taken."""
    return page.evaluate("""([name, vals]) => new Promise(ok => {
        Object.keys(vals).forEach(kind => vals[kind].forEach((x, k) => {
            const s = document.querySelector(`[data-explorer="${kind}-${k}"]`);
            s.value = String(x);
            s.dispatchEvent(new Event("input", {bubbles: true}));
        }));
        requestAnimationFrame(() => requestAnimationFrame(() => ok(window.femtoolsExplorers[name].values())));
    })""", [NAME, values])


def _changed(a, b) -> bool:
    return a.shape == b.shape and int(np.abs(a.astype(int) - b).sum()) > 0


@pytest.mark.browser
def test_explorer_in_chromium(browser, small_build, level):
    _, data, model = level
    K, L, M = data.dims
    page, log = bu.open_page(browser, small_build / "report" / "index.html")
    try:
        assert bu.wait_ready(page, NAME) == len(data.faces)
        page.wait_for_selector(f'{bu.container(NAME)}[data-femtools-explorer="ready"]', state="attached",
                               timeout=bu.READY_TIMEOUT_MS)
        page.locator(bu.container(NAME)).scroll_into_view_if_needed()
        mean = bu.canvas_pixels(page, NAME)
        assert bu.not_blank(mean)
        assert np.abs(bu.viewer_positions(page, NAME, "face") - model.synthesize(*_params(model, [], []))).max() < 1e-3
        # three slider settings: the JavaScript synthesis equals the model's at the level
        settings = [{"identity": [1.5, -0.7], "expression": [2.0]},
                    {"identity": [-3, 0.25, 1, 0, 0, 0, 0, 2.5][:K], "expression": [0.5, -1.25, 3][:L]},
                    {"identity": [0.01] * K, "expression": [-2.99] * L, "albedo": [2.0, -1.0][:M]}]
        shots = []
        for s in settings:
            got = _set_sliders(page, s)
            want = model.synthesize(*_params(model, got["identity"], got["expression"]))
            assert np.abs(bu.viewer_positions(page, NAME, "face") - want).max() < 1e-3, s
            shots.append(bu.canvas_pixels(page, NAME))
        assert _changed(mean, shots[0]) and _changed(shots[0], shots[1])
        # the albedo sliders recolour the mesh as AlbedoModel.synthesize
        albedo = read_pyramid(small_build / "pyramid").level(2000).transfer().albedo
        colors = np.asarray(page.evaluate(f"Array.from(window.femtoolsViewers.{NAME}.three.objects.face"
                                          ".geometry.attributes.color.array)")).reshape(-1, 3)
        assert np.abs(colors - albedo.synthesize(np.asarray(got["albedo"]))).max() < 2e-3
        # landmarks and contours follow the surface
        lm = np.asarray(page.evaluate(f"Array.from(window.femtoolsViewers.{NAME}.three.objects.landmarks"
                                      ".geometry.attributes.position.array)")).reshape(-1, 3)
        assert np.abs(lm - want[data.landmarks]).max() < ex.LIFT_MM + 1e-3
        # toggles: hiding the landmarks, then the contours; the segments and a heat map as colours
        before = bu.canvas_pixels(page, NAME)
        for obj in ("landmarks", "contours"):
            page.locator(f'{bu.container(NAME)} label:has-text("{obj}") input').uncheck()
            after = bu.canvas_pixels(page, NAME)
            assert _changed(before, after), obj
            before = after
        for layer in ("segments", "registration-laplacian"):
            page.select_option(f'{bu.container(NAME)} select[data-mesh="face"]', layer)
            after = bu.canvas_pixels(page, NAME)
            assert _changed(before, after), layer
            before = after
        # the layer stays while the shape moves; "Random face" moves it, "Reset" returns to the mean
        page.click(f'{bu.container(NAME)} button[data-action="random-face"]')
        page.evaluate("new Promise(ok => requestAnimationFrame(ok))")
        drawn = page.evaluate(f"window.femtoolsExplorers.{NAME}.values()")
        assert any(drawn["identity"]) and all(abs(x) <= ex.SLIDER_SIGMAS for x in drawn["identity"])
        want = model.synthesize(*_params(model, drawn["identity"], drawn["expression"]))
        assert np.abs(bu.viewer_positions(page, NAME, "face") - want).max() < 1e-3
        page.click(f'{bu.container(NAME)} button[data-action="reset"]')
        assert np.abs(bu.viewer_positions(page, NAME, "face") - data.fields[0, 0]).max() < 1e-3
        assert log.errors == [], log.errors
    finally:
        page.close()


@pytest.mark.browser
def test_explorer_without_albedo_or_semantics(browser, level, tmp_path):
    """A level carrying neither albedo nor semantics (an older build): shape sliders only."""
    import dataclasses

    from femtools.reporting.report import Report

    _, data, model = level
    bare = dataclasses.replace(data, albedo_mean=None, albedo_fields=None, landmarks=None, contours=(),
                               segment_labels=None, segment_names=(), distances={})
    assert len(data.contours) == 17 and len(data.landmarks) == 49 and bare.dims[2] == 0
    r = Report("bare explorer")
    r.add_viewer(NAME, ex.explorer_scene(bare), scripts=[ex.EXPLORER_SCRIPT])
    page, log = bu.open_page(browser, r.write(tmp_path / "rep"))
    try:
        page.wait_for_selector(f'{bu.container(NAME)}[data-femtools-explorer="ready"]', state="attached",
                               timeout=bu.READY_TIMEOUT_MS)
        assert page.locator('[data-explorer^="albedo-"]').count() == 0
        got = _set_sliders(page, {"identity": [1.0], "expression": [0.0, -2.0]})
        want = model.synthesize(*_params(model, got["identity"], got["expression"]))
        assert np.abs(bu.viewer_positions(page, NAME, "face") - want).max() < 1e-3
        assert log.errors == [], log.errors
    finally:
        page.close()
