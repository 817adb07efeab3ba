"""Transfer of semantics from a reference mesh through registration."""

from __future__ import annotations

import numpy as np
import pytest
from semantics_fixtures import synthetic, template

from femtools.errors import InputError
from femtools.semantics.paths import check_on_mesh
from femtools.semantics.transfer import distinct_nearest, transfer_semantics, transfer_through_map


def _rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return q * np.sign(np.linalg.det(q))


def _assert_same(a, b):
    np.testing.assert_array_equal(a.landmarks, b.landmarks)
    np.testing.assert_array_equal(a.upper_face, b.upper_face)
    for x, y in zip(a.contours, b.contours):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.segment_labels, b.segment_labels)


def test_rigidly_moved_self_comes_back_identical():
    from femtools.solvers.rigid import umeyama

    t, sem = template(), synthetic()
    V = t.canonical
    R, tr = _rotation(0), np.array([12.0, -40.0, 7.5])
    V_ref = V @ R.T + tr
    # registration recovers the motion; the model is then expressed in the reference frame
    T = umeyama(V, V_ref)
    out = transfer_semantics(sem, V_ref, T.apply(V), t.triangles())
    assert out.source == "transferred"
    _assert_same(out, sem)


def test_through_correspondence_map_identical():
    from femtools.transfer.correspondence import correspondence_map

    t, sem = template(), synthetic()
    V, F = t.canonical, t.triangles()
    cmap = correspondence_map(V, V, F)
    out = transfer_through_map(sem, V, cmap, F)
    _assert_same(out, sem)
    with pytest.raises(InputError, match="reference vertices"):
        transfer_through_map(sem, V[:-1], cmap, F)


def test_fine_to_coarse_close_to_own_semantics():
    fine, coarse = template(4000), template()
    ref, own = synthetic(4000), synthetic()
    out = transfer_semantics(ref, fine.canonical, coarse.canonical, coarse.triangles())
    check_on_mesh(out, coarse.triangles())
    assert len(np.unique(out.landmarks)) == 49
    d = np.linalg.norm(coarse.canonical[out.landmarks] - coarse.canonical[own.landmarks], axis=1)
    # at most one edge of the coarse grid apart (up to ~9 mm on the 1.5K template's brows)
    assert np.median(d) < 3.0 and d.max() < 10.0
    up_o, up_t = out.upper_face_mask(), own.upper_face_mask()
    assert (up_o != up_t).mean() < 0.03
    # contours keep their ends (within an edge or two of the model's own)
    for a, b in zip(out.contours, own.contours):
        assert np.linalg.norm(coarse.canonical[a[0]] - coarse.canonical[b[0]]) < 10
        assert np.linalg.norm(coarse.canonical[a[-1]] - coarse.canonical[b[-1]]) < 10


def test_distinct_nearest_resolves_collisions():
    V = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], dtype=float)
    P = np.array([[0.9, 0, 0], [1.1, 0, 0], [2.9, 0, 0]])
    idx = distinct_nearest(P, V)
    assert idx[2] == 3 and set(idx[:2].tolist()) in ({0, 1}, {1, 2})  # both cost 0.82
    np.testing.assert_array_equal(distinct_nearest(P[[0, 2]], V), [1, 3])
    assert distinct_nearest(P[:1], V, candidates=np.array([2, 3]))[0] == 2


def test_bad_reference_arrays():
    t, sem = template(), synthetic()
    with pytest.raises(InputError, match="reference vertices"):
        transfer_semantics(sem, t.canonical[:10], t.canonical, t.triangles())
    bad = t.canonical.copy()
    bad[0] = np.nan
    with pytest.raises(InputError, match="finite"):
        transfer_semantics(sem, t.canonical, bad, t.triangles())
