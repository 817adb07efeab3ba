"""The silhouette rule of femtools.fitting.contours on a sphere, whose outline is known exactly.

A sphere of radius r seen from a camera centre at distance D from its centre has its outline
where the angle gamma between the surface point and the direction to the camera satisfies
cos(gamma) = r / D. Contour lines are laid on it like the face's: 8 lines on the subject's right
(model -x, longitudes going from the front towards the back), their 8 mirror images on the
left, and a chin line down the front meridian.
"""

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.fitting.contours import ContourSelector
from femtools.geometry.camera import Camera, Pose
from femtools.geometry.silhouette import grazing_cosines, silhouette_vertices

R_SPHERE = 80.0
DIST = 600.0
STEP = 5.0  # grid step in degrees
LATS = np.arange(-85.0, 85.0 + 1e-9, STEP)
LONS = np.arange(-180.0, 180.0, STEP)


def sphere():
    """UV sphere (model axes: +y up, +z front) on a 5-degree grid with poles; CCW outside."""
    la, lo = np.meshgrid(np.radians(LATS), np.radians(LONS), indexing="ij")
    P = np.stack([np.cos(la) * np.sin(lo), np.sin(la), np.cos(la) * np.cos(lo)], axis=-1).reshape(-1, 3)
    V = np.vstack([P, [[0, -1, 0], [0, 1, 0]]]) * R_SPHERE
    nl, no = len(LATS), len(LONS)
    idx = np.arange(nl * no).reshape(nl, no)
    south, north = nl * no, nl * no + 1
    F = []
    for i in range(nl - 1):
        for j in range(no):
            a, b = idx[i, j], idx[i, (j + 1) % no]
            c, d = idx[i + 1, (j + 1) % no], idx[i + 1, j]
            # longitude grows towards +x at the front, latitude upwards: (a, b, c) is CCW outside
            F += [[a, b, c], [a, c, d]]
    for j in range(no):
        F.append([south, idx[0, (j + 1) % no], idx[0, j]])
        F.append([north, idx[-1, j], idx[-1, (j + 1) % no]])
    return V, np.array(F, dtype=np.int64)


def vid(lat, lon):
    i = int(round((lat - LATS[0]) / STEP))
    j = int(round((lon - LONS[0]) / STEP)) % len(LONS)
    return i * len(LONS) + j


def lines(lon_end=170.0):
    """17 lines: 0-7 right (lon -5 -> -lon_end), 8 chin (lat -50 -> -85), 9-16 left mirrored."""
    lats = [30.0 - 10.0 * k for k in range(8)]
    right = [np.array([vid(la, -lon) for lon in np.arange(5.0, lon_end + 1e-9, STEP)]) for la in lats]
    left = [np.array([vid(la, lon) for lon in np.arange(5.0, lon_end + 1e-9, STEP)]) for la in lats][::-1]
    chin = np.array([vid(la, 0.0) for la in np.arange(-50.0, -85.0 - 1e-9, -STEP)])
    return right + [chin] + left


def pose_at(yaw_deg):
    y = np.radians(yaw_deg)
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    facing = Pose.facing_camera(DIST)
    return Pose(facing.R @ Ry, facing.t)


def analytic(V, pose):
    """cos(gamma) of every vertex and the outline's cos(gamma*) = r / |c|."""
    c = pose.inverse().t  # camera centre in model coordinates
    u = c / np.linalg.norm(c)
    return V @ u / R_SPHERE, R_SPHERE / np.linalg.norm(c)


def check_line(k, line, pick, V, pose):
    cosg, cos_star = analytic(V, pose)
    gamma = np.degrees(np.arccos(np.clip(cosg[line], -1, 1)))
    g_star = np.degrees(np.arccos(cos_star))
    assert pick != -1, k
    if gamma.max() > g_star and gamma.min() < g_star:
        # the line crosses the outline: the pick is within one grid step of it
        assert abs(np.degrees(np.arccos(cosg[pick])) - g_star) <= STEP + 1e-6, k
    else:
        # the whole line faces the camera: the pick is its outermost (last) vertex
        assert gamma.max() < g_star
        assert pick == line[-1], k


