"""Correspondence map and albedo transfer against an analytic albedo with known interpolation bounds.

The donor is a height field triangulated at 2 mm; the model's vertices lie exactly on its
surface. For linear interpolation inside a triangle, ``|I f(x) - f(x)| <= 1/2 max||Hess f||
max_i |x - x_i|^2`` (Taylor at ``x``; the first-order terms cancel because the barycentric
weights reproduce ``x``); copying the nearest vertex ``v`` errs by at most ``max|grad f| |x - v|``.
"""

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.transfer import (
    AlbedoModel,
    correspondence_map,
    gram_deviation,
    load_albedo,
    load_map,
    save_albedo,
    save_map,
    transfer_albedo,
)
from tests import transfer_fixtures as tf


@pytest.fixture(scope="module")
def setup():
    donor, truth = tf.make_donor()
    V, F = tf.model_mesh(donor.shape_mean)
    cb = correspondence_map(V, donor.shape_mean, donor.F, mode="barycentric")
    return donor, truth, V, F, cb


def _corner_reach(cmap, donor, V):
    """Per model vertex, max distance (mm) to the corners of its donor triangle."""
    return np.linalg.norm(donor.shape_mean[cmap.corners] - V[:, None, :], axis=2).max(axis=1)


def test_map_lands_on_the_surface(setup):
    donor, _, V, _, cb = setup
    assert cb.mode == "barycentric" and cb.n_vertices == len(V) and cb.n_donor == donor.n_vertices
    assert cb.surface_distance.max() < 1e-3  # the model lies on the donor (float32 BVH)
    np.testing.assert_allclose(np.einsum("kj,kjd->kd", cb.bary, donor.shape_mean[cb.corners]), V, atol=1e-3)
    # nearest vertex really is the nearest (brute force)
    d = np.linalg.norm(V[:, None, :] - donor.shape_mean[None, ::1, :], axis=2)
    np.testing.assert_allclose(cb.vertex_distance, d.min(axis=1), atol=1e-9)
    assert (cb.vertex_distance >= cb.surface_distance - 1e-9).all()
    assert np.allclose(cb.bary.sum(axis=1), 1.0) and (cb.bary >= 0).all()


def test_albedo_mean_within_interpolation_bounds(setup):
    donor, _, V, _, cb = setup
    truth = tf.albedo(V)
    reach = _corner_reach(cb, donor, V)
    err_b = np.abs(transfer_albedo(cb, donor).mean - truth).max(axis=1)
    bound_b = 0.5 * tf.ALBEDO_HESS * reach**2 + 1e-4  # + float32 BVH rounding of the bary weights
    assert (err_b <= bound_b).all(), float((err_b - bound_b).max())

    cn = correspondence_map(V, donor.shape_mean, donor.F, mode="nearest")
    assert cn.mode == "nearest" and np.array_equal(cn.distance, cn.vertex_distance)
    err_n = np.abs(transfer_albedo(cn, donor).mean - truth).max(axis=1)
    assert (err_n <= tf.ALBEDO_GRAD * cn.vertex_distance + 1e-9).all()
    # the bounds are not vacuous and barycentric is clearly the better transfer
    assert err_n.max() > 5 * err_b.max() and err_n.mean() > 5 * err_b.mean()
    assert err_b.max() < 0.01


def test_components_and_std_transferred_the_same_way(setup):
    donor, truth, V, _, cb = setup
    alb = transfer_albedo(cb, donor)
    M = donor.n_tex
    assert alb.basis.shape == (3 * len(V), M) and alb.basis.dtype == np.float32
    np.testing.assert_array_equal(alb.std, donor.tex_std)
    expect = tf.component_fields(V, truth["waves"]).reshape(3 * len(V), M) @ truth["R_inv"]
    reach = _corner_reach(cb, donor, V)
    w2 = (truth["waves"] ** 2).sum(axis=1)  # Hessian norm of each raw field
    per_col = np.abs(truth["R_inv"]).T @ (0.5 * w2)  # propagated through basis = raw @ R_inv
    bound = np.repeat(reach**2, 3)[:, None] * per_col[None, :] + 1e-4 * np.abs(truth["R_inv"]).sum(axis=0)
    assert (np.abs(alb.basis - expect) <= bound + 1e-6).all()
    # a sample with the same coefficients matches the donor's at the corresponding points
    c = np.array([1.0, -2.0, 0.5, 0.0, 1.5])
    _, donor_alb = donor.synthesize(tex_coeffs=c)
    np.testing.assert_allclose(alb.synthesize(c), np.clip(cb.apply(
        donor.tex_mean + (donor.tex_basis.astype(np.float64) @ (c * donor.tex_std)).reshape(-1, 3)), 0, 1), atol=1e-6)
    assert np.abs(alb.synthesize(c) - cb.apply(donor_alb)).max() < 1e-6  # nothing clipped here


def test_gram_deviation_recorded_and_scale_free(setup):
    donor, _, V, _, cb = setup
    alb = transfer_albedo(cb, donor)
    ref = np.sqrt(len(V) / donor.n_vertices)
    g = gram_deviation(alb.basis, ref)
    assert 0.5 < g["column_norm_ratio_min"] <= g["column_norm_ratio_max"] < 2.0
    assert 0 < g["max_offdiag_cosine"] < 1
    assert gram_deviation(donor.tex_basis)["max_offdiag_cosine"] < 1e-5  # the donor is orthonormal
    assert gram_deviation(donor.tex_basis)["gram_minus_identity_max"] < 1e-5
    # scaling the basis changes the norms, not the cosines
    assert gram_deviation(3 * alb.basis, 3 * ref)["max_offdiag_cosine"] == pytest.approx(g["max_offdiag_cosine"], rel=1e-5)


