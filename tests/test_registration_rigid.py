"""umeyama / RigidTransform: known similarities recovered, degenerate input rejected."""

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.solvers.rigid import RigidTransform, umeyama


def _rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


@pytest.fixture
def cloud():
    return np.random.default_rng(3).normal(scale=40.0, size=(30, 3))


def test_recovers_rigid_without_scale(cloud):
    rng = np.random.default_rng(0)
    T = RigidTransform(_rotation(rng), rng.normal(scale=50, size=3))
    est = umeyama(cloud, T.apply(cloud))
    np.testing.assert_allclose(est.R, T.R, atol=1e-10)
    np.testing.assert_allclose(est.t, T.t, atol=1e-9)
    assert est.s == 1.0
    assert np.linalg.det(est.R) == pytest.approx(1.0)


def test_recovers_similarity_with_scale(cloud):
    rng = np.random.default_rng(1)
    T = RigidTransform(_rotation(rng), rng.normal(scale=50, size=3), 0.001)  # mm -> m
    est = umeyama(cloud, T.apply(cloud), scale=True)
    assert est.s == pytest.approx(0.001, rel=1e-10)
    np.testing.assert_allclose(est.apply(cloud), T.apply(cloud), atol=1e-10)
    # Without the scale option the fit stays rigid and cannot explain the data.
    rigid = umeyama(cloud, T.apply(cloud))
    assert rigid.s == 1.0
    assert np.abs(rigid.apply(cloud) - T.apply(cloud)).max() > 1.0


def test_weights_ignore_outliers(cloud):
    rng = np.random.default_rng(2)
    T = RigidTransform(_rotation(rng), rng.normal(scale=5, size=3))
    dst = T.apply(cloud)
    dst[:5] += rng.normal(scale=30, size=(5, 3))
    w = np.ones(len(cloud))
    w[:5] = 0.0
    est = umeyama(cloud, dst, weights=w)
    np.testing.assert_allclose(est.R, T.R, atol=1e-10)
    unweighted = umeyama(cloud, dst)
    assert np.abs(unweighted.R - T.R).max() > 1e-3


def test_reflection_is_not_returned(cloud):
    mirrored = cloud * np.array([-1.0, 1.0, 1.0])
    est = umeyama(cloud, mirrored)
    assert np.linalg.det(est.R) == pytest.approx(1.0)
    # A planar cloud and its mirror image are related by a proper rotation: recovered exactly.
    flat = cloud.copy()
    flat[:, 2] = 0.0
    est = umeyama(flat, flat * np.array([-1.0, 1.0, 1.0]))
    assert np.linalg.det(est.R) == pytest.approx(1.0)
    np.testing.assert_allclose(est.apply(flat), flat * np.array([-1.0, 1.0, 1.0]), atol=1e-9)


def test_transform_algebra(cloud):
    rng = np.random.default_rng(4)
    A = RigidTransform(_rotation(rng), rng.normal(size=3), 2.0)
    B = RigidTransform(_rotation(rng), rng.normal(size=3), 0.5)
    np.testing.assert_allclose(A.compose(B).apply(cloud), A.apply(B.apply(cloud)), atol=1e-10)
    np.testing.assert_allclose(A.inverse().apply(A.apply(cloud)), cloud, atol=1e-10)
    np.testing.assert_allclose(A.matrix() @ np.append(cloud[0], 1.0), np.append(A.apply(cloud[0]), 1.0))
    assert not A.R.flags.writeable


@pytest.mark.parametrize("src, problem", [
    (np.zeros((2, 3)), "at least 3"),
    (np.outer(np.arange(6.0), [1.0, 2.0, 3.0]), "collinear"),
    (np.ones((5, 3)), "coincident"),
])
def test_degenerate_input(src, problem):
    with pytest.raises(InputError, match=problem):
        umeyama(src, src + 1.0)


def test_bad_shapes_and_values(cloud):
    with pytest.raises(InputError, match="differ"):
        umeyama(cloud, cloud[:-1])
    bad = cloud.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        umeyama(cloud, bad)
    with pytest.raises(InputError, match="weights"):
        umeyama(cloud, cloud, weights=-np.ones(len(cloud)))
