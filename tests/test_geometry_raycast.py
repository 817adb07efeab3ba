"""Ray-cast renderer against analytic truth: planes, a sphere, barycentrics, SH shading, visibility."""

from __future__ import annotations

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.geometry import sh
from femtools.geometry.camera import Camera, Pose
from femtools.geometry.raycast import Renderer, render

RADIUS = 60.0
DIST = 700.0


def _rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@pytest.fixture(scope="module")
def sphere():
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_icosahedron(radius=1.0).subdivide_midpoint(4)
    V = np.asarray(m.vertices, dtype=np.float64)
    V = RADIUS * V / np.linalg.norm(V, axis=1, keepdims=True)
    F = np.asarray(m.triangles, dtype=np.int64)
    # every face plane is inside the sphere by at most this much (inscribed polyhedron)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert (np.einsum("ij,ij->i", n, V[F[:, 0]]) > 0).all()  # outward (CCW)
    sagitta = RADIUS - np.einsum("ij,ij->i", n, V[F[:, 0]]).min()
    return V, F, sagitta


def _square(half, z=0.0):
    # CCW seen from +z (model axes: towards the viewer)
    V = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return V, np.array([[0, 1, 2], [0, 2, 3]])


CAM = Camera(fx=500.0, fy=500.0, cx=79.5, cy=59.5, width=160, height=120)


@pytest.mark.parametrize("ulps", [0, -1, 1])
def test_plane_facing_camera_exact(ulps, monkeypatch):
    if ulps:
        # Embree's float32 t_hit on another CPU: its reciprocal is an rcpps estimate plus a Newton
        # step, whose tables differ between Intel and AMD and between SSE, AVX2 and AVX-512
        cast = Renderer._cast

        def other_cpu(self, rays):
            hit = cast(self, rays)
            t = hit["t_hit"]
            hit["t_hit"] = np.where(np.isfinite(t), np.nextafter(t, np.float32(ulps * np.inf)), t).astype(np.float32)
            return hit

        monkeypatch.setattr(Renderer, "_cast", other_cpu)
    V, F = _square(100.0)
    out = Renderer(CAM, F).cast(V, Pose.facing_camera(1000.0))
    # the square spans u, v in cx +- 50 px: edges at half-integers, so exactly 100 columns
    mask = np.zeros(CAM.shape, bool)
    mask[10:110, 30:130] = True
    np.testing.assert_array_equal(out.mask, mask)
    # the rays start 1 mm in front of the plane: t_hit ~1 mm in float32 is good to a few ulps
    # (1.2e-7 mm each); 1e-5 mm states that, 100 times below the renderer's 1e-3 mm needs
    np.testing.assert_allclose(out.depth[mask], 1000.0, rtol=0, atol=1e-5)
    assert np.isnan(out.depth[~mask]).all()
    assert (out.face[~mask] == -1).all() and set(np.unique(out.face[mask])) == {0, 1}
    # model +z (towards the viewer) is camera -z: the plane faces the camera
    np.testing.assert_allclose(out.normal[mask], [[0, 0, -1]] * mask.sum(), atol=1e-12)
    np.testing.assert_allclose(out.face_normal[mask], [[0, 0, -1]] * mask.sum(), atol=1e-12)
    assert (out.normal[~mask] == 0).all()
    np.testing.assert_allclose(out.bary[mask].sum(axis=1), 1.0, atol=1e-6)


def test_tilted_plane_depth_is_z_not_ray_length():
    # camera-frame plane z = D + k y: the ray through (u, v) meets it at z = D / (1 - k (v-cy)/fy)
    D, k = 900.0, 0.4
    half = 400.0
    V = np.array([[-half, -half, D - k * half], [half, -half, D - k * half],
                  [half, half, D + k * half], [-half, half, D + k * half]])
    F = np.array([[0, 2, 1], [0, 3, 2]])  # CCW seen from the camera
    out = Renderer(CAM, F).cast(V)
    assert out.mask.all()
    v = np.arange(CAM.height, dtype=float)[:, None]
    u = np.arange(CAM.width, dtype=float)[None, :]
    z = D / (1 - k * (v - CAM.cy) / CAM.fy) + 0 * u
    np.testing.assert_allclose(out.depth, z, rtol=2e-6)
    expected_n = np.array([0.0, k, -1.0]) / np.hypot(k, 1.0)
    np.testing.assert_allclose(out.face_normal.reshape(-1, 3), np.tile(expected_n, (z.size, 1)),
                               atol=1e-9)
    # points() lies on the plane
    P = out.points
    np.testing.assert_allclose(P[..., 2], D + k * P[..., 1], rtol=2e-6)


