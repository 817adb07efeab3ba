"""Levenberg-Marquardt core, bilinear and pose Jacobians, and the joint projection built on them."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from test_model_hosvd import small_tensor

from femtools.geometry.rotations import inverse_pose_jacobian, pose_jacobian, rotvec_matrix, skew
from femtools.model.bilinear import BuildOptions, bilinear_jacobians, build_bilinear
from femtools.model.projection import ProjectionProblem, ProjectionWarning, project
from femtools.solvers.lm import GramBlock, LMOptions, NormalEquations, ResidualBlock, levenberg_marquardt, normal_equations, prior_block
from femtools.solvers.losses import irls_weights


@pytest.fixture(scope="module")
def model():
    return build_bilinear(small_tensor(I=8, E=6, n=40, seed=3), BuildOptions(id_dims=5, exp_dims=4))


def _in_span(model, seed):
    rng = np.random.default_rng(seed)
    a = model.mu_alpha + rng.normal(size=model.id_dims) * model.sigma_alpha
    b = model.mu_beta + rng.normal(size=model.exp_dims) * model.sigma_beta
    return a, b, model.synthesize(a, b)


def _rotation(rotvec):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(rotvec).as_matrix()


# ------------------------------------------------------------------ LM core
def _exp_fit():
    """``y = 2 exp(-0.7 t) + 0.5`` sampled without noise: a nonlinear fit with a known optimum."""
    t = np.linspace(0, 4, 30)
    y = 2.0 * np.exp(-0.7 * t) + 0.5

    def res(x):
        return x[0] * np.exp(-x[1] * t) + x[2] - y

    def jac(x):
        e = np.exp(-x[1] * t)
        return np.stack([e, -x[0] * t * e, np.ones_like(t)], axis=1)

    return t, y, res, jac


def test_lm_finds_known_optimum_and_reports_history():
    _, _, res, jac = _exp_fit()
    out = levenberg_marquardt(lambda x, j: [ResidualBlock("fit", res(x), jac(x) if j else None)],
                              np.array([1.0, 0.1, 0.0]))
    assert out.converged and out.reason in ("cost_atol", "ftol", "xtol", "gtol")
    np.testing.assert_allclose(out.x, [2.0, 0.7, 0.5], atol=1e-7)
    assert out.cost_history[0] > out.cost_history[-1]
    assert np.all(np.diff(out.cost_history) < 0)  # only accepted (decreasing) steps are recorded
    assert out.block_history[-1]["fit"] == pytest.approx(out.cost)


def test_lm_iteration_cap_is_not_convergence():
    _, _, res, jac = _exp_fit()
    out = levenberg_marquardt(lambda x, j: [ResidualBlock("fit", res(x), jac(x) if j else None)],
                              np.array([1.0, 0.1, 0.0]), options=LMOptions(max_iter=1))
    assert out.iterations == 1 and not out.converged and out.reason == "max_iter"


def test_linear_solve_hook_gets_the_damped_diagonal():
    """A ``linear_solve`` doing the default's dense Cholesky of ``H + diag(damping)`` takes the
    default's steps bit for bit (the damping handed over is ``mu D``), and a solve that fails is
    retried with more damping."""
    from scipy.linalg import cho_factor, cho_solve

    _, _, res, jac = _exp_fit()

    def fun(x, j):
        return [ResidualBlock("fit", res(x), jac(x) if j else None)]

    x0 = np.array([1.0, 0.1, 0.0])
    ref = levenberg_marquardt(fun, x0)
    seen = []

    def dense(ne, d):
        seen.append(d.copy())
        if len(seen) == 1:
            raise np.linalg.LinAlgError("not positive definite")
        return -cho_solve(cho_factor(ne.H + np.diag(d), check_finite=False), ne.g, check_finite=False)

    got = levenberg_marquardt(fun, x0, linear_solve=dense)
    assert got.converged and got.iterations > ref.iterations - 2
    D0 = np.clip(np.diag(normal_equations(fun(x0, True), 3).H), 0, None)
    np.testing.assert_array_equal(seen[0], LMOptions().mu0 * D0)
    np.testing.assert_array_equal(seen[1], 2.0 * seen[0])  # after the failure: mu * nu, at the same point
    np.testing.assert_allclose(got.x, ref.x, atol=1e-12)
    plain = levenberg_marquardt(fun, x0, linear_solve=lambda ne, d: -cho_solve(
        cho_factor(ne.H + np.diag(d), check_finite=False), ne.g, check_finite=False))
    np.testing.assert_array_equal(plain.x, ref.x)
    assert plain.cost_history == ref.cost_history and plain.iterations == ref.iterations


class _Diag:
    """A structured matrix: a diagonal given by its entries."""

    def __init__(self, d):
        self.d = np.asarray(d, dtype=np.float64)

    def diagonal(self):
        return self.d

    def __matmul__(self, v):
        return self.d * v

    def all_finite(self):
        return bool(np.isfinite(self.d).all())


def test_structured_matrix_is_never_formed():
    """``fun`` returns normal equations with a structured ``H`` (here a diagonal): the solver
    damps, predicts and tests convergence through its diagonal and products alone."""
    target = np.array([3.0, -1.0, 0.5])
    w = np.array([1.0, 4.0, 0.25])

    def fun(x, j):
        r = x - target
        cost = 0.5 * float(w @ r ** 2)
        return NormalEquations(cost, w * r if j else None, _Diag(w) if j else None)

    out = levenberg_marquardt(fun, np.zeros(3), linear_solve=lambda ne, d: -ne.g / (ne.H.diagonal() + d))
    assert out.converged and isinstance(out.normal.H, _Diag)
    np.testing.assert_allclose(out.x, target, atol=1e-8)
    bad = levenberg_marquardt(lambda x, j: NormalEquations(1.0, np.ones(3), _Diag([1.0, np.nan, 1.0])),
                              np.zeros(3), linear_solve=lambda ne, d: -ne.g)
    assert bad.reason == "not_finite" and bad.iterations == 0


@pytest.mark.parametrize("loss", ["huber", "arctan"])
def test_robust_loss_matches_scipy_least_squares(loss):
    from scipy.optimize import least_squares

    t, y, res, jac = _exp_fit()
    y_out = y.copy()
    y_out[[3, 17]] += [3.0, -2.0]  # two gross outliers

    def r(x):
        return res(x) + y - y_out

    ours = levenberg_marquardt(lambda x, j: [ResidualBlock("fit", r(x), jac(x) if j else None, loss=loss,
                                                           scale=0.1)],
                               np.array([1.0, 0.1, 0.0]), options=LMOptions(ftol=1e-14, xtol=1e-14))
    ref = least_squares(r, [1.0, 0.1, 0.0], jac=jac, loss=loss, f_scale=0.1, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    np.testing.assert_allclose(ours.x, ref.x, atol=1e-6)
    np.testing.assert_allclose(ours.cost, ref.cost, rtol=1e-8)
    w = irls_weights(r(ours.x), loss, 0.1)
    assert w[3] < 0.1 and w[17] < 0.1 and np.median(w) > 0.99


def test_robust_rho_derivatives():
    from femtools.solvers.losses import robust_rho

    z = np.linspace(0.0, 30.0, 301)
    for loss in ("linear", "huber", "soft_l1", "cauchy", "arctan"):
        rho, d = robust_rho(z, loss)
        h = 1e-6
        num = (robust_rho(z + h, loss)[0] - robust_rho(np.maximum(z - h, 0.0), loss)[0]) / (z + h - np.maximum(z - h, 0.0))
        keep = np.abs(z - 1.0) > 1e-3  # huber's kink
        np.testing.assert_allclose(d[keep], num[keep], rtol=1e-5, atol=1e-9)
        assert rho[0] == 0.0 and d[0] == 1.0


def test_blocks_sum_with_columns_weights_and_gram_form():
    rng = np.random.default_rng(0)
    J, r, w = rng.normal(size=(6, 2)), rng.normal(size=6), rng.uniform(0.5, 2, size=6)
    ne = normal_equations([ResidualBlock("a", r, J, cols=slice(1, 3), weights=w),
                           GramBlock("b", 2.0, np.ones(2), np.eye(2), cols=np.array([0, 2])),
                           prior_block("p", np.array([1.0]), np.zeros(1), np.array([0.5]), 4.0, slice(0, 1))], 3)
    H = np.zeros((3, 3))
    H[1:, 1:] += J.T @ (w[:, None] * J)
    H[np.ix_([0, 2], [0, 2])] += np.eye(2)
    H[0, 0] += 16.0
    np.testing.assert_allclose(ne.H, H)
    np.testing.assert_allclose(ne.g, [1.0 + 16.0, (J.T @ (w * r))[0], (J.T @ (w * r))[1] + 1.0])
    assert ne.cost == pytest.approx(0.5 * w @ r ** 2 + 2.0 + 0.5 * 16.0)
    assert ne.block_costs["p"] == pytest.approx(8.0)


# ------------------------------------------------------------------ Jacobians
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_bilinear_jacobians_match_contraction(dtype):
    rng = np.random.default_rng(1)
    C = rng.normal(size=(4, 3, 12))
    a, b = rng.normal(size=4), rng.normal(size=3)
    S, dA, dB = bilinear_jacobians(C.astype(dtype), a, b)
    tol = 1e-12 if dtype == np.float64 else 1e-5
    np.testing.assert_allclose(S, np.einsum("ijk,i,j->k", C, a, b), atol=tol * 10)
    np.testing.assert_allclose(dA, np.einsum("ijk,j->ki", C, b), atol=tol)
    np.testing.assert_allclose(dB, np.einsum("ijk,i->kj", C, a), atol=tol)
    assert dA.shape == (12, 4) and dB.shape == (12, 3)


def test_pose_jacobians_match_finite_differences():
    rng = np.random.default_rng(2)
    R, t, v = _rotation(rng.normal(size=3)), rng.normal(size=3) * 10, rng.normal(size=(5, 3)) * 50
    J, Ji = pose_jacobian(R, v), inverse_pose_jacobian(R, t, v)
    h = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        Rp, Rm = rotvec_matrix(d[:3]) @ R, rotvec_matrix(-d[:3]) @ R
        fd = ((v @ Rp.T + t + d[3:]) - (v @ Rm.T + t - d[3:])) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], fd, atol=1e-6)
        fdi = (((v - t - d[3:]) @ Rp) - ((v - t + d[3:]) @ Rm)) / (2 * h)
        np.testing.assert_allclose(Ji[:, :, k], fdi, atol=1e-6)
    np.testing.assert_allclose(skew(v[0]) @ v[1], np.cross(v[0], v[1]))


@pytest.mark.parametrize("rigid,fixed", [(False, False), (True, False), (True, True)])
def test_projection_jacobian_matches_finite_differences(model, rigid, fixed):
    core64 = model.core_rows(np.arange(model.n_vertices))  # float64 rows: a clean FD reference
    rng = np.random.default_rng(3)
    V = model.synthesize(model.U_id[2], model.U_exp[1]) + rng.normal(scale=1.0, size=(model.n_vertices, 3))
    P = ProjectionProblem(model, V, lambda_id=0.3, lambda_exp=0.2, rigid=rigid,
                          beta=model.U_exp[1] if fixed else None, vertices=np.arange(model.n_vertices))
    assert P.core.dtype == np.float64 and np.allclose(P.core, core64)
    x = P.pack(model.U_id[1], model.U_exp[2], _rotation([0.1, -0.2, 0.3]), np.array([1.0, 2.0, 3.0]))
    J = P.jacobian(x)
    h = 1e-6
    fd = np.stack([(P.residual(P.retract(x, h * e)) - P.residual(P.retract(x, -h * e))) / (2 * h)
                   for e in np.eye(P.n_params)], axis=1)
    np.testing.assert_allclose(J, fd, atol=1e-5 * np.abs(J).max())
    # the Gram form handed to the solver is J^T J and J^T r of the same residuals
    ne = P(x)
    r = P.residual(x)
    np.testing.assert_allclose(ne.H, J.T @ J, rtol=1e-9, atol=1e-9 * np.abs(J.T @ J).max())
    np.testing.assert_allclose(ne.g, J.T @ r, rtol=1e-9, atol=1e-9 * np.abs(J.T @ r).max())
    assert ne.cost == pytest.approx(0.5 * r @ r)


# ------------------------------------------------------------------ projection
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_in_span_face_recovered_within_ten_iterations(model, seed):
    a, b, V = _in_span(model, seed)
    r = project(model, V)
    assert r.converged and r.iterations <= 10
    assert r.rms_mm < 1e-3
    np.testing.assert_allclose(np.outer(r.alpha, r.beta), np.outer(a, b), rtol=1e-3, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(r.beta), np.linalg.norm(model.mu_beta))  # the gauge
    assert r.residual_history[0] > r.residual_history[-1] and r.seconds > 0


def test_scipy_least_squares_agrees_on_the_optimum(model):
    from scipy.optimize import least_squares

    rng = np.random.default_rng(4)
    _, _, V = _in_span(model, 5)
    V = V + rng.normal(scale=0.5, size=V.shape)  # off the span: a non-zero residual optimum
    rows = np.arange(model.n_vertices)  # float64 core rows: both solvers in exact arithmetic
    ours = project(model, V, lambda_id=0.1, lambda_exp=0.1, tol=1e-14, vertices=rows)
    P = ProjectionProblem(model, V, lambda_id=0.1, lambda_exp=0.1, vertices=rows)
    ref = least_squares(P.residual, P.pack(model.mu_alpha, model.mu_beta), jac=P.jacobian, method="lm",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    x = P.pack(ours.alpha, ours.beta)
    assert 0.5 * np.sum(P.residual(x) ** 2) == pytest.approx(ref.cost, rel=1e-7)
    np.testing.assert_allclose(ours.alpha, ref.x[P.sl_a], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(ours.beta, ref.x[P.sl_b], rtol=1e-4, atol=1e-6)


def test_rigid_recovers_rotation_and_translation(model):
    a, b, S = _in_span(model, 6)
    R = _rotation([0.2, -0.35, 0.15])  # ~24 degrees
    t = np.array([30.0, -12.0, 45.0])
    r = project(model, S @ R.T + t, rigid=True)
    assert r.converged and r.rms_mm < 1e-3
    np.testing.assert_allclose(r.R, R, atol=1e-6)
    np.testing.assert_allclose(r.t, t, atol=1e-4)
    np.testing.assert_allclose(np.outer(r.alpha, r.beta), np.outer(a, b), rtol=1e-3, atol=1e-6)
    # without rigid=True the same input is not fitted: the target must be aligned
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ProjectionWarning)
        assert project(model, S @ R.T + t).rms_mm > 1.0


def test_non_convergence_warns(model):
    _, _, V = _in_span(model, 7)
    with pytest.warns(ProjectionWarning, match="not converged"):
        r = project(model, V @ _rotation([0.0, 0.4, 0.0]).T, max_iter=1)
    assert not r.converged and r.reason == "max_iter" and r.iterations == 1


def test_priors_pull_towards_the_mean(model):
    rng = np.random.default_rng(8)
    _, _, V = _in_span(model, 8)
    V = V + rng.normal(scale=2.0, size=V.shape)
    free = project(model, V, lambda_id=1e-6, lambda_exp=1e-6)
    mid = project(model, V, lambda_id=10.0, lambda_exp=10.0)
    strong = project(model, V, lambda_id=1e9, lambda_exp=1e9)
    d = [np.abs(r.alpha - model.mu_alpha).sum() + np.abs(r.beta - model.mu_beta).sum() for r in (free, mid, strong)]
    assert d[0] > d[1] > d[2] and d[2] < 1e-4
    assert free.rms_mm <= mid.rms_mm <= strong.rms_mm


def test_cached_start_matches_an_explicit_start(model):
    _, _, V = _in_span(model, 9)
    cached = project(model, V)  # start pieces from the per-model cache
    explicit = project(model, V, alpha0=model.mu_alpha.copy(), beta0=model.mu_beta.copy())
    assert cached.iterations == explicit.iterations
    np.testing.assert_allclose(cached.alpha, explicit.alpha, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(cached.beta, explicit.beta, rtol=1e-6, atol=1e-9)


def test_large_vertex_subset_stays_float32():
    m = build_bilinear(small_tensor(I=6, E=5, n=1300, seed=4), BuildOptions(id_dims=4, exp_dims=3))
    a, b, V = _in_span(m, 10)
    rows = np.arange(100, 1300)
    P = ProjectionProblem(m, V[rows], vertices=rows)
    assert P.core.dtype == np.float32  # not widened
    r = project(m, V[rows], vertices=rows)
    assert r.converged and r.rms_mm < 1e-3 and r.per_vertex_error.shape == (len(rows),)
    np.testing.assert_allclose(np.outer(r.alpha, r.beta), np.outer(a, b), rtol=1e-3, atol=1e-6)
