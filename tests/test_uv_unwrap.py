"""UV unwrapping of a disc: bijective (no flips, no overlaps), distortion measured, non-discs refused."""

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.uv.unwrap import (
    UV_PAD,
    boundary_self_intersections,
    jacobian_singular_values,
    signed_uv_areas,
    unwrap_disc,
)
from tests import transfer_fixtures as tf


def cap(nx=20, ny=16, R=90.0):
    """A curved disc: a grid lifted onto a sphere cap (non-developable, so LSCM is not exact)."""
    xs, ys = np.meshgrid(np.linspace(-60, 60, nx + 1), np.linspace(-50, 50, ny + 1))
    z = np.sqrt(R**2 - xs**2 - ys**2)
    return np.stack([xs.ravel(), ys.ravel(), z.ravel()], 1), tf.grid_faces(nx, ny)


def covering_count(uv, F, P):
    """For each point, the number of UV triangles strictly containing it (brute force)."""
    a, b, c = uv[F[:, 0]], uv[F[:, 1]], uv[F[:, 2]]

    def cross(o, p, q):
        return (p[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1]) - (p[..., 1] - o[..., 1]) * (q[..., 0] - o[..., 0])

    Pq = P[:, None]
    s1, s2, s3 = cross(a, b, Pq), cross(b, c, Pq), cross(c, a, Pq)
    return ((s1 > 1e-12) & (s2 > 1e-12) & (s3 > 1e-12)).sum(1)


@pytest.mark.parametrize("method", ["lscm", "xatlas"])
def test_disc_layout_is_bijective(method):
    V, F = cap()
    r = unwrap_disc(V, F, method=method)
    assert r.method == method and r.bijective
    assert (signed_uv_areas(r.uv, r.faces) > 0).all()
    assert r.uv.min() >= UV_PAD - 1e-9 and r.uv.max() <= 1 - UV_PAD + 1e-9
    assert (r.vertex_map[r.faces] == F).all()  # split or not, faces still name the original vertices
    # no overlaps: random points inside the layout are covered by exactly one triangle
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 1, size=(3000, 2))
    counts = covering_count(r.uv, r.faces, P)
    assert counts.max() == 1 and (counts == 1).sum() > 300
    if method == "lscm":
        assert len(r.uv) == len(V) and not r.splits_vertices and r.n_charts == 1
        # near-conformal on a gently curved cap
        assert r.distortion["conformal"]["median"] < 1.05
        assert r.distortion["conformal"]["max"] < 1.5


def test_lscm_upright_orientation():
    V, F = cap()
    r = unwrap_disc(V, F)
    # +x maps to +u and +y to +v (frontal view preserved up to a similarity)
    assert np.corrcoef(V[:, 0], r.uv[:, 0])[0, 1] > 0.99
    assert np.corrcoef(V[:, 1], r.uv[:, 1])[0, 1] > 0.99


def test_input_not_mutated():
    V, F = cap(6, 5)
    V0, F0 = V.copy(), F.copy()
    unwrap_disc(V, F)
    assert (V == V0).all() and (F == F0).all()


def test_cylinder_two_loops_refused():
    n, h = 24, 5
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    V = np.array([[50 * np.cos(a), 10.0 * k, 50 * np.sin(a)] for k in range(h) for a in t])
    F = []
    for k in range(h - 1):
        for i in range(n):
            a, b, c, d = k * n + i, k * n + (i + 1) % n, (k + 1) * n + i, (k + 1) * n + (i + 1) % n
            F += [[a, c, b], [b, c, d]]
    with pytest.raises(InputError, match=r"cyl.mat: donor with no UV-able disc: .*2 boundary loops"):
        unwrap_disc(V, np.array(F), name="cyl.mat")


def test_closed_mesh_refused():
    V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float) * 50
    F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    with pytest.raises(InputError, match="no UV-able disc.*0 boundary loops.*closed"):
        unwrap_disc(V, F)


def test_two_components_refused():
    V, F = cap(4, 3)
    V2 = np.concatenate([V, V + [300.0, 0, 0]])
    F2 = np.concatenate([F, F + len(V)])
    with pytest.raises(InputError, match="no UV-able disc.*2 connected components"):
        unwrap_disc(V2, F2)


def test_boundary_crossing_detected():
    """A spiral strip: every triangle positive, yet it winds over itself; the certificate catches it."""
    k = 120
    th = np.linspace(0, 2.6 * np.pi, k)
    r_in, r_out = 1.0 + 0.05 * th, 1.6 + 0.05 * th
    uv = np.concatenate([np.stack([r_in * np.cos(th), r_in * np.sin(th)], 1),
                         np.stack([r_out * np.cos(th), r_out * np.sin(th)], 1)])
    F = np.array([f for i in range(k - 1) for f in ([i, k + i, i + 1], [i + 1, k + i, k + i + 1])])
    assert (signed_uv_areas(uv, F) > 0).all()
    assert boundary_self_intersections(uv, F) > 0
    # the first turn alone is simple
    m = 40
    F1 = F[: 2 * (m - 1)]
    assert boundary_self_intersections(uv, F1) == 0


def test_jacobian_singular_values_of_a_linear_map():
    V, F = cap(5, 4, R=1e6)  # nearly planar z = const
    V[:, 2] = 7.0
    A = np.array([[2.0, 0.5], [-0.3, 0.8]])
    uv = V[:, :2] @ A.T
    s = jacobian_singular_values(V, uv, F)
    expected = np.linalg.svd(A, compute_uv=False)
    assert np.allclose(s, expected[None], atol=1e-9)


def test_unknown_method():
    V, F = cap(3, 3)
    with pytest.raises(InputError, match="unknown UV method"):
        unwrap_disc(V, F, method="abf")
