"""Pinhole camera and pose (femtools.geometry.camera) against analytic truth."""

import json

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.geometry.camera import Camera, Pose, nearest_rotation


def _points_in_front(rng, k=50):
    P = rng.uniform(-200, 200, size=(k, 3))
    P[:, 2] = rng.uniform(300, 3000, size=k)
    return P


def _random_rotation(rng):
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return Q * np.sign(np.linalg.det(Q))


def test_kinect_v1_values_and_K():
    cam = Camera.kinect_v1()
    assert (cam.width, cam.height) == (640, 480)
    np.testing.assert_array_equal(cam.K, [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])
    # the optical axis hits the image centre, which is pixel centre (319.5, 239.5) in OpenCV's convention
    np.testing.assert_allclose(cam.project([[0.0, 0.0, 1000.0]]), [[319.5, 239.5]])


def test_project_backproject_round_trip_and_axes():
    rng = np.random.default_rng(0)
    cam = Camera(fx=520.0, fy=530.0, cx=310.2, cy=245.7, width=640, height=480)
    P = _points_in_front(rng)
    uv = cam.project(P)
    np.testing.assert_allclose(cam.backproject(uv, P[:, 2]), P, atol=1e-9)
    # +x right and +y down: a point right of and below the axis lands right of and below (cx, cy)
    u, v = cam.project([[10.0, 10.0, 500.0]])[0]
    assert u > cam.cx and v > cam.cy
    # behind the camera: NaN, not a mirrored pixel
    assert np.all(np.isnan(cam.project([[0.0, 0.0, -5.0], [1.0, 1.0, 0.0]])))


def test_project_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    cam = Camera(fx=500.0, fy=480.0, cx=300.0, cy=200.0, width=600, height=400)
    P = _points_in_front(rng, 20)
    J = cam.project_jacobian(P)
    assert J.shape == (20, 2, 3)
    h = 1e-4
    for a in range(3):
        d = np.zeros(3)
        d[a] = h
        fd = (cam.project(P + d) - cam.project(P - d)) / (2 * h)
        np.testing.assert_allclose(J[:, :, a], fd, rtol=1e-6, atol=1e-9)


def test_projection_is_project_and_its_jacobian_in_one_pass():
    """The unchecked path of the solvers gives project's and project_jacobian's values bit for
    bit, NaN rows behind the camera (and for NaN points) in both, and any leading shape."""
    rng = np.random.default_rng(2)
    cam = Camera(fx=500.0, fy=480.0, cx=300.0, cy=200.0, width=600, height=400)
    P = _points_in_front(rng, 30)
    P[[3, 7], 2] = [-10.0, 0.0]
    P[11] = np.nan
    uv, J = cam.projection(P, True)
    np.testing.assert_array_equal(uv, cam.project(P))
    np.testing.assert_array_equal(J, cam.project_jacobian(P))
    front = np.ones(30, bool)
    front[[3, 7, 11]] = False
    assert np.isnan(uv[~front]).all() and np.isnan(J[~front][:, [0, 1], [0, 1]]).all()
    assert np.isfinite(uv[front]).all() and np.isfinite(J[front]).all()
    # the hand-written form it replaces, on points in front: the same bits
    X = P[front]
    iz = 1.0 / X[:, 2]
    np.testing.assert_array_equal(cam.projection(X)[0], np.column_stack([cam.fx * X[:, 0] * iz + cam.cx,
                                                                          cam.fy * X[:, 1] * iz + cam.cy]))
    assert cam.projection(X)[1] is None
    uv3, J3 = cam.projection(P[:28].reshape(4, 7, 3), True)
    assert uv3.shape == (4, 7, 2) and J3.shape == (4, 7, 2, 3)
    np.testing.assert_array_equal(uv3.reshape(-1, 2), uv[:28])


