"""Priors, synthesis, linear bases and projection of the bilinear model."""

from __future__ import annotations

import numpy as np
import pytest
from test_model_hosvd import small_tensor

from femtools.errors import InputError
from femtools.model.bilinear import BilinearModel, BuildOptions, build_bilinear
from femtools.model.projection import project


@pytest.fixture(scope="module")
def model():
    return build_bilinear(small_tensor(I=8, E=6, n=25), BuildOptions(id_dims=5, exp_dims=4))


def test_priors_shapes_and_unit_column_identity(model):
    I, E = model.n_identities, model.n_expressions
    assert model.mu_alpha.shape == model.sigma_alpha.shape == (5,)
    assert model.mu_beta.shape == model.sigma_beta.shape == (4,)
    assert np.all(model.sigma_alpha > 0) and np.all(model.sigma_beta > 0)
    # each column of U is a unit vector: mean^2 + population variance = 1 / I
    np.testing.assert_allclose(model.mu_alpha**2 + model.sigma_alpha**2 * (I - 1) / I, 1 / I, rtol=1e-10)
    np.testing.assert_allclose(model.mu_beta**2 + model.sigma_beta**2 * (E - 1) / E, 1 / E, rtol=1e-10)
    # without mean subtraction the first mode is the average face: its weights share one sign
    assert np.all(model.U_id[:, 0] > 0) and model.mu_alpha[0] > 2 * model.sigma_alpha[0]


def test_arrays_are_read_only_and_shapes(model):
    assert (model.n_vertices, model.id_dims, model.exp_dims) == (25, 5, 4)
    with pytest.raises(ValueError):
        model.core[0, 0, 0] = 1.0


def test_synthesis_of_training_pair_matches_core_contraction(model):
    S = model.synthesize(model.U_id[2], model.U_exp[3])
    ref = np.einsum("abj,a,b->j", model.core.astype(np.float64), model.U_id[2], model.U_exp[3]).reshape(-1, 3)
    np.testing.assert_allclose(S, ref, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(model.synthesize_training(2, 3), S)
    assert S.dtype == np.float64 and S.shape == (25, 3)


def test_batched_synthesis_and_vertex_subsets(model):
    rng = np.random.default_rng(4)
    A = rng.normal(size=(3, 5))
    B = rng.normal(size=(3, 4))
    S = model.synthesize(A, B)
    assert S.shape == (3, 25, 3)
    # a batch is one GEMM, a face alone a GEMV, a subset gathered rows: the same products summed in
    # other orders, equal within the float32 bound for any kernel (tests/tolerances.py)
    from tolerances import synthesis_atol

    for k in range(3):
        np.testing.assert_allclose(S[k], model.synthesize(A[k], B[k]), rtol=0, atol=synthesis_atol(model, A[k], B[k]))
    idx = np.array([3, 0, 17])
    np.testing.assert_allclose(model.synthesize(A[0], B[0], vertices=idx), S[0][idx], rtol=0,
                               atol=synthesis_atol(model, A[0], B[0]))
    assert model.synthesize(A, B[0]).shape == (3, 25, 3)  # one expression broadcast over a batch


def test_linear_bases_reproduce_synthesis(model):
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=5), rng.normal(size=4)
    S = model.synthesize(a, b).ravel()
    np.testing.assert_allclose(model.identity_basis(b) @ a, S, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(model.expression_basis(a) @ b, S, rtol=1e-5, atol=1e-4)
    idx = np.array([4, 9])
    rows = (3 * idx[:, None] + np.arange(3)).ravel()
    # the full core is contracted in float32 (never widened), subsets in float64
    np.testing.assert_allclose(model.identity_basis(b, vertices=idx), model.identity_basis(b)[rows], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(model.expression_basis(a, vertices=idx), model.expression_basis(a)[rows], rtol=1e-5, atol=1e-5)
    with pytest.raises(InputError, match="vertices"):
        model.identity_basis(b, vertices=[25])


def test_projection_recovers_known_parameters(model):
    rng = np.random.default_rng(6)
    a = model.mu_alpha + rng.normal(size=5) * model.sigma_alpha
    b = model.mu_beta + rng.normal(size=4) * model.sigma_beta
    V = model.synthesize(a, b)
    r = project(model, V, max_iter=200, tol=1e-14)
    assert r.rms_mm < 1e-3 and r.per_vertex_error.shape == (25,)
    # the bilinear pair is defined up to (s a, b / s): compare the outer product
    np.testing.assert_allclose(np.outer(r.alpha, r.beta), np.outer(a, b), rtol=1e-3, atol=1e-5)
    assert np.all(np.diff(r.objective_history) <= 1e-9 * r.objective_history[0])
    # with beta fixed, alpha is unique and found in one step
    rf = project(model, V, beta=b)
    np.testing.assert_allclose(rf.alpha, a, rtol=1e-4, atol=1e-6)
    assert rf.iterations == 1 and rf.converged


def test_projection_prior_pulls_towards_mean(model):
    rng = np.random.default_rng(7)
    V = model.synthesize(model.U_id[1], model.U_exp[2]) + rng.normal(scale=2.0, size=(25, 3))
    free = project(model, V, beta=model.U_exp[2])
    strong = project(model, V, beta=model.U_exp[2], lambda_id=1e9)
    np.testing.assert_allclose(strong.alpha, model.mu_alpha, atol=1e-4)
    assert strong.rms_mm >= free.rms_mm
    d_free = np.abs(free.alpha - model.mu_alpha).sum()
    mid = project(model, V, beta=model.U_exp[2], lambda_id=10.0)
    assert np.abs(mid.alpha - model.mu_alpha).sum() < d_free


def test_projection_on_landmark_subset(model):
    a, b = model.U_id[4], model.U_exp[1]
    idx = np.arange(0, 25, 2)
    r = project(model, model.synthesize(a, b)[idx], beta=b, vertices=idx)
    np.testing.assert_allclose(r.alpha, a, rtol=1e-4, atol=1e-6)
    assert r.per_vertex_error.shape == (len(idx),)


def test_projection_bad_input(model):
    with pytest.raises(InputError, match="target"):
        project(model, np.zeros((24, 3)))
    V = np.zeros((25, 3))
    V[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        project(model, V)


def test_model_validates_shapes(model):
    with pytest.raises(InputError, match="mu_alpha"):
        BilinearModel(core=model.core, U_id=model.U_id, U_exp=model.U_exp, sv_id=model.sv_id,
                      sv_exp=model.sv_exp, mu_alpha=model.mu_alpha[:3], sigma_alpha=model.sigma_alpha,
                      mu_beta=model.mu_beta, sigma_beta=model.sigma_beta, faces=np.zeros((0, 3), np.int64))
    with pytest.raises(InputError, match="faces"):
        BilinearModel(core=model.core, U_id=model.U_id, U_exp=model.U_exp, sv_id=model.sv_id,
                      sv_exp=model.sv_exp, mu_alpha=model.mu_alpha, sigma_alpha=model.sigma_alpha,
                      mu_beta=model.mu_beta, sigma_beta=model.sigma_beta, faces=np.array([[0, 1, 25]]))
