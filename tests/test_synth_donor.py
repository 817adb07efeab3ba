"""Synthetic BFM donor: topology, shape PCA, albedo PCA, segments, landmark agreement."""

import numpy as np
import pytest

from femtools.synth.albedo import albedo_mean, albedo_pca
from femtools.synth.donor import donor_mesh, shape_pca
from femtools.synth.identity import identity_surface, sample_identities
from femtools.synth.semantics import LANDMARKS, SEGMENT_NAMES
from femtools.synth.template import build_template


@pytest.fixture(scope="module")
def donor():
    return donor_mesh(8000, seed=0)


def test_donor_topology(donor):
    import igl

    assert 7000 < donor.n_vertices < 9000
    F = donor.F
    assert len(igl.boundary_loop_all(F)) == 1  # a disc: eyes and mouth closed
    assert igl.is_edge_manifold(F)[0]
    assert np.array_equal(np.unique(F), np.arange(donor.n_vertices))
    V = identity_surface(donor.theta, donor.phi, None)
    assert igl.doublearea(V, F).min() > 1e-3  # no degenerate triangles
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    c = V[F].mean(1)
    face = (np.abs(c[:, 0]) < 40) & (c[:, 1] > -90) & (c[:, 1] < 40)
    assert n[face].sum(0)[2] > 0.8 * np.linalg.norm(n[face].sum(0))


def test_donor_differs_from_template(donor):
    T = build_template(3000)
    assert donor.n_vertices != T.n_vertices
    # not the template grid: few donor vertices coincide with template parameters
    from scipy.spatial import cKDTree

    d, _ = cKDTree(np.column_stack([T.theta, T.phi])).query(np.column_stack([donor.theta, donor.phi]))
    assert np.mean(d < 1e-6) < 0.05


def test_donor_deterministic():
    a, b = donor_mesh(3000, seed=4), donor_mesh(3000, seed=4)
    assert np.array_equal(a.F, b.F) and np.array_equal(a.theta, b.theta)
    assert not np.array_equal(a.theta, donor_mesh(3000, seed=5).theta)


def test_shape_pca(donor):
    z = sample_identities(np.random.default_rng(0), 1)[0]
    mean, basis, std = shape_pca(donor, z, 8, np.random.default_rng(1))
    assert mean.shape == (donor.n_vertices, 3) and basis.shape == (3 * donor.n_vertices, 8)
    np.testing.assert_allclose(basis.T.astype(float) @ basis, np.eye(8), atol=1e-4)
    assert np.all(np.diff(std) <= 0) and std[0] > 1.0  # mm


def test_albedo(donor):
    C = donor.canonical
    mu = albedo_mean(C)
    assert mu.shape == (donor.n_vertices, 3) and mu.min() >= 0 and mu.max() <= 1
    from femtools.synth.head import MOUTH_Y

    lips = (np.abs(C[:, 0]) < 15) & (np.abs(C[:, 1] - MOUTH_Y) < 4) & (C[:, 2] > 20)
    rest = donor.segments == SEGMENT_NAMES.index("rest")
    redness = mu[:, 0] - mu[:, 1]
    assert redness[lips].mean() > redness[rest].mean() + 0.05  # lips redder than skin
    B, std = albedo_pca(C, 20, np.random.default_rng(0))
    assert B.shape == (3 * donor.n_vertices, 20)
    np.testing.assert_allclose(B.T.astype(float) @ B, np.eye(20), atol=1e-4)
    assert np.all(np.diff(std) < 0)
    # smooth: neighbouring vertices differ far less than a random permutation of the same field
    import igl

    E = igl.edges(donor.F)
    for k in (0, 10, 19):
        f = B[:, k].reshape(-1, 3)
        edge = np.abs(f[E[:, 0]] - f[E[:, 1]]).mean()
        perm = np.abs(f - f[np.random.default_rng(k).permutation(len(f))]).mean()
        assert edge < 0.4 * perm, k  # white noise would give about 1


def test_segments_cover_four_regions(donor):
    counts = np.bincount(donor.segments, minlength=4)
    assert np.all(counts > 0) and counts[3] == counts.max()


def test_landmarks_agree_between_template_and_donor(donor):
    """Same semantic rule on both meshes: the donor identity put into the template lands its
    landmarks within a few mm of the donor's."""
    T = build_template(11_510)
    z = sample_identities(np.random.default_rng(9), 1)[0]
    Vt = identity_surface(T.theta, T.phi, z)[T.landmarks]
    Vd = identity_surface(donor.theta, donor.phi, z)[donor.landmarks]
    err = np.linalg.norm(Vt - Vd, axis=1)
    assert err.max() < 4.0, {LANDMARKS[i][0]: round(float(e), 2) for i, e in enumerate(err)}
    groups = [g for _n, g, *_r in LANDMARKS]
    assert [groups.count(g) for g in ("eyes", "nose", "mouth", "ears")] == [8, 4, 6, 8]