@pytest.mark.parametrize("yaw", [-60.0, -30.0, 0.0, 30.0, 60.0])
def test_silhouette_on_a_sphere_analytic_visibility(yaw):
    V, F = sphere()
    pose = pose_at(yaw)
    Vc = pose.apply(V)
    N = pose.rotate(V / R_SPHERE)
    visible = grazing_cosines(Vc, N) < 0  # a convex closed surface: visible = facing the camera
    L = lines()
    picks = silhouette_vertices(Vc, N, visible, L)
    assert picks.shape == (17,) and picks.dtype == np.int64
    for k, (line, p) in enumerate(zip(L, picks)):
        assert p in line
        check_line(k, line, p, V, pose)
    # left and right never exchanged: right lines pick model x < 0 and lie left in the image
    assert (V[picks[:8], 0] < 0).all() and (V[picks[9:], 0] > 0).all()
    uv = Camera.kinect_v1().project(Vc[picks])
    for k in range(8):
        assert uv[k, 0] < uv[16 - k, 0], (yaw, k)
    # mirror symmetry: yaw -> -yaw swaps the sides
    mirror = silhouette_vertices(pose_at(-yaw).apply(V), pose_at(-yaw).rotate(V / R_SPHERE),
                                 grazing_cosines(pose_at(-yaw).apply(V), pose_at(-yaw).rotate(V / R_SPHERE)) < 0, L)
    np.testing.assert_allclose(V[mirror[::-1]] * [-1, 1, 1], V[picks], atol=1e-9)


@pytest.mark.parametrize("yaw", [0.0, 30.0, 60.0])
def test_silhouette_with_renderer_visibility(yaw):
    from femtools.geometry.raycast import Renderer

    V, F = sphere()
    pose = pose_at(yaw)
    r = Renderer(Camera.kinect_v1(), F)
    visible = r.visible_vertices(V, pose)
    normals = r.cast(V, pose).vertex_normals
    L = lines()
    picks = silhouette_vertices(pose.apply(V), normals, visible, L)
    for k, (line, p) in enumerate(zip(L, picks)):
        check_line(k, line, p, V, pose)
    assert (V[picks[:8], 0] < 0).all() and (V[picks[9:], 0] > 0).all()


def test_outermost_fallback_when_the_line_ends_before_the_outline():
    V, _ = sphere()
    pose = pose_at(60.0)  # the subject's right side turns towards the camera
    Vc, N = pose.apply(V), pose.rotate(V / R_SPHERE)
    L = lines(lon_end=60.0)  # short lines: the right ones end facing the camera
    picks = silhouette_vertices(Vc, N, grazing_cosines(Vc, N) < 0, L)
    d = grazing_cosines(Vc, N)
    for k in range(8):
        assert picks[k] == L[k][-1]          # outermost along the line ...
        assert np.abs(d[L[k]]).min() > 0.25  # ... as no vertex is near grazing
        assert picks[k] != L[k][np.argmin(np.abs(d[L[k]]))]
    for k in range(9, 17):  # the left lines still cross the outline
        check_line(k, L[k], picks[k], V, pose)


def test_invisible_line_and_back_facing_vertices_give_minus_one():
    V, _ = sphere()
    pose = pose_at(0.0)
    Vc, N = pose.apply(V), pose.rotate(V / R_SPHERE)
    L = lines()
    visible = np.ones(len(V), bool)  # "visible" even behind (an open mesh seen from inside)
    back = [np.array([vid(0.0, lon) for lon in (150.0, 160.0, 170.0)])]  # all facing away
    assert silhouette_vertices(Vc, N, visible, back)[0] == -1
    visible[L[3]] = False
    picks = silhouette_vertices(Vc, N, visible, L)
    assert picks[3] == -1 and (picks[np.arange(17) != 3] >= 0).all()
    # visible back-facing vertices beyond the outline (d > grazing_cos) are never picked
    d = grazing_cosines(Vc, N)
    assert (d[picks[np.arange(17) != 3]] <= 0.25).all()
    for k in set(range(17)) - {3}:
        check_line(k, L[k], picks[k], V, pose)


