"""HOSVD, truncation, reconstruction QA of the bilinear model (paper II-A) on tiny tensors."""

from __future__ import annotations

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.model.bilinear import BuildOptions, build_bilinear
from femtools.model.decomposition import eigenbasis, hosvd, mode_grams, mode_product_core
from femtools.model.recon_qa import ResidualAccumulator, grid_errors, resolve_grid, sample_vertices


def small_tensor(I=7, E=5, n=30, seed=0, noise=0.5):
    """A face-like tensor: a base shape, identity and expression offsets, an interaction, noise (mm)."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(-80, 80, size=(n, 3))
    ident = rng.normal(scale=5.0, size=(I, 1, n, 3))
    expr = rng.normal(scale=3.0, size=(1, E, n, 3))
    inter = rng.normal(scale=1.0, size=(I, E, 1, 1)) * rng.normal(size=(1, 1, n, 3))
    T = base + ident + expr + inter + rng.normal(scale=noise, size=(I, E, n, 3))
    return T.astype(np.float32)


def brute_force(T, U_id, U_exp):
    """``T x2 U U^T x3 V V^T`` with einsum, float64: the truncated reconstruction."""
    P = U_id @ U_id.T
    Q = U_exp @ U_exp.T
    return np.einsum("ij,jfnc,ef->ienc", P, T.astype(np.float64), Q)


def test_grams_match_unfoldings():
    T = small_tensor()
    I, E, n, _ = T.shape
    G_id, G_exp = mode_grams(T, chunk_bytes=I * E * 3 * 8 * 7)  # several slabs, uneven last one
    T64 = T.astype(np.float64)
    A = T64.reshape(I, -1)
    B = T64.transpose(1, 0, 2, 3).reshape(E, -1)
    np.testing.assert_allclose(G_id, A @ A.T, rtol=1e-12)
    np.testing.assert_allclose(G_exp, B @ B.T, rtol=1e-12)


def test_factors_orthonormal_sorted_and_sign_fixed():
    T = small_tensor()
    h = hosvd(T, 50, 25)
    for U, sv in ((h.U_id, h.sv_id), (h.U_exp, h.sv_exp)):
        np.testing.assert_allclose(U.T @ U, np.eye(len(U)), atol=1e-12)
        assert np.all(np.diff(sv) <= 0)
        lead = U[np.argmax(np.abs(U), axis=0), np.arange(U.shape[1])]
        assert np.all(lead > 0)
    # singular values agree with an SVD of the unfolding
    sv_ref = np.linalg.svd(T.astype(np.float64).reshape(T.shape[0], -1), compute_uv=False)
    np.testing.assert_allclose(h.sv_id, sv_ref, rtol=1e-8)


def test_sign_convention_makes_builds_reproducible():
    T = small_tensor()
    a = hosvd(T, 4, 3)
    b = hosvd(np.ascontiguousarray(T[:, :, ::-1])[:, :, ::-1], 4, 3, chunk_bytes=1000)  # other strides, slabs
    np.testing.assert_allclose(a.U_id, b.U_id, atol=1e-10)
    np.testing.assert_allclose(a.core, b.core, rtol=1e-5, atol=1e-3)


def test_dims_are_clipped_and_recorded():
    T = small_tensor(I=4, E=3)
    m = build_bilinear(T, BuildOptions(id_dims=50, exp_dims=25))
    assert (m.id_dims, m.exp_dims) == (4, 3)
    info = m.build_info
    assert info["clipped"] and info["id_dims_requested"] == 50 and info["exp_dims"] == 3
    assert info["mean_subtracted"] is False


def test_full_rank_reproduces_training_meshes():
    T = small_tensor()
    m = build_bilinear(T, BuildOptions(id_dims=99, exp_dims=99))
    for i, e in [(0, 0), (3, 2), (6, 4)]:
        np.testing.assert_allclose(m.synthesize_training(i, e), T[i, e], atol=2e-4)


def test_truncated_core_and_errors_match_brute_force():
    T = small_tensor()
    h = hosvd(T, 3, 2)
    Ui, Ue = h.U_id[:, :3], h.U_exp[:, :2]
    core_ref = np.einsum("ia,ienc,eb->abnc", Ui, T.astype(np.float64), Ue).reshape(3, 2, -1)
    np.testing.assert_allclose(h.core, core_ref, rtol=1e-5, atol=1e-3)
    ref = brute_force(T, Ui, Ue)
    d_ref = np.linalg.norm(ref - T, axis=3)
    acc = ResidualAccumulator(Ui, Ue, T.shape[2])
    mode_product_core(T, Ui, Ue, chunk_bytes=7 * 5 * 3 * 8 * 4, on_slab=acc)
    r = acc.result()
    np.testing.assert_allclose(r.mean_mm, d_ref.mean(), rtol=1e-9)
    np.testing.assert_allclose(r.max_mm, d_ref.max(), rtol=1e-9)
    np.testing.assert_allclose(r.per_vertex_mean_mm, d_ref.mean(axis=(0, 1)), rtol=1e-9)
    np.testing.assert_allclose(r.per_mesh_mean_mm, d_ref.mean(axis=2), rtol=1e-9)


def test_grid_matches_brute_force_and_falls_monotonically():
    T = small_tensor()
    I, E, n, _ = T.shape
    h = hosvd(T, I, E)
    kg, lg = resolve_grid((1, 2, 4, 100), I), resolve_grid((1, 3), E)
    assert kg == (1, 2, 4, 7) and lg == (1, 3, 5)
    X = T.astype(np.float64).reshape(I, E, -1)
    g = grid_errors(X, h.U_id, h.U_exp, kg, lg)
    for a, k in enumerate(kg):
        for b, l in enumerate(lg):
            d = np.linalg.norm(brute_force(T, h.U_id[:, :k], h.U_exp[:, :l]) - T, axis=3)
            np.testing.assert_allclose(g.mean_mm[a, b], d.mean(), rtol=1e-5, atol=1e-4)  # the grid keeps residuals in float32
            np.testing.assert_allclose(g.max_mm[a, b], d.max(), rtol=1e-5, atol=1e-4)  # the grid keeps residuals in float32
            np.testing.assert_allclose(g.rms_mm[a, b], np.sqrt((d**2).mean()), rtol=1e-5, atol=1e-4)  # the grid keeps residuals in float32
    # RMS can only fall as modes are added (orthogonal projections); the mean does here too
    assert np.all(np.diff(g.rms_mm, axis=0) <= 1e-4) and np.all(np.diff(g.rms_mm, axis=1) <= 1e-4)
    assert np.all(np.diff(g.mean_mm, axis=0) <= 1e-4) and np.all(np.diff(g.mean_mm, axis=1) <= 1e-4)
    assert g.mean_mm[-1, -1] < 1e-4 and g.mean_mm[0, 0] > 1.0  # float32 residuals


def test_vertex_sample_is_seeded_sorted_subset():
    a = sample_vertices(1000, 50, seed=3)
    assert np.array_equal(a, sample_vertices(1000, 50, seed=3))
    assert len(np.unique(a)) == 50 and np.all(np.diff(a) > 0) and a.max() < 1000
    assert sample_vertices(40, 50, 0) is None and sample_vertices(40, 0, 0) is None


def test_memmap_input_and_no_mutation(tmp_path):
    T = small_tensor()
    path = tmp_path / "T.npy"
    np.save(path, T)
    Tm = np.load(path, mmap_mode="r")
    before = T.copy()
    a = build_bilinear(T, BuildOptions(id_dims=3, exp_dims=2))
    b = build_bilinear(Tm, BuildOptions(id_dims=3, exp_dims=2))
    np.testing.assert_array_equal(T, before)
    np.testing.assert_allclose(a.core, b.core, rtol=1e-6)


@pytest.mark.parametrize("bad, match", [
    (np.zeros((3, 4, 5)), "expected an"),
    (np.zeros((1, 4, 5, 3), np.float32), "at least 2"),
    (np.zeros((3, 4, 5, 3), np.int32), "dtype"),
])
def test_bad_tensors_raise(bad, match):
    with pytest.raises(InputError, match=match):
        hosvd(bad)


def test_nan_tensor_raises():
    T = small_tensor()
    T[1, 2, 3, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        mode_grams(T)


def test_eigenbasis_of_rank_deficient_gram():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(6, 2))
    U, sv = eigenbasis(A @ A.T)
    assert sv[2:].max() < 1e-6 * sv[0]
    np.testing.assert_allclose(U.T @ U, np.eye(6), atol=1e-12)
