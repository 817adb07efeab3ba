"""``femtools build`` on real-data inputs whose donor has open eyes and mouth (issue 11): every stage runs
to the end, pyramid and report included, and the uv stage lays the donor out with its holes.

The synthetic case (default suite) cuts elliptic holes into the small preset's disc donor at its eye
and mouth landmarks; the ICT case (slow; needs ``shared/data/ict_facekit``) uses an ICT person, whose
mesh has open eyes and mouth of its own, as the donor of a model built from ICT identities.
"""

import json

import numpy as np
import pytest

from femtools.pipeline import PipelineOptions, run_pipeline
from tests.conftest import ICT_NPZ
from tests.test_uv_stage import cut_donor

#: stages a real-data build runs without a semantics file, in order
REAL_STAGES = {"build-model", "register", "transfer", "sample", "uv", "decimate"}


def open_eyes_and_mouth(donor, landmarks):
    """Cut elliptic holes at the eyes and the mouth of ``donor`` (a DonorModel) from its landmarks.

    Each ellipse, in the frontal (x, y) plane, spans most of the way between the corner landmarks
    and at least 4 mm up and down; faces whose centroid lies inside are removed, then the vertices no
    face uses (so every donor vertex keeps a UV-able face). Landmarks on removed vertices move to the
    nearest kept vertex: the inner-lip points land on the mouth's rim, where a real donor has them.

    Returns ``(DonorModel, Landmarks)``.
    """
    import dataclasses

    V = donor.shape_mean
    P = {name: V[v] for name, v in zip(landmarks.names, landmarks.vertices)}
    holes = []
    for side in ("right_eye", "left_eye", "mouth"):
        if side == "mouth":
            a, b, up, down, width = P["mouth_right_corner"], P["mouth_left_corner"], "upper_lip_inner", "lower_lip_inner", 0.8
        else:
            a, b, up, down, width = P[f"{side}_outer"], P[f"{side}_inner"], f"{side}_upper", f"{side}_lower", 0.85
        centre = (a + b) / 2
        holes.append((centre, width * np.linalg.norm(a[:2] - b[:2]) / 2, max(abs(P[up][1] - P[down][1]) / 2, 4.0)))
    c = V[donor.F].mean(1)
    drop = np.zeros(len(donor.F), bool)
    for centre, ax, ay in holes:
        # the front only: the ellipse's cylinder must not reach the back of the head
        drop |= (((c[:, 0] - centre[0]) / ax) ** 2 + ((c[:, 1] - centre[1]) / ay) ** 2 < 1) & (c[:, 2] > centre[2] - 25)
    cut, old_to_new = cut_donor(donor, np.flatnonzero(drop))
    kept = np.flatnonzero(old_to_new >= 0)
    vertices = [old_to_new[v] if old_to_new[v] >= 0 else old_to_new[kept[np.argmin(((V[kept] - V[v]) ** 2).sum(1))]]
                for v in landmarks.vertices]
    lm = dataclasses.replace(landmarks, vertices=np.asarray(vertices), positions=cut.shape_mean[vertices],
                             mesh="donor with open eyes and mouth", n_vertices=cut.n_vertices)
    return cut, lm


@pytest.fixture(scope="module")
def open_donor_build(small_synth, tmp_path_factory):
    from femtools.datasets.bfm import read_donor
    from femtools.datasets.bfm2009 import write_bfm2009
    from femtools.landmarks import read_landmarks, write_landmarks
    from femtools.synth.artifacts import read_synth

    s = read_synth(small_synth)
    donor, lm = open_eyes_and_mouth(read_donor(s.donor), read_landmarks(s.landmarks_donor))
    d = tmp_path_factory.mktemp("open_donor")
    write_bfm2009(d / "open_donor.mat", donor)
    write_landmarks(d / "open_donor_landmarks.json", lm)
    opts = PipelineOptions(facewarehouse=str(s.facewarehouse), donor=str(d / "open_donor.mat"),
                           landmarks_model=str(s.landmarks_model), landmarks_donor=str(d / "open_donor_landmarks.json"))
    # the small preset's 3K-vertex model: the paper's 8K level does not fit; small textures keep the data small
    r = run_pipeline(d / "fem", opts, overrides=["decimate.levels=2000,1000,500", "uv.texture_size=256"])
    return d, donor, r


def test_the_cut_donor_has_open_eyes_and_mouth(open_donor_build):
    from femtools.geometry.topology import mesh_stats
    from femtools.landmarks import read_landmarks

    d, donor, _ = open_donor_build
    s = mesh_stats(donor.shape_mean, donor.F)
    assert s.n_boundary_loops == 4 and s.n_unreferenced_vertices == 0 and s.is_clean
    assert all(20 < p < 150 for p in s.boundary_loop_perimeters_mm[1:])  # eye and mouth sized
    lm = read_landmarks(d / "open_donor_landmarks.json")
    rims = set(np.concatenate(s.boundary_loops[1:]).tolist())
    assert lm.vertices[list(lm.names).index("upper_lip_inner")] in rims  # moved onto the mouth's rim


def test_build_runs_to_the_end_with_pyramid_and_report(open_donor_build):
    from femtools.pyramid.artifacts import read_pyramid

    d, donor, r = open_donor_build
    out = d / "fem"
    assert {s.name for s in r.stages} == REAL_STAGES and all(s.status == "ran" for s in r.stages)
    state = json.loads((out / "pipeline.json").read_text())["stages"]
    assert all(state[n]["status"] == "ran" for n in REAL_STAGES)
    assert r.report_html.is_file() and "../uv/qa/index.html" in r.report_html.read_text()
    pyr = read_pyramid(out / "pyramid")
    assert sorted(pyr.levels) == [500, 1000, 2000]
    for level in pyr.levels.values():
        m = level.model()
        uv = level.model_uv()
        assert uv.shape == (m.n_vertices, 2) and np.isfinite(uv).all() and (0 <= uv).all() and (uv <= 1).all()


