"""The block-arrow matrix of the keyframe identity fit: the Schur complement on the shared block
gives the dense solution, with and without damping; its products, diagonal and damping agree
with the dense matrix; a singular block is an error; and the one LM driven through
``linear_solve`` on it takes the steps of its dense path."""

import numpy as np
import pytest

from femtools.solvers.lm import LMOptions, NormalEquations, levenberg_marquardt
from femtools.tracking.schur import BlockArrow, dense_block_arrow, schur_linear_solve, solve_block_arrow


def _system(rng, sizes=(31, 31, 31, 31, 31), s=50):
    """A random block-arrow matrix that is a Gauss-Newton matrix J^T J (positive definite), its
    dense form and a gradient."""
    n = sum(sizes) + s
    rows = []
    o = 0
    for p in sizes:  # each keyframe's residuals touch its own block and the shared one
        J = np.zeros((3 * p + 20, n))
        J[:, o:o + p] = rng.normal(size=(3 * p + 20, p))
        J[:, n - s:] = rng.normal(size=(3 * p + 20, s)) * 0.5
        rows.append(J)
        o += p
    rows.append(np.hstack([np.zeros((s, n - s)), np.diag(rng.uniform(0.5, 2.0, s))]))  # the shared prior
    J = np.vstack(rows)
    A = J.T @ J
    H, B = [], []
    o = 0
    for p in sizes:
        H.append(A[o:o + p, o:o + p])
        B.append(A[o:o + p, n - s:])
        o += p
    return BlockArrow(tuple(H), tuple(B), A[n - s:, n - s:]), A, rng.normal(size=n)


@pytest.mark.parametrize("mu", [0.0, 1e-3, 10.0])
def test_schur_solve_matches_the_dense_solve(mu):
    rng = np.random.default_rng(7)
    system, A, g = _system(rng)
    d = mu * np.clip(system.diagonal(), 0, None)
    dx = schur_linear_solve(NormalEquations(0.0, g, system), d)
    ref = np.linalg.solve(A + np.diag(d), -g)
    np.testing.assert_allclose(dx, ref, rtol=1e-9, atol=1e-10 * np.abs(ref).max())
    np.testing.assert_allclose(dense_block_arrow(system.add_diagonal(d)), A + np.diag(d))
    if not mu:
        np.testing.assert_allclose(A @ dx, -g, atol=1e-8 * np.abs(g).max())


def test_products_diagonal_and_finiteness_are_the_dense_matrix():
    rng = np.random.default_rng(5)
    system, A, g = _system(rng, sizes=(6, 31, 12), s=9)
    np.testing.assert_array_equal(dense_block_arrow(system), A)
    np.testing.assert_array_equal(system.diagonal(), np.diag(A))
    np.testing.assert_allclose(system @ g, A @ g, rtol=1e-12, atol=1e-12 * np.abs(A @ g).max())
    assert system.sizes == (6, 31, 12, 9) and system.all_finite()
    parts = system.split(g)
    assert [len(v) for v in parts] == [6, 31, 12, 9] and parts[1][0] == g[6]
    bad = BlockArrow(system.H, (system.B[0], system.B[1] * np.nan, system.B[2]), system.Hs)
    assert not bad.all_finite()


def test_unequal_blocks_and_one_keyframe():
    rng = np.random.default_rng(3)
    for sizes in ((6, 31, 12), (31,)):
        system, A, g = _system(rng, sizes=sizes, s=9)
        dx = solve_block_arrow(system, g)
        assert dx.shape == (sum(sizes) + 9,)
        np.testing.assert_allclose(dx, np.linalg.solve(A, -g), rtol=1e-8, atol=1e-10)


def test_singular_block_raises():
    rng = np.random.default_rng(2)
    system, _, g = _system(rng, sizes=(4, 5), s=3)
    bad = BlockArrow((np.zeros((4, 4)), system.H[1]), system.B, system.Hs)
    with pytest.raises(np.linalg.LinAlgError):
        solve_block_arrow(bad, g)


def test_lm_on_the_block_arrow_takes_the_dense_steps():
    """A least-squares problem with block-arrow structure (two 'keyframes' with their own
    nonlinear unknowns and a shared one), solved by the one LM through the Schur ``linear_solve``
    and through its dense default: the same steps, the same optimum, the same histories."""
    rng = np.random.default_rng(11)
    t = np.linspace(0.0, 3.0, 25)
    shared = 0.4
    truth = [(2.0, 0.7), (1.2, 1.5)]
    ys = [a * np.exp(-b * t) + shared + 0.01 * rng.normal(size=t.size) for a, b in truth]

    def parts(x):
        out = []
        for i, y in enumerate(ys):
            a, b = x[2 * i:2 * i + 2]
            e = np.exp(-b * t)
            out.append((a * e + x[4] - y, np.stack([e, -a * t * e, np.ones_like(t)], axis=1)))
        return out

    def dense(x, jac):
        r = np.concatenate([p[0] for p in parts(x)])
        cost = 0.5 * float(r @ r)
        if not jac:
            return NormalEquations(cost, None, None)
        J = np.zeros((r.size, 5))
        for i, (_, Ji) in enumerate(parts(x)):
            J[i * t.size:(i + 1) * t.size, 2 * i:2 * i + 2] = Ji[:, :2]
            J[i * t.size:(i + 1) * t.size, 4] = Ji[:, 2]
        return NormalEquations(cost, J.T @ r, J.T @ J)

    def arrow(x, jac):
        ne = dense(x, jac)
        if not jac:
            return ne
        Hd = ne.H
        A = BlockArrow((Hd[:2, :2], Hd[2:4, 2:4]), (Hd[:2, 4:], Hd[2:4, 4:]), Hd[4:, 4:])
        return NormalEquations(ne.cost, ne.g, A)

    x0 = np.array([1.0, 0.3, 1.0, 0.5, 0.0])
    o = LMOptions(ftol=1e-14, xtol=1e-14, gtol=1e-14)
    ref = levenberg_marquardt(dense, x0, options=o)
    got = levenberg_marquardt(arrow, x0, options=o, linear_solve=schur_linear_solve)
    assert got.converged and got.reason == ref.reason
    assert (got.iterations, got.accepted) == (ref.iterations, ref.accepted)
    np.testing.assert_allclose(got.x, ref.x, rtol=1e-10)
    np.testing.assert_allclose(got.cost_history, ref.cost_history, rtol=1e-10)
    np.testing.assert_allclose(got.x[[0, 1, 2, 3]], [2.0, 0.7, 1.2, 1.5], atol=0.1)
    assert isinstance(got.normal.H, BlockArrow)