def test_sphere_depth_and_silhouette(sphere):
    V, F, sagitta = sphere
    cam = Camera(fx=525.0, fy=525.0, cx=99.5, cy=79.5, width=200, height=160)
    out = Renderer(cam, F).cast(V, Pose.facing_camera(DIST))
    # the centre pixel of a 200x160 image with cx = 99.5 lies between pixels: use the 4 nearest
    centre = out.depth[79:81, 99:101]
    assert np.isfinite(centre).all()
    assert (centre >= DIST - RADIUS - 1e-3).all() and (centre <= DIST - RADIUS + sagitta).all()
    # the silhouette of a sphere on the optical axis is a circle of radius f r / sqrt(D^2 - r^2)
    r_px = cam.fx * RADIUS / np.sqrt(DIST**2 - RADIUS**2)
    v, u = np.nonzero(out.mask)
    rho = np.hypot(u - cam.cx, v - cam.cy)
    assert rho.max() <= r_px + 1.0
    v0, u0 = np.nonzero(~out.mask)
    assert np.hypot(u0 - cam.cx, v0 - cam.cy).min() >= r_px - 1.0
    assert abs(np.sqrt(out.mask.sum() / np.pi) - r_px) < 1.0
    # normal map: the analytic sphere normal at the hit point, in camera axes
    P = out.points[out.mask]
    n_true = (P - [0, 0, DIST]) / RADIUS
    n_true /= np.linalg.norm(n_true, axis=1, keepdims=True)
    assert np.einsum("ij,ij->i", out.normal[out.mask], n_true).min() > np.cos(np.radians(1.5))
    assert np.einsum("ij,ij->i", out.face_normal[out.mask], n_true).min() > np.cos(np.radians(3))


def test_vertex_normals_match_the_geometry_core(sphere):
    from femtools.geometry.surface import vertex_normals

    V, F, _ = sphere
    rng = np.random.default_rng(3)
    Vn = V * rng.uniform(0.8, 1.2, size=(len(V), 1))  # uneven areas: the weighting matters
    pose = Pose(_rotation(rng), np.array([0.0, 0.0, DIST]))
    out = Renderer(CAM, F).cast(Vn, pose)
    np.testing.assert_allclose(out.vertex_normals, vertex_normals(Vn, F) @ pose.R.T, atol=1e-12)


def test_barycentrics_reproduce_hit_point(sphere):
    V, F, _ = sphere
    rng = np.random.default_rng(7)
    pose = Pose(_rotation(rng), np.array([15.0, -10.0, DIST]))
    r = Renderer(CAM, F)
    out = r.cast(V, pose)
    mask = out.mask
    assert mask.sum() > 1000
    P = pose.apply(V)
    f = out.face[mask]
    np.testing.assert_array_equal(out.hit_points, out.points[mask])  # hit list in mask order
    np.testing.assert_array_equal(out.hit_face, f)
    interp = np.einsum("kj,kjd->kd", out.bary[mask], P[F[f]])
    hit = out.points[mask]
    err = np.linalg.norm(interp - hit, axis=1) / np.linalg.norm(hit, axis=1)
    assert err.max() < 1e-6
    assert out.bary[mask].min() > -1e-6
    np.testing.assert_allclose(out.bary[mask].sum(axis=1), 1.0, atol=1e-6)
    # the scene lives in the model frame; the same mesh posed by hand gives the same image
    out_cam = Renderer(CAM, F).cast(P)
    np.testing.assert_array_equal(out_cam.mask, mask)
    agree = out_cam.face[mask] == f
    assert agree.mean() > 0.99  # float32 scenes in two frames may differ on triangle edges
    np.testing.assert_allclose(out_cam.depth[mask], out.depth[mask], rtol=1e-6)
    np.testing.assert_allclose(out_cam.normal[mask][agree], out.normal[mask][agree], atol=1e-5)


