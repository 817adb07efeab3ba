"""Registration measured by its correspondence on known-truth cases (tests/registration_cases.py).

The default suite runs the small synthetic preset (a left-out identity remeshed, moved, in BFM
2009 micrometres and winding: its own mesh is the truth of every model vertex); the slow tests
run the ICT-FaceKit cases of issue 11 (a new person from every identity mode, 57K-vertex donor).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from registration_cases import ICT, ICT_FACE_AREA, ICT_NARROW_FACE, ict_case, ict_model, synthetic_case

from femtools.errors import InputError
from femtools.registration.dense import DenseFitOptions
from femtools.registration.laplacian import LaplacianOptions
from femtools.registration.stage import RegisterOptions, register_stage

pytest.importorskip("pymeshlab")

STEPS = ("landmarks", "dense", "laplacian")


def _register(case, out, options=None, **kwargs):
    return register_stage(case.bundle, case.donor, out, options or RegisterOptions(render=False),
                          truth_vertices=case.truth, **case.landmark_kwargs(), **kwargs)


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    root = tmp_path_factory.mktemp("truth_cases")
    return {"full": synthetic_case(root), "front": synthetic_case(root, crop_front=0.5, name="front")}


@pytest.fixture(scope="module")
def full_run(cases, tmp_path_factory):
    return _register(cases["full"], tmp_path_factory.mktemp("truth_reg") / "reg", RegisterOptions())


def test_correspondence_falls_step_by_step_and_is_recorded(full_run):
    r = full_run
    means = [r.correspondence[k].summary()["regions"]["all"]["mean"] for k in STEPS]
    assert means[0] > means[1] > means[2], means
    # 0.61 mm measured after step 3 (1.22 mm with issue 11's step 3, which let the mesh slide)
    assert means[2] <= 0.8, means
    q3 = r.correspondence["laplacian"]
    s = q3.summary()["regions"]
    # the surface is matched: what is left is sliding along it, not distance from it
    assert s["all"]["normal_mean"] < 0.2 * s["all"]["tangential_mean"]
    assert s["landmarks"]["mean"] <= 0.3 and s["landmarks"]["n"] == 26
    assert r.distance_stats["laplacian"]["mean"] <= 0.02
    doc = json.loads((r.out_dir / "registration.json").read_text())
    for k in STEPS:
        rec = doc["steps"][k]["correspondence_mm"]
        assert set(rec["regions"]) == {"all", "interior", "near_boundary", "landmarks"}
        assert rec["regions"]["all"]["mean"] == pytest.approx(r.correspondence[k].summary()["regions"]["all"]["mean"])
        assert rec["near_boundary_mm"] == 5.0
    html = r.report_html.read_text()
    assert "known truth" in html and "tangential mean" in html
    from femtools.reporting.render import rendering_available

    if rendering_available()[0]:
        figs = {p.name for p in (r.out_dir / "qa" / "figures").iterdir()}
        assert {f"{k}_correspondence.png" for k in STEPS} <= figs


def test_without_truth_nothing_is_claimed(cases, tmp_path):
    c = cases["full"]
    r = register_stage(c.bundle, c.donor, tmp_path / "reg", RegisterOptions(render=False), **c.landmark_kwargs())
    assert r.correspondence is None
    doc = json.loads((tmp_path / "reg" / "registration.json").read_text())
    assert all("correspondence_mm" not in doc["steps"][k] for k in STEPS)
    assert "known truth" not in r.report_html.read_text()


def test_bad_truth_is_refused_before_any_output(cases, tmp_path):
    c = cases["full"]
    with pytest.raises(InputError, match="truth_vertices"):
        register_stage(c.bundle, c.donor, tmp_path / "reg", RegisterOptions(render=False),
                       truth_vertices=c.truth[:-1], **c.landmark_kwargs())
    assert not (tmp_path / "reg").exists()


def test_boundary_rejection_stops_the_slide_into_a_cropped_donor(cases, tmp_path):
    c = cases["front"]  # the donor is the front half of the face: the model covers more
    assert np.isnan(c.truth[:, 0]).sum() > 0.3 * len(c.truth)
    kept = _register(c, tmp_path / "kept")
    off = RegisterOptions(render=False, dense=DenseFitOptions(reject_boundary=False),
                          laplacian=LaplacianOptions(reject_boundary=False))
    pulled = _register(c, tmp_path / "pulled", off)
    a = kept.correspondence["laplacian"].summary()["regions"]
    b = pulled.correspondence["laplacian"].summary()["regions"]
    # 0.64 against 2.6 mm measured: without the rejection the rim drags the model onto the crop line
    assert a["all"]["mean"] <= 0.9 and b["all"]["mean"] >= 2 * a["all"]["mean"], (a["all"], b["all"])
    assert a["near_boundary"]["mean"] < 0.5 * b["near_boundary"]["mean"]


def test_landmarks_kept_through_step3_hold_the_landmark_vertices(cases, tmp_path):
    c = cases["full"]
    free = _register(c, tmp_path / "free", RegisterOptions(render=False, laplacian=LaplacianOptions(landmark_weight=0)))
    held = _register(c, tmp_path / "held")
    f = free.correspondence["laplacian"].summary()["regions"]
    h = held.correspondence["laplacian"].summary()["regions"]
    assert h["landmarks"]["mean"] < 0.5 * f["landmarks"]["mean"], (h["landmarks"], f["landmarks"])
    assert h["all"]["mean"] < f["all"]["mean"]


# --- issue 11's ICT-FaceKit cases (real face geometry; slow) ---------------------------------

@pytest.fixture(scope="module")
def ict(tmp_path_factory):
    if not ICT.is_file():
        pytest.skip(f"ICT-FaceKit light model absent: {ICT}")
    root = tmp_path_factory.mktemp("ict_truth")
    return root, ict_model(root)


def _truth_surface_distance(r, case):
    from femtools.geometry.surface import SurfaceQuery

    return SurfaceQuery(case.truth, case.faces).closest_points(r.step3.V).distance


@pytest.mark.slow
def test_ict_57k_donor_reaches_the_measured_correspondence(ict, tmp_path):
    root, model = ict
    case = ict_case(root, target_mm=2.0, model=model)  # the donor: ~55K vertices over the whole region
    assert 50_000 <= case.info["donor_vertices"] <= 60_000
    r = _register(case, tmp_path / "reg")
    s = r.correspondence["laplacian"].summary()["regions"]
    # issue 11: 1.47 / 1.22 / 3.47 mm (mean / median / p95), 1.45 mm tangential, 1.08 mm at the
    # landmarks (1.36 / 1.22 / 2.94 on this case with the options); measured now
    # 0.89 / 0.58 / 2.88, 0.88 tangential, 0.40 at the landmarks, 0.49 near the boundary. The
    # 0.5 / 1.5 mm target is not reached: the smooth scalp, neck and shoulders carry the p95.
    assert s["all"]["mean"] <= 0.95 and s["all"]["median"] <= 0.65 and s["all"]["p95"] <= 3.1, s["all"]
    assert s["all"]["tangential_mean"] <= 0.95 and s["landmarks"]["mean"] <= 0.45
    assert s["near_boundary"]["mean"] <= 0.55
    # over the kit's narrow face area (eyes, nose, mouth, cheeks) the target is met: 0.49 / 1.06 mm
    inner = r.correspondence["laplacian"].error[:ICT_NARROW_FACE]
    assert inner.mean() <= 0.52 and np.percentile(inner, 95) <= 1.15, (inner.mean(), np.percentile(inner, 95))
    assert r.distance_stats["laplacian"]["mean"] <= 0.02
    # on the true surface too (the remeshed donor chords it by a few hundredths of a mm)
    d = _truth_surface_distance(r, case)
    assert d.mean() <= 0.05 and np.median(d) <= 0.02
    means = [r.correspondence[k].summary()["regions"]["all"]["mean"] for k in STEPS]
    assert means[0] > means[1] > means[2]


@pytest.mark.slow
def test_ict_donor_cropped_to_the_face(ict, tmp_path):
    root, model = ict
    case = ict_case(root, target_mm=2.0, crop=ICT_FACE_AREA, model=model)
    r = _register(case, tmp_path / "reg")
    s = r.correspondence["laplacian"].summary()["regions"]
    # measured 0.69 / 0.54 / 1.80 mm (mean / median / p95); 1.30 / 0.61 / 5.85 without the boundary
    # rejection, 1.27 / 1.17 / 2.65 with issue 11's options, 4.87 / 2.40 / 14.4 with trimesh's nricp_amberg
    assert s["all"]["mean"] <= 0.75 and s["all"]["median"] <= 0.6 and s["all"]["p95"] <= 2.0, s["all"]
    has = np.isfinite(case.truth[:, 0])
    assert r.step3.per_vertex_distance_mm[has].mean() <= 0.02


def test_summary_is_over_the_vertices_with_a_counterpart(cases, tmp_path):
    """Issue 17 item 16: onto a donor covering less than the model, the summary printed the mean
    over all vertices (20 mm here, the uncovered half far away by design) for a 0.0006 mm median."""
    from click.testing import CliRunner

    from femtools.registration.figures import counterpart_mask, step_within_mm
    from femtools_cli.main import main

    c = cases["front"]
    out = tmp_path / "reg"
    res = CliRunner().invoke(main, ["register", str(c.bundle), str(c.donor), str(out), "--no-render",
                                    "--landmarks-model", str(c.landmarks_model),
                                    "--landmarks-donor", str(c.landmarks_donor)])
    assert res.exit_code == 0, res.output
    line = next(ln for ln in res.output.splitlines() if ln.startswith("register: laplacian: "))
    figures = dict(kv.rsplit(" ", 1) for kv in line.removeprefix("register: laplacian: ").split(", "))
    n = len(c.truth)
    d = np.load(out / "step3_distance_mm.npy")
    assert d.mean() > 5.0  # what was printed before
    mask = counterpart_mask(d, step_within_mm(d, 3.0))  # the heat maps' grey / coloured split
    assert int(figures["vertices"]) == mask.sum() and int(figures["no counterpart"]) == n - mask.sum()
    assert 0.3 * n < n - mask.sum() < 0.7 * n
    assert float(figures["mean"]) == pytest.approx(d[mask].mean(), rel=1e-3) and float(figures["mean"]) < 0.1
    assert float(figures["median"]) < 0.01
    assert "over the model vertices with a counterpart" in res.output
    doc = json.loads((out / "registration.json").read_text())["steps"]["laplacian"]
    assert doc["distance_to_donor_mm"]["mean"] == pytest.approx(d.mean())  # all vertices, as before
    assert doc["distance_to_donor_with_counterpart_mm"]["no_counterpart"] == n - mask.sum()
