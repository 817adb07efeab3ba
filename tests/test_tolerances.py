"""The float32 synthesis tolerance of ``tests/tolerances.py`` covers the summation orders another
CPU's BLAS kernel may use, and a fixed 1e-4 mm (what the level, subset and batch tests had) does not."""

from __future__ import annotations

import numpy as np
import pytest
from tolerances import synthesis_atol


@pytest.fixture(scope="module")
def model():
    """The small preset's model: K = 20 x 10 core rows, as the session's small build."""
    from femtools.model import BuildOptions, build_bilinear
    from femtools.synth import preset_options
    from femtools.synth.stage import generate_tensor

    template, _, tensor = generate_tensor(preset_options("small"))
    return build_bilinear(tensor, BuildOptions(), faces=template.triangles())


def _sequential(w: np.ndarray, C: np.ndarray) -> np.ndarray:
    """``w @ C`` in float32, one rounded product and one rounded sum per row, in the given order
    (a plain kernel; numpy's elementwise float32 arithmetic is the same on every CPU)."""
    out = np.zeros(C.shape[1], np.float32)
    for k in range(len(w)):
        out += w[k] * C[k]
    return out


def test_synthesis_bound_covers_other_summation_orders(model):
    m = model
    C = np.asarray(m.core).reshape(m.id_dims * m.exp_dims, -1)
    rng = np.random.default_rng(3)
    spread = 0.0
    for _ in range(3):
        a = m.mu_alpha + m.sigma_alpha * rng.normal(size=m.id_dims)
        b = m.mu_beta + m.sigma_beta * rng.normal(size=m.exp_dims)
        w = np.outer(a, b).ravel().astype(np.float32)  # as synthesize casts the weights
        S = m.synthesize(a, b).ravel()
        forward, backward = _sequential(w, C), _sequential(w[::-1], C[::-1])
        pairwise = np.ascontiguousarray((w[:, None] * C).T).sum(axis=1)  # numpy's blocked pairwise sum
        exact = w.astype(np.float64) @ C.astype(np.float64)
        tol = synthesis_atol(m, a, b)
        assert 1e-4 < tol < 1e-2  # 4e-3 mm: 4 um on a 170 mm head
        for name, other in (("forward", forward), ("backward", backward), ("pairwise", pairwise), ("exact", exact)):
            assert np.abs(other - S).max() <= tol, name
        spread = max(spread, float(np.abs(forward - backward).max()))
    # two legitimate orders, computed the same way on any CPU, differ by more than 1e-4 mm
    # (1.5e-4 measured): a fixed 1e-4 mm between two float32 products is not a tolerance
    assert spread > 1e-4, spread


def test_bound_grows_with_the_weights_and_a_batch_takes_its_worst_face(model):
    m = model
    a, b = m.mu_alpha, m.mu_beta
    one = synthesis_atol(m, a, b)
    assert synthesis_atol(m, 2 * a, b) == pytest.approx(2 * one, rel=1e-6)
    assert synthesis_atol(m, np.stack([a, 2 * a]), np.stack([b, b])) == pytest.approx(2 * one, rel=1e-6)
    assert synthesis_atol(m, np.stack([a, 2 * a]), b) == pytest.approx(2 * one, rel=1e-6)  # beta broadcast