def test_crop_is_exact_and_scene_is_cached(sphere):
    from femtools.geometry import raycast

    V, F, _ = sphere
    pose = Pose.facing_camera(DIST)
    raycast._SCENES.clear()  # other tests cast the same sphere
    r_crop, r_full = Renderer(CAM, F), Renderer(CAM, F, crop=False)
    a, b = r_crop.cast(V, pose), r_full.cast(V, pose)
    assert a.timings["n_rays"] < b.timings["n_rays"] == CAM.width * CAM.height
    for name in ("face", "bary", "depth", "normal", "face_normal"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.timings["build_ms"] > 0
    # another renderer of the same faces takes the scene built for the same vertices, any camera
    assert b.timings["build_ms"] == 0.0
    assert Renderer(Camera.kinect_v1(), F).cast(V, pose).timings["build_ms"] == 0.0
    one = render(CAM, V, F, pose)  # the one-shot function is the same cast
    np.testing.assert_array_equal(one.face, a.face)
    assert one.color is None
    # a new pose of the same shape reuses the scene; a new shape rebuilds it
    c = r_crop.cast(V, Pose(np.eye(3), [0, 0, DIST]))
    assert c.timings["build_ms"] == 0.0
    d = r_crop.cast(V * 1.01, pose)
    assert d.timings["build_ms"] > 0 and d.mask.sum() > a.mask.sum()


@pytest.mark.parametrize("order", [1, 2])
def test_sh_shading_of_a_sphere_matches_analytic_irradiance(sphere, order):
    V, F, _ = sphere
    cam = Camera(fx=525.0, fy=525.0, cx=99.5, cy=79.5, width=200, height=160)
    albedo = np.array([0.8, 0.6, 0.5])
    ambient, strength = np.array([0.25, 0.2, 0.3]), np.array([0.6, 0.7, 0.5])
    d = np.array([0.4, -0.6, -0.7])
    d /= np.linalg.norm(d)
    coeffs = sh.ambient_directional(ambient, d, strength, order)
    out = Renderer(cam, F).render(V, Pose.facing_camera(DIST), albedo=np.tile(albedo, (len(V), 1)),
                                  coeffs=coeffs, background=[0.0, 0.0, 1.0])
    mask = out.mask
    np.testing.assert_array_equal(out.color[~mask], [[0, 0, 1]] * (~mask).sum())
    n = (out.points[mask] - [0, 0, DIST]) / RADIUS
    c = n @ d
    series = 0.25 + 0.5 * c + (5 / 32 * (3 * c**2 - 1) if order == 2 else 0.0)
    expected = albedo * (ambient + series[:, None] * strength)
    # Gouraud interpolation on a 5120-triangle sphere: well under 1% of the colour range
    np.testing.assert_allclose(out.color[mask], expected, atol=4e-3)
    # and the true irradiance of the light within the SH truncation bound of the order
    true = albedo * (ambient + np.maximum(c, 0)[:, None] * strength)
    bound = {1: 0.25, 2: 0.094}[order]
    assert (np.abs(out.color[mask] - true) <= albedo * strength * bound + 4e-3).all()
    np.testing.assert_allclose(out.vertex_colors,
                               sh.shade(np.tile(albedo, (len(V), 1)), out.vertex_normals, coeffs))


def test_vertex_visibility_of_a_sphere(sphere):
    V, F, _ = sphere
    rng = np.random.default_rng(11)
    pose = Pose(_rotation(rng), np.array([-20.0, 10.0, DIST]))
    r = Renderer(CAM, F)
    vis = r.visible_vertices(V, pose)
    P = pose.apply(V)
    # a vertex of a convex body is visible iff its outward normal faces the camera centre
    cos = np.einsum("ij,ij->i", (P - pose.t) / RADIUS, -P / np.linalg.norm(P, axis=1, keepdims=True))
    clear = np.abs(cos) > 0.05
    np.testing.assert_array_equal(vis[clear], cos[clear] > 0)
    assert 0.4 < vis.mean() < 0.5  # a little less than half of a sphere seen from 700 mm
    # an occluder in front of the sphere hides the vertices behind it
    # a 50 mm square 30 mm in front of the sphere on the optical axis, in the model frame
    _, Fq = _square(25.0)
    Vq = (np.array([[-25, -25, DIST - RADIUS - 30], [25, -25, DIST - RADIUS - 30],
                    [25, 25, DIST - RADIUS - 30], [-25, 25, DIST - RADIUS - 30]]) - pose.t) @ pose.R
    V2 = np.vstack([V, Vq])
    F2 = np.vstack([F, Fq + len(V)])
    vis2 = Renderer(CAM, F2).visible_vertices(V2, pose)[: len(V)]
    uv = CAM.project(P)
    uq = CAM.project(pose.apply(Vq))
    def inside(margin):
        return ((uv[:, 0] > uq[:, 0].min() + margin) & (uv[:, 0] < uq[:, 0].max() - margin)
                & (uv[:, 1] > uq[:, 1].min() + margin) & (uv[:, 1] < uq[:, 1].max() - margin))

    behind, beside = inside(1.0), ~inside(-1.0)
    assert behind.sum() > 50 and not vis2[behind].any()
    assert vis[behind].sum() > 50  # they were visible without the occluder
    np.testing.assert_array_equal(vis2[beside], vis[beside])


def test_visibility_off_image_and_front_facing():
    V, F = _square(100.0)
    # seen from behind: the back of the open square is visible unless front_facing is asked
    back = Pose(np.eye(3), [0, 0, 1000.0])
    r = Renderer(CAM, F)
    assert r.visible_vertices(V, back).all()
    assert not r.visible_vertices(V, back, front_facing=True).any()
    assert r.visible_vertices(V, Pose.facing_camera(1000.0), front_facing=True).all()
    # far off to the side: nothing projects onto the image
    assert not r.visible_vertices(V, Pose(np.eye(3), [5000.0, 0, 1000.0])).any()
    out = r.cast(V, Pose(np.eye(3), [5000.0, 0, 1000.0]))
    assert not out.mask.any() and out.timings["n_rays"] == 0


def test_mesh_behind_camera_casts_whole_image():
    V, F = _square(2000.0)
    # straddles the camera plane: no crop window is valid, the whole image is cast
    pose = Pose(np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]), [0, 50.0, 100.0])
    out = Renderer(CAM, F).cast(V, pose)
    assert out.timings["n_rays"] == CAM.width * CAM.height
    assert out.mask.any() and np.nanmin(out.depth) > 0


