"""The face region's point-in-hull test (``landmarks_depth._in_convex_hull``, issue 19's third
speed pass): the same answer as ``scipy.spatial.Delaunay(Q).find_simplex(P) >= 0``, which it
replaced, on random clouds, their corners and the build's levels (points on the hull's edges: inside);
and the fit's build load no longer imports ``scipy.spatial``, nor ``femtools fit --help`` scipy."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import Delaunay

from femtools.errors import InputError
from femtools.fitting.landmarks_depth import _in_convex_hull, face_region


def _hull_edge_points(Q):
    from scipy.spatial import ConvexHull

    h = ConvexHull(Q)
    a, b = Q[h.simplices[:, 0]], Q[h.simplices[:, 1]]
    return np.concatenate([0.5 * (a + b), 0.1 * a + 0.9 * b])


@pytest.mark.parametrize("seed", range(20))
def test_inside_the_hull_as_delaunay_says(seed):
    rng = np.random.default_rng(seed)
    Q = rng.normal(size=(int(rng.integers(3, 70)), 2)) * rng.uniform(1.0, 300.0) + rng.uniform(-500, 500, 2)
    Q = np.concatenate([Q, Q[:2]])  # repeated points
    cloud = Q.mean(0) + rng.normal(size=(400, 2)) * Q.std(0) * 1.5
    P = np.concatenate([cloud, Q])
    got = _in_convex_hull(Q, P)
    np.testing.assert_array_equal(got, Delaunay(Q).find_simplex(P) >= 0)
    assert got[len(cloud):].all() and not got[:len(cloud)].all()  # corners in, some of the cloud out
    # on the hull's edges up to rounding: inside (Delaunay's own tolerance may drop one of them)
    assert _in_convex_hull(Q, _hull_edge_points(Q)).all()


def test_a_square_keeps_its_edges_and_corners_and_drops_what_is_outside():
    Q = np.array([[0, 0], [10, 0], [10, 10], [0, 10], [5, 5], [5, 0]], float)  # a collinear point on an edge
    P = np.array([[5, 5], [0, 0], [10, 5], [5, 10], [10.001, 5], [-1e-3, 0], [5, 10.5]])
    np.testing.assert_array_equal(_in_convex_hull(Q, P), [True] * 4 + [False] * 3)


def test_collinear_outline_is_refused():
    with pytest.raises(InputError, match="collinear"):
        _in_convex_hull(np.array([[0, 0], [1, 1], [2, 2.0]]), np.zeros((1, 2)))


def test_the_build_region_matches_delaunay_and_load_skips_scipy_spatial(small_build):
    from femtools.fitting.build import load_fit_build
    from femtools.geometry.surface import vertex_normals

    b = load_fit_build(small_build, albedo=False)
    for level in b.levels.values():
        m, sem = level.model, level.semantics
        V = m.synthesize(m.mu_alpha, m.mu_beta)
        outline = np.concatenate([np.asarray(sem.landmarks), [c[0] for c in sem.contours]]).astype(np.int64)
        expect = (Delaunay(V[outline, :2]).find_simplex(V[:, :2]) >= 0) & (vertex_normals(V, m.faces)[:, 2] > 0)
        assert expect.sum() > 0
        np.testing.assert_array_equal(face_region(m, sem), expect)
    code = ("import sys\nfrom femtools.fitting.build import load_fit_build\n"
            f"load_fit_build({str(small_build)!r})\nprint('scipy.spatial' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False"]


def test_fit_help_imports_no_scipy():
    """``femtools fit --help`` (the fit command's module: FitOptions and its fields) imports no scipy;
    the fit imports scipy.sparse where it builds its first sparse matrix."""
    code = ("import sys\nfrom click.testing import CliRunner\nfrom femtools_cli.main import main\n"
            "r = CliRunner().invoke(main, ['fit', '--help'])\nassert r.exit_code == 0, r.output\n"
            "print(sorted(m for m in sys.modules if m == 'scipy' or m.startswith('scipy.')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["[]"]
