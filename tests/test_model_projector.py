"""Projector: the core reduced once to its span gives project's fits, faster, for many meshes."""

import warnings

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.model.bilinear import BuildOptions, build_bilinear
from femtools.model.projection import ProjectionWarning, project
from femtools.model.projector import Projector
from tests.test_model_hosvd import small_tensor


@pytest.fixture(scope="module")
def model():
    return build_bilinear(small_tensor(I=8, E=6, n=120, seed=5), BuildOptions(id_dims=5, exp_dims=4))


def _face(model, seed):
    rng = np.random.default_rng(seed)
    a = model.mu_alpha + rng.normal(size=model.id_dims) * model.sigma_alpha
    b = model.mu_beta + rng.normal(size=model.exp_dims) * model.sigma_beta
    return model.synthesize(a, b)


def test_in_span_faces_are_recovered_as_project_recovers_them(model):
    P = Projector(model)
    assert 0 < P.rank <= model.id_dims * model.exp_dims
    for seed in range(4):
        V = _face(model, seed)
        r = P.project(V)
        assert r.converged and r.iterations <= 10 and r.rms_mm < 1e-3
        ref = project(model, V)
        np.testing.assert_allclose(model.synthesize(r.alpha, r.beta), model.synthesize(ref.alpha, ref.beta),
                                   atol=1e-3)


def test_off_span_mesh_gives_the_same_optimum_and_full_objective(model):
    rng = np.random.default_rng(9)
    V = _face(model, 11) + rng.normal(scale=0.5, size=(model.n_vertices, 3))
    r, ref = Projector(model).project(V), project(model, V)
    assert r.rms_mm == pytest.approx(ref.rms_mm, rel=1e-3)  # measured on the full model
    assert r.objective_history[-1] == pytest.approx(ref.objective_history[-1], rel=1e-3)  # constant part added
    assert r.residual_history[-1] == pytest.approx(r.rms_mm, rel=1e-3)
    # priors reach it too
    rp, refp = Projector(model).project(V, lambda_id=1.0, lambda_exp=1.0), project(model, V, lambda_id=1.0,
                                                                                   lambda_exp=1.0)
    np.testing.assert_allclose(rp.alpha, refp.alpha, atol=1e-4)


def test_bad_input_and_non_convergence_warn(model):
    P = Projector(model)
    with pytest.raises(InputError, match=r"expected \(120, 3\)"):
        P.project(np.zeros((5, 3)))
    with pytest.raises(InputError, match="NaN"):
        P.project(np.full((120, 3), np.nan))
    V = _face(model, 3) * 3.0 + 40.0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = P.project(V, max_iter=1)
    assert not r.converged and any(issubclass(w.category, ProjectionWarning) for w in caught)