def test_inputs_are_not_mutated(sphere):
    V, F, _ = sphere
    V0, F0 = V.copy(), F.copy()
    albedo = np.full(V.shape, 0.5)
    r = Renderer(CAM, F)
    r.render(V, Pose.facing_camera(DIST), albedo=albedo, coeffs=np.ones((4, 3)))
    r.visible_vertices(V, Pose.facing_camera(DIST), front_facing=True)
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)
    assert F.flags.writeable and V.flags.writeable and albedo.flags.writeable
    assert (albedo == 0.5).all()


def test_bad_input(sphere):
    V, F, _ = sphere
    with pytest.raises(InputError, match="F"):
        Renderer(CAM, F[:, :2])
    with pytest.raises(InputError, match="camera"):
        Renderer("kinect", F)
    r = Renderer(CAM, F)
    with pytest.raises(InputError, match="V"):
        r.cast(V[:10])
    with pytest.raises(InputError, match="V"):
        r.cast(np.where(np.arange(len(V))[:, None] == 3, np.nan, V))
    with pytest.raises(InputError, match="pose"):
        r.cast(V, np.eye(4))
    with pytest.raises(InputError, match="albedo"):
        r.render(V, Pose.facing_camera(DIST), albedo=np.ones((3, 3)), coeffs=np.zeros((4, 3)))
    with pytest.raises(InputError, match="coeffs"):
        render(CAM, V, F, Pose.facing_camera(DIST), albedo=np.ones_like(V))
