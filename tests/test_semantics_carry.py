"""Semantics carried to a decimated level: a grid with every other row dropped."""

from __future__ import annotations

import numpy as np
import pytest
from semantics_fixtures import grid, grid_semantics

from femtools.errors import InputError
from femtools.semantics import carry_semantics
from femtools.semantics.paths import check_on_mesh, edge_graph, is_edge_path

NX, NY = 20, 21


def _level():
    """Drop the odd rows: full (i, j) survives for even j; odd rows collapse into the row below."""
    V, _ = grid(NX, NY)
    j, i = np.divmod(np.arange(NX * NY), NX)
    full_to_level = (j // 2) * NX + i
    level_to_full = np.flatnonzero(j % 2 == 0)
    Vl, Fl = grid(NX, NY // 2 + 1)
    Vl = Vl * [1.0, 2.0, 1.0]  # rows now 4 mm apart
    np.testing.assert_allclose(V[level_to_full], Vl)
    return V, full_to_level, level_to_full, Vl, Fl


def test_drop_every_other_row():
    sem = grid_semantics(NX, NY)
    V, f2l, l2f, Vl, Fl = _level()
    lev = carry_semantics(sem, f2l, l2f, Fl, level_V=Vl)
    assert lev.n_vertices == len(Vl)
    check_on_mesh(lev, Fl)
    # landmarks: kept vertices stay, removed ones move to the surviving vertex they collapsed into
    for v_full, v_lev in zip(sem.landmarks, lev.landmarks):
        assert np.linalg.norm(V[v_full] - Vl[v_lev]) <= 2.0 + 1e-9
        if (v_full // NX) % 2 == 0:
            assert l2f[v_lev] == v_full
    # contours: column k+1 from level row 1 to 9, duplicates after collapse removed
    for k, c in enumerate(lev.contours):
        np.testing.assert_array_equal(c, np.arange(1, 10) * NX + (k + 1))
    # regions and segments read at each level vertex's own full vertex
    np.testing.assert_array_equal(lev.upper_face_mask(), sem.upper_face_mask()[l2f])
    np.testing.assert_array_equal(lev.segment_labels, sem.segment_labels[l2f])
    assert lev.segment_weights.shape == (len(Vl), 2)
    assert lev.provenance["decimated_from"] == NX * NY


def test_resnaps_contours_to_level_edges():
    sem = grid_semantics(NX, NY)
    # full (2, 2) -> level (2, 1) then full (1, 4) -> level (1, 2): the anti-diagonal of a level
    # quad, not an edge of its triangulation (diagonals run (i, j)-(i+1, j+1)), so a vertex is inserted
    stair_ok = np.array([2 * NX + 2, 4 * NX + 1, 6 * NX + 1])
    sem = sem.replace(contours=(stair_ok,) + sem.contours[1:])
    _V, f2l, l2f, Vl, Fl = _level()
    lev = carry_semantics(sem, f2l, l2f, Fl)  # hop-count weights
    g = edge_graph(Fl, len(Vl))
    c = lev.contours[0]
    assert is_edge_path(g, c) and len(np.unique(c)) == len(c)
    assert c[0] == f2l[stair_ok[0]] and c[-1] == f2l[stair_ok[-1]] and len(c) == 4


def test_identity_and_moved_vertices():
    sem = grid_semantics(NX, NY)
    _V, F = grid(NX, NY)
    n = NX * NY
    same = carry_semantics(sem, np.arange(n), np.arange(n), F)
    np.testing.assert_array_equal(same.landmarks, sem.landmarks)
    np.testing.assert_array_equal(same.upper_face, sem.upper_face)
    for a, b in zip(same.contours, sem.contours):
        np.testing.assert_array_equal(a, b)
    # without level_to_full (positions moved), regions come through full_to_level
    _V, f2l, _l2f, Vl, Fl = _level()
    lev = carry_semantics(sem, f2l, None, Fl, level_V=Vl)
    np.testing.assert_array_equal(lev.upper_face, np.unique(f2l[sem.upper_face]))
    check_on_mesh(lev, Fl)


def test_bad_maps():
    sem = grid_semantics(NX, NY)
    _V, f2l, l2f, Vl, Fl = _level()
    with pytest.raises(InputError, match="full_to_level"):
        carry_semantics(sem, f2l[:-1], l2f, Fl)
    bad = l2f.copy()
    bad[0] = 1  # level vertex 0 claims full vertex 1, which full_to_level sends to level vertex 1
    with pytest.raises(InputError, match="maps disagree"):
        carry_semantics(sem, f2l, bad, Fl)
    squash = np.zeros_like(f2l)
    with pytest.raises(InputError, match="collapses to a single vertex"):
        carry_semantics(sem, squash, None, np.array([[0, 0, 0]]))


def test_inputs_not_mutated():
    from femtools.semantics.transfer import transfer_semantics

    sem = grid_semantics(NX, NY)
    V, f2l, l2f, Vl, Fl = _level()
    arrays = [V, f2l, l2f, Vl, Fl]
    copies = [a.copy() for a in arrays]
    for a in arrays:
        a.setflags(write=False)  # any in-place write would raise
    carry_semantics(sem, f2l, l2f, Fl, level_V=Vl)
    transfer_semantics(sem, V, V + 0.1, grid(NX, NY)[1])
    for a, c in zip(arrays, copies):
        np.testing.assert_array_equal(a, c)


def test_document_and_level_map_inputs():
    from types import SimpleNamespace

    from femtools.semantics import from_document, to_document

    sem = grid_semantics(NX, NY)
    _V, f2l, l2f, Vl, Fl = _level()
    want = carry_semantics(sem, f2l, l2f, Fl)
    # as the pyramid stage calls it: a parsed JSON document and its level map (nearest = full_to_level)
    doc = carry_semantics(to_document(sem), SimpleNamespace(nearest=f2l, level_to_full=l2f), l2f, Fl)
    got = from_document(doc)
    np.testing.assert_array_equal(got.landmarks, want.landmarks)
    for a, b in zip(got.contours, want.contours):
        np.testing.assert_array_equal(a, b)


def test_waypoints_straighten_a_collapsed_staircase():
    """A full-resolution staircase (right, up, right, up ...) carried with level geometry becomes
    the straight level diagonal; without geometry every mapped vertex is kept."""
    sem = grid_semantics(NX, NY)
    stair = [2 * NX + 1]
    for _ in range(6):
        stair += [stair[-1] + 1, stair[-1] + 1 + NX]
    sem = sem.replace(contours=(np.array(stair),) + sem.contours[1:])
    V, F = grid(NX, NY)
    n = NX * NY
    # level = full mesh here, so the only change is the re-snapping
    lev = carry_semantics(sem, np.arange(n), np.arange(n), F, level_V=V)
    c = lev.contours[0]
    assert c[0] == stair[0] and c[-1] == stair[-1]
    np.testing.assert_array_equal(np.diff(c), NX + 1)  # the mesh diagonal (i, j) -> (i+1, j+1)
    kept = carry_semantics(sem, np.arange(n), np.arange(n), F)
    np.testing.assert_array_equal(kept.contours[0], stair)
