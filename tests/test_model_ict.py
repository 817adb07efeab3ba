"""The bilinear model on real face geometry (ICT-FaceKit light, 30 identities x 12 expressions)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ICT_NPZ

pytestmark = pytest.mark.real_data


@pytest.fixture(scope="module")
def ict_build(tmp_path_factory):
    if not ICT_NPZ.is_file():
        pytest.skip(f"ICT-FaceKit npz absent: {ICT_NPZ}")
    from femtools.datasets.facewarehouse import read_facewarehouse
    from femtools.datasets.ict import write_ict_as_facewarehouse
    from femtools.model.stage import BuildModelOptions, build_model_stage

    tmp = tmp_path_factory.mktemp("ict")
    write_ict_as_facewarehouse(ICT_NPZ, tmp / "fw", n_identities=30, n_expressions=12, objs="neutral")
    opts = BuildModelOptions(id_dims=30, exp_dims=12, qa_id_dims=(2, 5, 10, 20), qa_exp_dims=(2, 4, 8),
                             qa_vertices=1500)
    result = build_model_stage(tmp / "fw", tmp / "model", opts)
    T = read_facewarehouse(tmp / "fw").tensor
    return result, T


def test_full_rank_reproduces_ict_faces(ict_build):
    from femtools.model.bundle import load_bundle

    r, T = ict_build
    assert (r.id_dims, r.exp_dims, r.n_vertices) == (30, 12, 11248)
    assert r.recon_max_mm < 1e-3  # float32 core: ~1e-5 mm round-off on a 340 mm head
    m = load_bundle(r.out_dir, mmap=True)
    for i, e in [(0, 0), (7, 3), (29, 11)]:
        np.testing.assert_allclose(m.synthesize_training(i, e), T[i, e], atol=1e-3)


def test_error_falls_monotonically_with_dims(ict_build):
    r, _ = ict_build
    qa = json.loads((r.out_dir / "qa" / "recon_qa.json").read_text())
    g = qa["grid"]
    mean = np.array([c["mean_mm"] for c in g["cells"]]).reshape(len(g["id_grid"]), len(g["exp_grid"]))
    assert np.all(np.diff(mean, axis=0) <= 1e-6) and np.all(np.diff(mean, axis=1) <= 1e-6)
    assert mean[0, 0] > 1.0 and mean[-1, -1] < 1e-3
    assert "sample of 1500" in g["vertex_set"]


def test_priors_sane_and_first_mode_is_the_average_face(ict_build):
    from femtools.model.bundle import load_bundle

    r, T = ict_build
    m = load_bundle(r.out_dir)
    I = m.n_identities
    assert np.all(m.sigma_alpha > 0) and np.all(m.sigma_beta > 0)
    assert np.all(np.abs(m.mu_alpha) <= 1 / np.sqrt(I) + 1e-12)
    assert m.mu_alpha[0] == pytest.approx(1 / np.sqrt(I), rel=0.05)  # near-constant first column
    # the mean parameters synthesise a face close to the average training face
    avg = T.astype(np.float64).mean(axis=(0, 1))
    S = m.synthesize(m.mu_alpha, m.mu_beta)
    # by bilinearity S(mean rows) is the mean of the training reconstructions: exact at full rank
    assert np.abs(S - avg).max() < 1e-3
    assert m.sv_id[0] > 10 * m.sv_id[1] and m.sv_exp[0] > 10 * m.sv_exp[1]