def test_backproject_depth_lifts_a_plane_and_keeps_nan():
    cam = Camera(fx=100.0, fy=100.0, cx=15.5, cy=11.5, width=32, height=24)
    depth = np.full(cam.shape, 800.0)
    depth[3, 5] = np.nan
    pts = cam.backproject_depth(depth)
    assert pts.shape == (24, 32, 3)
    assert np.all(np.isnan(pts[3, 5]))
    ok = ~np.isnan(depth)
    np.testing.assert_allclose(pts[ok][:, 2], 800.0)
    # every lifted pixel projects back onto its own pixel centre
    np.testing.assert_allclose(cam.project(pts[ok]), cam.pixel_grid()[ok], atol=1e-9)
    grid = cam.pixel_grid()
    np.testing.assert_array_equal(grid[2, 7], [7.0, 2.0])  # (u, v) = (column, row)
    with pytest.raises(InputError, match="camera is 32x24"):
        cam.backproject_depth(np.zeros((10, 10)))


@pytest.mark.parametrize("factor", [0.5, 0.25, 2.0])
def test_scaled_keeps_the_ray_of_a_pixel_centre(factor):
    cam = Camera(fx=525.0, fy=520.0, cx=319.5, cy=239.5, width=640, height=480)
    lvl = cam.scaled(factor)
    assert (lvl.width, lvl.height) == (round(640 * factor), round(480 * factor))
    np.testing.assert_allclose([lvl.fx, lvl.fy], [525 * factor, 520 * factor])
    # level pixel (i, j) covers level-0 pixels whose centres average to ((j + .5) / f - .5, ...)
    uv_lvl = np.array([[0.0, 0.0], [3.0, 7.0], [lvl.width - 1.0, lvl.height - 1.0]])
    uv_0 = (uv_lvl + 0.5) / factor - 0.5
    ray_lvl = lvl.backproject(uv_lvl, np.ones(3))
    ray_0 = cam.backproject(uv_0, np.ones(3))
    np.testing.assert_allclose(ray_lvl, ray_0, atol=1e-12)
    # a 3-D point lands at corresponding positions on both levels
    P = np.array([[40.0, -25.0, 700.0]])
    np.testing.assert_allclose(lvl.project(P), (cam.project(P) + 0.5) * factor - 0.5, atol=1e-9)


def test_open3d_json_round_trip(tmp_path):
    o3d = pytest.importorskip("open3d")
    cam = Camera(fx=530.5, fy=528.25, cx=318.75, cy=241.0, width=640, height=480)
    # our file is read by Open3D, and Open3D's file is read by us
    path = cam.write(tmp_path / "intrinsics.json")
    intr = o3d.io.read_pinhole_camera_intrinsic(str(path))
    np.testing.assert_allclose(np.asarray(intr.intrinsic_matrix), cam.K)
    assert (intr.width, intr.height) == (640, 480)
    theirs = tmp_path / "o3d.json"
    o3d.io.write_pinhole_camera_intrinsic(str(theirs), cam.to_open3d())
    assert Camera.read(theirs) == cam
    assert Camera.from_open3d(intr) == cam
    # column-major storage: element 6 is cx (K[0, 2]), element 7 is cy
    d = json.loads(path.read_text())
    assert d["intrinsic_matrix"][6] == 318.75 and d["intrinsic_matrix"][7] == 241.0
    assert Camera.from_json(cam.to_json()) == cam


def test_intrinsics_bad_input_names_the_source(tmp_path):
    bad = tmp_path / "intrinsics.json"
    bad.write_text(json.dumps({"width": 640, "height": 480, "intrinsic_matrix": [1, 2, 3]}))
    with pytest.raises(InputError, match=r"intrinsics\.json: intrinsic_matrix must have 9"):
        Camera.read(bad)
    bad.write_text(json.dumps({"width": 640, "intrinsic_matrix": [525, 0, 0, 0, 525, 0, 319.5, 239.5, 1]}))
    with pytest.raises(InputError, match="lack height"):
        Camera.read(bad)
    bad.write_text(json.dumps({"width": 640, "height": 480, "intrinsic_matrix": [-5, 0, 0, 0, 525, 0, 319.5, 239.5, 1]}))
    with pytest.raises(InputError, match="focal lengths must be positive"):
        Camera.read(bad)
    with pytest.raises(InputError, match="not found"):
        Camera.read(tmp_path / "absent.json")