def test_apply_shapes_and_mode_switch(setup):
    donor, _, V, _, cb = setup
    x = np.arange(donor.n_vertices * 2, dtype=np.float64).reshape(-1, 2)
    assert cb.apply(x).shape == (len(V), 2)
    assert cb.apply(np.arange(donor.n_vertices)).shape == (len(V),)
    cn = cb.with_mode("nearest")
    np.testing.assert_array_equal(cn.apply(x), x[cb.vertex])
    with pytest.raises(InputError, match="rows"):
        cb.apply(x[:-1])
    with pytest.raises(InputError, match="mode"):
        cb.with_mode("cubic")
    with pytest.raises(InputError, match="mode"):
        correspondence_map(V, donor.shape_mean, donor.F, mode="cubic")
    with pytest.raises(InputError, match="V_registered"):
        correspondence_map(V[:, :2], donor.shape_mean, donor.F)


def test_transfer_rejects_another_donor(setup, donor):
    *_, cb = setup
    with pytest.raises(InputError, match="vertices but the correspondence map refers to"):
        transfer_albedo(cb, donor)  # the 6-vertex conftest donor


def test_map_round_trip(setup, tmp_path):
    *_, cb = setup
    p = save_map(tmp_path / "map.npz", cb.with_mode("nearest"))
    back = load_map(p)
    assert back.mode == "nearest" and back.n_donor == cb.n_donor
    for k in ("face", "corners", "bary", "vertex", "surface_distance", "vertex_distance"):
        np.testing.assert_array_equal(getattr(back, k), getattr(cb, k))
    assert not [q for q in tmp_path.iterdir() if q.name != "map.npz"]  # no temp file left


def _write_npz(path, **arrays):
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def _fields(cmap):
    return dict(format=np.array("femtools-correspondence"), format_version=np.array(1), mode=np.array(cmap.mode),
                n_donor=np.array(cmap.n_donor), face=cmap.face, corners=cmap.corners, bary=cmap.bary,
                vertex=cmap.vertex, surface_distance=cmap.surface_distance, vertex_distance=cmap.vertex_distance)


@pytest.mark.parametrize("change, message", [
    (lambda d: d.pop("bary"), "missing bary"),
    (lambda d: d.update(format=np.array("something-else")), "format is"),
    (lambda d: d.update(format_version=np.array(7)), "version 7"),
    (lambda d: d.update(mode=np.array("cubic")), "mode"),
    (lambda d: d.update(vertex=d["vertex"] + 10**7), "outside"),
    (lambda d: d.update(corners=-d["corners"] - 1), "outside"),
    (lambda d: d.update(bary=d["bary"] * 2), "sum to 1"),
    (lambda d: d.update(bary=d["bary"][:-1]), "shape"),
    (lambda d: d.update(vertex=d["vertex"].astype(np.float64)), "integer"),
    (lambda d: d.update(surface_distance=np.full_like(d["surface_distance"], np.nan)), "non-finite"),
    (lambda d: d.update(vertex_distance=-d["vertex_distance"] - 1), ">= 0"),
])
def test_bad_map_files(setup, tmp_path, change, message):
    *_, cb = setup
    d = _fields(cb)
    change(d)
    p = tmp_path / "bad.npz"
    _write_npz(p, **d)
    with pytest.raises(InputError, match=message) as exc:
        load_map(p)
    assert str(p) in str(exc.value)


def test_unreadable_map_files(setup, tmp_path):
    *_, cb = setup
    with pytest.raises(InputError, match="does not exist"):
        load_map(tmp_path / "nope.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(InputError, match="text.npz"):
        load_map(tmp_path / "text.npz")
    good = save_map(tmp_path / "good.npz", cb).read_bytes()
    (tmp_path / "cut.npz").write_bytes(good[: len(good) // 2])
    with pytest.raises(InputError, match="cut.npz"):
        load_map(tmp_path / "cut.npz")
    np.save(tmp_path / "single.npy", np.zeros(3))
    with pytest.raises(InputError, match="single.npy"):
        load_map(tmp_path / "single.npy")


def test_albedo_save_load_and_synthesize(setup, tmp_path):
    donor, _, V, _, cb = setup
    alb = transfer_albedo(cb, donor)
    save_albedo(tmp_path, alb)
    back = load_albedo(tmp_path)
    np.testing.assert_array_equal(back.mean, alb.mean)
    np.testing.assert_array_equal(back.basis, alb.basis)
    np.testing.assert_array_equal(back.std, alb.std)
    out = back.synthesize(np.full((4, 2), 30.0))  # extreme coefficients get clipped
    assert out.shape == (4, len(V), 3) and out.min() >= 0 and out.max() <= 1
    np.testing.assert_allclose(back.synthesize(), np.clip(alb.mean, 0, 1))
    with pytest.raises(InputError, match="k <="):
        back.synthesize(np.zeros(alb.n_components + 1))
    np.save(tmp_path / "albedo_std.npy", np.zeros(2))
    with pytest.raises(InputError, match="std must be"):
        load_albedo(tmp_path)
    (tmp_path / "albedo_mean.npy").unlink()
    with pytest.raises(InputError, match="albedo_mean.npy"):
        load_albedo(tmp_path)
    with pytest.raises(InputError, match="non-finite"):
        AlbedoModel(mean=np.full((2, 3), np.nan), basis=np.zeros((6, 1)), std=np.ones(1))