def test_uv_stage_laid_the_holes_out(open_donor_build):
    from PIL import Image

    d, donor, r = open_donor_build
    uv_dir = d / "fem" / "uv"
    meta = json.loads((uv_dir / "uv.json").read_text())
    lay = meta["layout"]
    assert lay["method"] == "lscm" and lay["bijective"] and lay["n_holes"] == 3 and not lay["fallback_reason"]
    assert lay["distortion"]["conformal"]["median"] < 1.05
    assert np.load(uv_dir / "donor_uv.npy").shape == (donor.n_vertices, 2)
    mask = np.asarray(Image.open(uv_dir / "texture_mask.png"))[..., 0]
    hp = meta["texture"]["hole_pixels"]
    assert hp["total"] > 0 and hp["empty"] + hp["margin"] == hp["total"] and (mask == 0).sum() >= hp["empty"]
    assert meta["roundtrip"]["p99"] < 0.02
    assert {"n_on_hole_rim", "n_over_hole", "n_flipped_over_hole"} <= set(meta["model"])
    html = (uv_dir / "qa" / "index.html").read_text()
    assert "dilation margin" in html and "Donor holes" in html and (uv_dir / "qa" / "figures" / "uv_layout.png").is_file()


def _ict_donor(npz, lim: int = 9409, seed: int = 7):
    """An ICT person (all identity modes drawn) on the kit's face area, with its open eyes and mouth, as a
    BFM-like donor: smooth synthetic albedo and components (ICT has no albedo model)."""
    from femtools.datasets.bfm import DonorModel
    from femtools.datasets.ict import load_ict

    ict = load_ict(npz)
    q = ict.quads[(ict.quads < lim).all(1)]
    F = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    rng = np.random.default_rng(seed)
    V = (ict.neutral + np.tensordot(rng.standard_normal(len(ict.identity_modes)),
                                    ict.identity_modes.astype(np.float64), 1))[:lim]
    n = len(V)

    def fields(k, s):
        r = np.random.default_rng(s)
        waves, phase = r.uniform(-1, 1, (k, 3)) / 40.0, r.uniform(0, 6, k)
        return np.sin(V @ waves.T + phase)

    tex = np.linalg.qr(np.repeat(fields(4, 1), 3, axis=0) * np.tile([1.0, 0.8, 0.6], n)[:, None])[0]
    shape = np.linalg.qr(ict.identity_modes[:3, :lim].reshape(3, -1).T.astype(np.float64))[0]
    albedo = np.clip([0.75, 0.55, 0.45] + 0.1 * fields(3, 2), 0, 1)
    donor = DonorModel(shape_mean=V, shape_basis=shape, shape_std=np.array([5.0, 3.0, 2.0]), tex_mean=albedo,
                       tex_basis=tex, tex_std=np.array([0.05, 0.04, 0.03, 0.02]), F=F)
    return donor, ict.landmarks68


@pytest.mark.slow
def test_build_on_ict_geometry_with_an_open_donor(tmp_path):
    if not ICT_NPZ.is_file():
        pytest.skip(f"ICT-FaceKit light model absent: {ICT_NPZ}")
    from femtools.datasets.bfm2009 import write_bfm2009
    from femtools.datasets.ict import write_ict_as_facewarehouse
    from femtools.geometry.topology import mesh_stats
    from femtools.landmarks import Landmarks, write_landmarks

    ex = write_ict_as_facewarehouse(ICT_NPZ, tmp_path / "fw", n_identities=12, n_expressions=3, objs="neutral")
    donor, lm68 = _ict_donor(ICT_NPZ)
    assert mesh_stats(donor.shape_mean, donor.F).n_boundary_loops == 4  # outer rim, mouth, two eyes
    write_bfm2009(tmp_path / "donor.mat", donor)
    names = tuple(f"ibug{i + 1:02d}" for i in range(68))
    for file, n in (("lm_model.json", ex.n_vertices), ("lm_donor.json", donor.n_vertices)):
        write_landmarks(tmp_path / file, Landmarks(names=names, groups=("",) * 68, vertices=lm68, n_vertices=n))
    opts = PipelineOptions(facewarehouse=str(tmp_path / "fw"), donor=str(tmp_path / "donor.mat"),
                           landmarks_model=str(tmp_path / "lm_model.json"), landmarks_donor=str(tmp_path / "lm_donor.json"))
    r = run_pipeline(tmp_path / "fem", opts, overrides=["uv.texture_size=256"])
    assert {s.name for s in r.stages} == REAL_STAGES and all(s.status == "ran" for s in r.stages)
    assert r.report_html.is_file()
    meta = json.loads((tmp_path / "fem" / "uv" / "uv.json").read_text())
    lay = meta["layout"]
    # LSCM folds triangles over at the ICT mouth corners: the Tutte + SLIM repair makes it one-to-one
    assert lay["bijective"] and lay["n_holes"] == 3 and lay["method"] == "lscm"
    assert lay["distortion"]["conformal"]["median"] < 1.1
    assert meta["roundtrip"]["p99"] < 0.02
    assert all((tmp_path / "fem" / "pyramid" / f"level_{k}" / "model_uv.npy").is_file() for k in (8000, 4000, 2000))
