"""The one rotation step of every solver (femtools.geometry.rotations.retract_rotvec)."""

import numpy as np
from scipy.spatial.transform import Rotation

from femtools.geometry.rotations import compose_rotvec, matrix_rotvec, retract_rotvec, rotvec_matrix


def test_retract_steps_each_rotation_on_the_left_and_adds_the_rest():
    rng = np.random.default_rng(0)
    x = rng.normal(size=14)
    x[0:3] = [np.pi - 1e-3, 0.01, -0.02]  # a face seen from the front: about a half turn
    dx = rng.normal(scale=0.05, size=14)
    x0, dx0 = x.copy(), dx.copy()
    for starts in (0, (0,), (0, 7), np.array([4])):
        y = retract_rotvec(x, dx, starts)
        np.testing.assert_array_equal(x, x0)
        np.testing.assert_array_equal(dx, dx0)
        rot = [int(starts)] if np.ndim(starts) == 0 else [int(a) for a in starts]
        other = np.setdiff1d(np.arange(14), [a + i for a in rot for i in range(3)])
        np.testing.assert_array_equal(y[other], x[other] + dx[other])
        for a in rot:
            want = Rotation.from_rotvec(dx[a:a + 3]) * Rotation.from_rotvec(x[a:a + 3])
            assert (Rotation.from_rotvec(y[a:a + 3]).inv() * want).magnitude() < 1e-13
            assert np.linalg.norm(y[a:a + 3]) <= np.pi + 1e-12
            np.testing.assert_array_equal(y[a:a + 3], compose_rotvec(dx[a:a + 3], x[a:a + 3]))


def test_retract_agrees_with_the_paths_it_replaced():
    """The matrix path (tracking) and scipy's (the rigid start, the projection) gave the same step
    to rounding: measured here as the largest difference of the rotation vectors, relative."""
    rng = np.random.default_rng(1)
    worst = 0.0
    for angle in (1e-9, 1e-4, 0.3, 2.0, 3.0):
        for _ in range(50):
            axis = rng.normal(size=3)
            x = np.concatenate([angle * axis / np.linalg.norm(axis), rng.normal(size=3)])
            dx = rng.normal(scale=0.02, size=6)
            y = retract_rotvec(x, dx)
            by_matrix = matrix_rotvec(rotvec_matrix(dx[:3]) @ rotvec_matrix(x[:3]))
            by_scipy = Rotation.from_matrix(Rotation.from_rotvec(dx[:3]).as_matrix()
                                            @ Rotation.from_rotvec(x[:3]).as_matrix()).as_rotvec()
            scale = max(np.linalg.norm(y[:3]), 1e-3)
            worst = max(worst, np.abs(y[:3] - by_matrix).max() / scale, np.abs(y[:3] - by_scipy).max() / scale)
    assert worst < 1e-14
