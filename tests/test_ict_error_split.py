"""The tangential / normal split of the per-vertex error (``benchmarks/ict_fit_case.vertex_error_split``,
issue 20) on meshes with known displacements: along each vertex normal, and along the surface."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from ict_fit_case import VertexErrorSplit, vertex_error_split  # noqa: E402


def _grid(n=21, size=60.0, curvature=0.0):
    """A square height field ``z = curvature * (x^2 + y^2)`` of ``n x n`` vertices, mm, CCW triangles."""
    x, y = np.meshgrid(np.linspace(-size / 2, size / 2, n), np.linspace(-size / 2, size / 2, n))
    V = np.column_stack([x.ravel(), y.ravel(), curvature * (x.ravel() ** 2 + y.ravel() ** 2)])
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return V, F


def test_a_shift_along_the_normals_is_all_normal():
    from femtools.geometry.surface import vertex_normals

    V, F = _grid(curvature=0.004)
    P = V + 0.7 * vertex_normals(V, F)
    s = vertex_error_split(P, V, F)
    np.testing.assert_allclose(s.normal, 0.7, atol=1e-9)
    np.testing.assert_allclose(s.tangential, 0.0, atol=1e-9)
    np.testing.assert_allclose(s.total, 0.7, atol=1e-9)


def test_a_shift_along_the_surface_is_all_tangential_and_rows_pick_vertices():
    V, F = _grid()
    P = V + np.array([0.3, -0.4, 0.0])  # in the plane: 0.5 mm along the surface
    rows = np.zeros(len(V), bool)
    rows[::3] = True
    s = vertex_error_split(P[rows], V, F, rows)
    assert len(s.total) == rows.sum()
    np.testing.assert_allclose(s.tangential, 0.5, atol=1e-9)
    np.testing.assert_allclose(s.normal, 0.0, atol=1e-9)
    # index rows give the same, and a mixed shift splits by Pythagoras
    Q = V + np.array([0.3, -0.4, 1.2])
    t = vertex_error_split(Q[np.flatnonzero(rows)], V, F, np.flatnonzero(rows))
    np.testing.assert_allclose(t.normal, 1.2, atol=1e-9)
    np.testing.assert_allclose(t.tangential, 0.5, atol=1e-9)
    np.testing.assert_allclose(t.total, 1.3, atol=1e-9)
    both = VertexErrorSplit.pooled([s, t])
    assert len(both.total) == 2 * rows.sum()
    assert np.allclose(both.medians(), (0.9, 0.6, 0.5))
