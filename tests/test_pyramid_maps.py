"""Pyramid maps: level synthesis equals the full synthesis at kept vertices, barycentric
full-to-level reproduces the full mesh, level-to-level composition, .npz round trip."""

from __future__ import annotations

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.pyramid import (
    between,
    build_pyramid,
    level_model,
    load_level_map,
    save_between,
    save_level_map,
    surface_distance,
    vertex_columns,
)

LEVELS = (2400, 1200, 600)


@pytest.fixture(scope="module")
def small_model():
    from femtools.model import BuildOptions, build_bilinear
    from femtools.synth import preset_options
    from femtools.synth.stage import generate_tensor

    template, _, tensor = generate_tensor(preset_options("small"))
    return build_bilinear(tensor, BuildOptions(), faces=template.triangles())


@pytest.fixture(scope="module")
def pyramid(small_model):
    return build_pyramid(small_model, LEVELS)


def test_level_model_synthesis_equals_full_at_kept_vertices(small_model, pyramid):
    from tolerances import synthesis_atol

    rng = np.random.default_rng(3)
    m = small_model
    for d in pyramid.levels:
        lm = level_model(m, d.source_index, d.F)
        # the carried core is exactly the full core's columns of the kept vertices
        np.testing.assert_array_equal(lm.core, np.asarray(m.core)[:, :, vertex_columns(d.source_index)])
        assert lm.n_vertices == d.n_vertices and np.array_equal(lm.faces, d.F)
        for _ in range(3):
            a = m.mu_alpha + m.sigma_alpha * rng.standard_normal(m.id_dims)
            b = m.mu_beta + m.sigma_beta * rng.standard_normal(m.exp_dims)
            full = m.synthesize(a, b)
            # the same products, summed in another order by the float32 GEMV of fewer rows or of
            # gathered rows: equal within the bound for any kernel (tests/tolerances.py, 4e-3 mm
            # here); measured 7.5e-5 mm on one CPU, 1.5e-4 mm in a plain sequential order
            tol = synthesis_atol(m, a, b)
            np.testing.assert_allclose(lm.synthesize(a, b), full[pyramid.maps[d.target].level_to_full], atol=tol)
            np.testing.assert_allclose(lm.synthesize(a, b), m.synthesize(a, b, vertices=d.source_index), atol=tol)


def test_full_to_level_barycentrics_reproduce_full_vertices(small_model, pyramid):
    V = pyramid.V_mean
    for d in pyramid.levels:
        lmap = pyramid.maps[d.target]
        assert lmap.n_full == len(V) and lmap.n_level == d.n_vertices
        np.testing.assert_allclose(lmap.bary.sum(axis=1), 1.0, atol=1e-12)
        assert lmap.bary.min() >= 0
        back = lmap.to_full(d.V, d.F)
        err = np.linalg.norm(back - V, axis=1)
        np.testing.assert_allclose(err, lmap.distance, atol=1e-3)  # the interpolant is the closest point
        np.testing.assert_array_equal(back[lmap.level_to_full], V[lmap.level_to_full])  # kept: exact
        hd = surface_distance(V, small_model.faces, d.V, d.F).hausdorff
        assert err.max() <= hd + 1e-6
        assert err.mean() < 0.25 * hd
        # nearest level vertex is nearest indeed (spot check against brute force)
        sample = np.arange(0, len(V), 37)
        brute = np.argmin(np.linalg.norm(V[sample, None] - d.V[None], axis=2), axis=1)
        np.testing.assert_allclose(np.linalg.norm(V[sample] - d.V[lmap.nearest[sample]], axis=1),
                                   np.linalg.norm(V[sample] - d.V[brute], axis=1), atol=1e-9)
        np.testing.assert_array_equal(lmap.to_level(V), d.V)


def test_maps_between_levels(pyramid, tmp_path):
    maps = pyramid.maps
    fine, coarse = maps[LEVELS[0]], maps[LEVELS[2]]
    up = between(coarse, fine)  # nested: every coarse vertex is a fine vertex
    assert (up["vertex"] >= 0).all()
    np.testing.assert_array_equal(fine.level_to_full[up["vertex"]], coarse.level_to_full)
    down = between(fine, coarse)
    kept = down["vertex"] >= 0
    assert kept.sum() == coarse.n_level
    np.testing.assert_array_equal(down["distance"][kept], 0.0)
    path = save_between(tmp_path / "between.npz", maps)
    with np.load(path) as z:
        np.testing.assert_array_equal(z[f"{LEVELS[2]}_to_{LEVELS[0]}_vertex"], up["vertex"])
        assert len(z.files) == 5 * len(LEVELS) * (len(LEVELS) - 1)


def test_level_map_round_trip_and_bad_files(pyramid, tmp_path):
    m = pyramid.maps[LEVELS[1]]
    p = save_level_map(tmp_path / "maps.npz", m)
    r = load_level_map(p)
    for key in ("level_to_full", "face", "bary", "nearest", "distance", "nearest_distance"):
        np.testing.assert_array_equal(getattr(r, key), getattr(m, key))
    with pytest.raises(InputError, match="does not exist"):
        load_level_map(tmp_path / "absent.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="junk.npz"):
        load_level_map(tmp_path / "junk.npz")
    np.savez(tmp_path / "partial.npz", level_to_full=m.level_to_full)
    with pytest.raises(InputError, match="missing array"):
        load_level_map(tmp_path / "partial.npz")
    bad = {k: getattr(m, k) for k in ("level_to_full", "face", "bary", "nearest", "distance", "nearest_distance")}
    bad["level_to_full"] = bad["level_to_full"] + 10 ** 6
    np.savez(tmp_path / "range.npz", **bad, n_full=np.int64(m.n_full))
    with pytest.raises(InputError, match="outside"):
        load_level_map(tmp_path / "range.npz")
    with pytest.raises(InputError, match="rows"):
        m.to_full(np.zeros((3, 3)), np.zeros((1, 3), np.int64))
