"""The core rows a fit's terms gather (femtools.fitting.core_rows): CoreRows, core_subset, the caches."""

from __future__ import annotations

import gc
import weakref
from types import SimpleNamespace

import numpy as np
import pytest
from test_model_hosvd import small_tensor
from tolerances import synthesis_atol

from femtools.errors import InputError
from femtools.fitting.core_rows import CoreRows, core_subset, landmark_rows, model_rows
from femtools.model.bilinear import BuildOptions, build_bilinear


def _model():
    return build_bilinear(small_tensor(I=8, E=6, n=40), BuildOptions(id_dims=5, exp_dims=4))


@pytest.fixture(scope="module")
def model():
    return _model()


def test_core_rows_gather_the_models_rows_in_the_sets_order(model):
    rows = CoreRows(model, [7, 3, 7, 30, 3, 0])
    np.testing.assert_array_equal(rows.vertices, [7, 3, 30, 0])  # repeats dropped, first order kept
    assert rows.slabs.dtype == model.core.dtype and rows.slabs.flags.c_contiguous
    pos = rows.positions([0, 7, 30])
    np.testing.assert_array_equal(pos, [3, 0, 2])
    G = rows.gather(pos)
    assert G.dtype == np.float64 and G.flags.c_contiguous
    # the same values as the model's own gathering (widened, not recomputed): exactly equal
    np.testing.assert_array_equal(G.transpose(1, 2, 0), model.core_rows([0, 7, 30]))
    assert rows.gather(pos, np.float32).dtype == np.float32
    assert rows.positions([7, 1]) is None and rows.positions([model.n_vertices]) is None
    with pytest.raises(InputError):
        CoreRows(model, [model.n_vertices])


def test_core_rows_shape_is_the_synthesis_of_its_vertices(model):
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=model.id_dims), rng.normal(size=model.exp_dims)
    v = np.array([12, 5, 39, 20])
    rows = CoreRows(model, v)
    S = rows.shape(a, b)
    np.testing.assert_allclose(S, model.synthesize(a, b, vertices=v), rtol=0, atol=synthesis_atol(model, a, b))
    tol = synthesis_atol(model, a, b)
    np.testing.assert_allclose(rows.shape(a, b, upto=2), S[:2], rtol=0, atol=tol)  # a prefix synthesizes alone
    assert rows.shape(a, b, upto=2).shape == (2, 3)
    np.testing.assert_array_equal(rows.shape(a, b, [3, 1]), S[[3, 1]])
    np.testing.assert_allclose(rows.mean_shape, model.synthesize(model.mu_alpha, model.mu_beta, vertices=v),
                               rtol=0, atol=synthesis_atol(model, model.mu_alpha, model.mu_beta))


def test_core_subset_widens_small_sets_and_keeps_large_ones_in_the_core_dtype(model):
    v = np.array([4, 17, 2])
    small = core_subset(model, v)
    assert small.dtype == np.float64 and small.flags.c_contiguous
    np.testing.assert_array_equal(small, model.core_rows(v))
    large = core_subset(model, v, widen_below=2)
    assert large.dtype == model.core.dtype and large.flags.c_contiguous
    np.testing.assert_array_equal(large, model.core[:, :, (3 * v[:, None] + np.arange(3)).ravel()])
    with pytest.raises(InputError):
        core_subset(model, [model.n_vertices], widen_below=0)


def test_caches_hold_one_object_per_model_and_let_the_model_go():
    m = _model()
    sem = SimpleNamespace(landmarks=np.array([1, 2, 3]))
    every = model_rows(m)
    np.testing.assert_array_equal(every.vertices, np.arange(m.n_vertices))
    lm = landmark_rows(m, sem)
    assert model_rows(m) is every and landmark_rows(m, SimpleNamespace(landmarks=np.array([1, 2, 3]))) is lm
    other = landmark_rows(m, SimpleNamespace(landmarks=np.array([5, 6])))
    np.testing.assert_array_equal(other.vertices, [5, 6])
    assert landmark_rows(m, sem) is not lm  # new landmarks replaced the old ones' rows
    assert model_rows(m) is every           # and left every vertex's rows
    gone = weakref.ref(m)
    del m, every, lm, other
    gc.collect()
    assert gone() is None  # the cache does not keep a model alive
