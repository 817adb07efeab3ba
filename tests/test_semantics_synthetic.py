"""Semantics generated for the synthetic template: in plausible places, valid on the mesh."""

from __future__ import annotations

import numpy as np
from semantics_fixtures import synthetic, template

from femtools.semantics import CONTOUR_NAMES, INNER49_NAMES
from femtools.semantics.paths import check_on_mesh, edge_graph, is_edge_path
from femtools.semantics.synthetic import INNER49_CANONICAL, UPPER_FACE_FRONT_Y, synthetic_semantics
from femtools.synth.head import EYE_X, EYE_Y, MOUTH_HALF_WIDTH, MOUTH_Y
from femtools.synth.semantics import EYE_HALF_AXES


def _boundary_vertices(F):
    import igl

    return np.unique(np.concatenate([np.asarray(l) for l in igl.boundary_loop_all(F)]))


def test_landmarks_unique_on_surface_near_targets():
    t, sem = template(), synthetic()
    F = t.triangles()
    check_on_mesh(sem, F)
    assert len(np.unique(sem.landmarks)) == 49
    C = t.canonical[sem.landmarks]
    assert np.all(C[:, 2] > 20.0)  # all on the face front
    target = np.array([INNER49_CANONICAL[n] for n in INNER49_NAMES])
    err = np.hypot(*(C[:, :2] - target).T)
    # the 1.5K template has ~4-5 mm edges on the face; nearest vertices lie within an edge
    assert err.max() < 6.0, dict(zip(INNER49_NAMES, err.round(1)))


def test_eye_and_mouth_landmarks_on_their_openings():
    t, sem = template(), synthetic()
    boundary = set(_boundary_vertices(t.triangles()).tolist())
    a, b = EYE_HALF_AXES
    for name, v in zip(INNER49_NAMES, sem.landmarks):
        x, y, _ = t.canonical[v]
        if "_eye_" in name:
            assert v in boundary, name
            r = np.hypot((abs(x) - EYE_X) / a, (y - EYE_Y) / b)
            # on the lid margin (the cut of a coarse grid's cells can reach inside the ellipse at the corners)
            assert 0.5 < r < 1.6, (name, r)
            assert np.sign(x) == (1 if name.startswith("left") else -1)
        elif "lip" in name or name.startswith("mouth"):
            assert abs(x) < MOUTH_HALF_WIDTH + 4 and abs(y - MOUTH_Y) < 12, name
            assert (v in boundary) == ("_inner" in name), name
            if "_inner" in name:
                assert (y > MOUTH_Y) == name.startswith("upper"), name


def test_upper_face_excludes_mouth_and_jaw():
    t, sem = template(), synthetic()
    C = t.canonical
    up = sem.upper_face_mask()
    assert C[up, 1].min() > UPPER_FACE_FRONT_Y
    mouth_region = (np.abs(C[:, 0]) < 40) & (C[:, 1] < -45) & (C[:, 2] > 20)
    chin = (C[:, 1] < -80)
    # the mandible: its body beside and below the mouth, the ramus rising in front of the ear
    jaw = ((np.abs(C[:, 0]) > 45) & (C[:, 1] < -45)) | ((np.abs(np.degrees(t.theta)) >= 80) & (C[:, 1] < -25))
    assert not np.any(up & (mouth_region | chin | jaw))
    for name in ("nose_tip", "right_eye_outer", "left_brow_mid", "subnasale"):
        assert up[sem.landmark(name)], name
    for name in ("upper_lip_top", "mouth_left_corner", "lower_lip_bottom"):
        assert not up[sem.landmark(name)], name
    assert 0.3 < up.mean() < 0.75


def test_contours_ordered_connected_symmetric():
    t, sem = template(), synthetic()
    F = t.triangles()
    graph = edge_graph(F, t.n_vertices)
    th, C = np.degrees(t.theta), t.canonical
    for k, (name, c) in enumerate(zip(CONTOUR_NAMES, sem.contours)):
        assert len(c) >= 4 and is_edge_path(graph, c), name
        assert len(np.unique(c)) == len(c)
        # front to back: the first vertex faces forward more than the last
        assert C[c[0], 2] > C[c[-1], 2] + 20.0, name
        if k < 8:
            assert np.all(th[c] < 1.0), name  # subject's right half (-x)
        elif k > 8:
            assert np.all(th[c] > -1.0), name
    # contour k on the right mirrors contour 16 - k on the left
    for k in range(8):
        a, b = C[sem.contours[k]], C[sem.contours[16 - k]]
        assert abs(a[0, 0] + b[0, 0]) < 8 and abs(a[0, 1] - b[0, 1]) < 8
        assert abs(a[-1, 0] + b[-1, 0]) < 8 and abs(a[-1, 1] - b[-1, 1]) < 8
    # 1 and 17 run across the cheek towards the ear, 9 down under the chin
    assert np.ptp(C[sem.contours[0], 1]) < 15 and abs(C[sem.contours[0][-1], 0]) > 60
    chin = C[sem.contours[8]]
    assert np.all(np.abs(chin[:, 0]) < 3) and chin[0, 1] > chin[-1, 1] + 30


def test_deterministic_and_follows_given_faces():
    t = template()
    a, b = synthetic_semantics(t), synthetic_semantics(t)
    np.testing.assert_array_equal(a.landmarks, b.landmarks)
    # the other diagonal of every quad: contours must follow these edges instead
    q = np.asarray(t.quads)
    F2 = np.concatenate([q[:, [0, 1, 3]], q[:, [1, 2, 3]]])
    s2 = synthetic_semantics(t, F2)
    check_on_mesh(s2, F2)
    assert s2.segment_labels is not None and synthetic_semantics(t, segments=False).segment_labels is None


def test_scales_with_resolution():
    fine, coarse = template(4000), template()
    s_f, s_c = synthetic(4000), synthetic()
    d = np.hypot(*(fine.canonical[s_f.landmarks, :2] - coarse.canonical[s_c.landmarks, :2]).T)
    assert np.median(d) < 2.5 and d.max() < 7.0