@pytest.mark.parametrize("index, name", [(0, "fx"), (4, "fy"), (6, "cx"), (7, "cy")])
def test_intrinsics_with_nan_name_the_value_and_the_file(tmp_path, index, name):
    # issue 17 item 11: fx=NaN said "must be a finite 3x3, got shape (3, 3)"
    K = [525, 0, 0, 0, 525, 0, 319.5, 239.5, 1]
    K[index] = float("nan")
    bad = tmp_path / "intrinsics.json"
    bad.write_text(json.dumps({"width": 640, "height": 480, "intrinsic_matrix": K}))
    with pytest.raises(InputError, match=rf"intrinsics\.json: intrinsic matrix: {name} = nan is not finite$"):
        Camera.read(bad)
    K[index] = None
    bad.write_text(json.dumps({"width": 640, "height": 480, "intrinsic_matrix": K}))
    with pytest.raises(InputError, match=rf"intrinsics\.json: intrinsic matrix: {name} = null is not a number$"):
        Camera.read(bad)
    with pytest.raises(InputError, match=r"K: intrinsic matrix must be 3x3, got shape \(2, 2\)"):
        Camera.from_K(np.eye(2), 640, 480)


def test_pose_apply_inverse_compose_matrix():
    rng = np.random.default_rng(2)
    A = Pose(_random_rotation(rng), rng.normal(size=3) * 100)
    B = Pose(_random_rotation(rng), rng.normal(size=3) * 100)
    P = rng.normal(size=(10, 3)) * 50
    np.testing.assert_allclose(A.inverse().apply(A.apply(P)), P, atol=1e-9)
    np.testing.assert_allclose(A.compose(B).apply(P), A.apply(B.apply(P)), atol=1e-9)
    np.testing.assert_allclose(A.compose(B).matrix, A.matrix @ B.matrix, atol=1e-12)
    np.testing.assert_allclose(Pose.from_matrix(A.matrix).matrix, A.matrix)
    np.testing.assert_allclose(A.rotate(P), P @ A.R.T)
    with pytest.raises(ValueError):
        A.R[0, 0] = 2.0  # frozen: arrays are read-only
    with pytest.raises(InputError, match="not a rotation"):
        Pose(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(InputError, match="not a rotation"):
        Pose(2 * np.eye(3), np.zeros(3))
    noisy = A.R + 1e-4 * rng.normal(size=(3, 3))
    np.testing.assert_allclose(nearest_rotation(noisy), A.R, atol=1e-3)
    Pose(nearest_rotation(noisy), np.zeros(3))


def test_facing_camera_puts_the_nose_nearer_and_up_up():
    cam = Camera.kinect_v1()
    pose = Pose.facing_camera(800.0)
    np.testing.assert_array_equal(pose.R, np.diag([1.0, -1.0, -1.0]))
    nose, back = pose.apply(np.array([[0.0, 0.0, 100.0], [0.0, 0.0, -100.0]]))
    assert nose[2] == pytest.approx(700.0) and back[2] == pytest.approx(900.0)
    # the forehead (+y model) appears above the chin in the image (smaller v)
    uv = cam.project(pose.apply(np.array([[0.0, 80.0, 0.0], [0.0, -80.0, 0.0]])))
    assert uv[0, 1] < uv[1, 1]
    # the subject's left (+x model) appears on the image right (the camera sees a mirror-free view)
    assert cam.project(pose.apply(np.array([[50.0, 0.0, 0.0]])))[0, 0] > cam.cx


def test_camera_validation():
    with pytest.raises(InputError, match="positive integer"):
        Camera(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=0, height=10)
    with pytest.raises(InputError, match="not finite"):
        Camera(fx=np.nan, fy=1.0, cx=0.0, cy=0.0, width=10, height=10)
    with pytest.raises(InputError, match="skew"):
        Camera.from_K(np.array([[500, 3.0, 320], [0, 500, 240], [0, 0, 1]]), 640, 480)
    cam = Camera.kinect_v1()
    np.testing.assert_array_equal(cam.inside(np.array([[-0.5, 0.0], [639.6, 0.0], [np.nan, 1.0]])),
                                  [True, False, False])