def test_bad_input():
    V, _ = sphere()
    N = V / R_SPHERE
    vis = np.ones(len(V), bool)
    with pytest.raises(InputError, match="normals_cam"):
        silhouette_vertices(V + [0, 0, DIST], N[:-1], vis, lines())
    with pytest.raises(InputError, match="visible"):
        silhouette_vertices(V + [0, 0, DIST], N, vis.astype(int), lines())
    with pytest.raises(InputError, match="contours"):
        silhouette_vertices(V + [0, 0, DIST], N, vis, [np.array([0, len(V)])])
    with pytest.raises(InputError, match="grazing_cos"):
        silhouette_vertices(V + [0, 0, DIST], N, vis, lines(), grazing_cos=1.5)


def test_inputs_are_not_mutated():
    V, _ = sphere()
    pose = pose_at(30.0)
    Vc, N = pose.apply(V), pose.rotate(V / R_SPHERE)
    vis = grazing_cosines(Vc, N) < 0
    L = lines()
    before = [a.copy() for a in (Vc, N, vis)] + [c.copy() for c in L]
    silhouette_vertices(Vc, N, vis, L)
    for a, b in zip([Vc, N, vis] + L, before):
        np.testing.assert_array_equal(a, b)


class _SphereModel:
    """A "bilinear model" of one identity and one expression whose shape is the sphere (S = V)."""

    def __init__(self, V, F):
        self.core = V.reshape(1, 1, -1).astype(np.float32)
        self.id_dims = self.exp_dims = 1
        self.mu_alpha = self.mu_beta = np.ones(1)
        self.n_vertices = len(V)
        self.faces = F


@pytest.mark.parametrize("yaw", [-60.0, 0.0, 30.0, 60.0])
def test_selector_is_the_rule_from_the_parameters(yaw):
    """ContourSelector (the core rows of the lines' one-ring, its own area-weighted normals) gives
    silhouette_vertices' picks with the renderer's visibility and normals; on a convex closed
    surface its back-face visibility is the ray cast's."""
    from femtools.geometry.raycast import Renderer

    V, F = sphere()
    pose = pose_at(yaw)
    r = Renderer(Camera.kinect_v1(), F)
    visible = r.visible_vertices(V, pose)
    want = silhouette_vertices(pose.apply(V), r.cast(V, pose).vertex_normals, visible, lines())
    sel = ContourSelector(_SphereModel(V, F), lines())
    assert sel.ring.size < len(V) and np.isin(sel.line_vertices, sel.ring).all()
    one = np.ones(1)
    np.testing.assert_array_equal(sel.select(one, one, pose.R, pose.t, visibility="raycast", visible=visible), want)
    np.testing.assert_array_equal(sel.select(one, one, pose.R, pose.t), want)
    assert sel.on_lines(want) and not sel.on_lines(want[::-1])
    with pytest.raises(InputError, match="visible"):
        sel.select(one, one, pose.R, pose.t, visibility="raycast")
    with pytest.raises(InputError, match="visibility"):
        sel.select(one, one, pose.R, pose.t, visibility="zbuffer")


def test_backface_visibility_hides_what_faces_the_camera_again_along_a_line():
    """A line that runs over the outline and on round the back sees nothing past its first hidden vertex."""
    V, F = sphere()
    pose = pose_at(0.0)
    # the equator from the front round the right side and on to the front of the left side
    line = [np.array([vid(0.0, lon) for lon in np.arange(-5.0, -355.0, -STEP)])]
    sel = ContourSelector(_SphereModel(V, F), line)
    pick = sel.select(np.ones(1), np.ones(1), pose.R, pose.t)[0]
    cosg, cos_star = analytic(V, pose)
    assert abs(np.degrees(np.arccos(cosg[pick])) - np.degrees(np.arccos(cos_star))) <= STEP + 1e-6
    assert V[pick, 0] < 0  # on the right, where the line first crosses the outline
