"""Segment transfer: binary labels right well inside each region, smooth weights summing to 1."""

import dataclasses

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.transfer import correspondence_map, heat_smooth, transfer_segments
from tests import transfer_fixtures as tf


@pytest.fixture(scope="module")
def setup():
    donor, _ = tf.make_donor()
    V, F = tf.model_mesh(donor.shape_mean)
    return donor, V, F, correspondence_map(V, donor.shape_mean, donor.F)


def _truth(V):
    lab = np.where(V[:, 0] < 70.0, 0, np.where(V[:, 0] < 140.0, 1, 2))
    lab[(V[:, 0] > 150) & (V[:, 1] > 120)] = -1
    # distance (mm, in xy) to the nearest region border
    d = np.min(np.abs(V[:, :1] - np.array([70.0, 140.0])), axis=1)
    corner = (V[:, 0] > 140) & (V[:, 1] > 100)
    d[corner] = np.minimum(d[corner], np.minimum(np.abs(V[corner, 0] - 150), np.abs(V[corner, 1] - 120)))
    return lab, d


@pytest.mark.parametrize("rule", ["face", "nearest"])
def test_labels_inside_regions(setup, rule):
    donor, V, F, cmap = setup
    s = transfer_segments(cmap, donor, V, F, label_rule=rule)
    assert s.names == ("nose", "eyes", "mouth") and s.labels.dtype == np.int8
    lab, d = _truth(V)
    inside = d > 2 * tf.H_DONOR
    assert inside.sum() > 0.7 * len(V)
    np.testing.assert_array_equal(s.labels[inside], lab[inside])
    assert set(np.unique(s.labels)) == {-1, 0, 1, 2}
    labels, weights = s  # the contract's tuple form
    assert labels is s.labels and weights is s.weights


def test_weights_sum_to_one_and_are_smooth(setup):
    donor, V, F, cmap = setup
    s = transfer_segments(cmap, donor, V, F, smoothing_steps=3, smoothing_time=4.0)
    W = s.weights
    assert W.shape == (len(V), 3) and (W >= 0).all()
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-12)
    E = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    jump = np.abs(W[E[:, 0]] - W[E[:, 1]]).max(axis=1)
    raw = transfer_segments(cmap, donor, V, F, smoothing_steps=0)
    raw_jump = np.abs(raw.weights[E[:, 0]] - raw.weights[E[:, 1]]).max(axis=1)
    assert raw_jump.max() > 0.9  # unsmoothed: hard borders
    assert jump.max() < 0.35 and jump.max() < 0.4 * raw_jump.max()
    lab, d = _truth(V)
    h = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean()
    sigma = np.sqrt(2 * 3 * 4.0) * h  # the documented blur width
    deep = (d > 1.5 * sigma) & (lab >= 0)
    assert deep.sum() > 50
    assert (W[deep, lab[deep]] > 0.9).all()  # far from borders the weights stay decisive
    # more smoothing -> smaller jumps
    more = transfer_segments(cmap, donor, V, F, smoothing_steps=6, smoothing_time=8.0).weights
    assert np.abs(more[E[:, 0]] - more[E[:, 1]]).max() < jump.max()


def test_heat_smooth_preserves_mass_and_constants(setup):
    _, V, F, _ = setup
    import igl

    rng = np.random.default_rng(0)
    u = rng.uniform(size=(len(V), 2))
    m = igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
    s = heat_smooth(V, F, u, steps=2, time=3.0)
    np.testing.assert_allclose(m @ s, m @ u, rtol=1e-9)  # zero-flux boundary: heat is conserved
    np.testing.assert_allclose(heat_smooth(V, F, np.ones((len(V), 1))), 1.0, atol=1e-10)
    assert s.std() < u.std()
    np.testing.assert_array_equal(heat_smooth(V, F, u, steps=0), u)
    with pytest.raises(InputError):
        heat_smooth(V, F, u, steps=-1)


def test_donor_without_segments_is_a_clear_error(setup):
    donor, V, F, cmap = setup
    bare = dataclasses.replace(donor, segments=None, segment_names=(), source={"path": "bare.mat"})
    with pytest.raises(InputError, match=r"bare.mat: donor has no segmentation"):
        transfer_segments(cmap, bare, V, F)


def test_bad_inputs(setup, donor):
    d, V, F, cmap = setup
    with pytest.raises(InputError, match="label_rule"):
        transfer_segments(cmap, d, V, F, label_rule="vote")
    with pytest.raises(InputError, match="correspondence map refers to"):
        transfer_segments(cmap, donor, V, F)  # the 6-vertex conftest donor
    with pytest.raises(InputError, match="model mesh"):
        transfer_segments(cmap, d, V[:-5], F[:10])
