"""Frame validation, lazy sequences and depth-to-colour registration against known geometry."""

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.geometry.camera import Camera, Pose
from femtools.rgbd.frame import (
    DEPTH_METRES_BELOW,
    DEPTH_TENTH_MM_ABOVE,
    Frame,
    FrameSequence,
    register_depth_to_color,
    reproject_depth,
)

CAM = Camera(fx=40.0, fy=40.0, cx=15.5, cy=11.5, width=32, height=24)


def _frame(**kw):
    args = dict(rgb=np.full((24, 32, 3), 0.5), depth=np.full((24, 32), 800.0), color_camera=CAM, depth_camera=CAM)
    args.update(kw)
    return Frame(**args)


def _rot_y(deg):
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


# ----------------------------------------------------------------------------- Frame
def test_frame_holds_read_only_copies_and_metadata():
    depth = np.full((24, 32), 800.0)
    depth[0, 0] = np.nan
    fr = _frame(depth=depth, index=12, timestamp=0.4, landmarks=np.zeros((68, 2)))
    depth[1, 1] = 5.0
    assert fr.depth[1, 1] == 800.0 and np.isnan(fr.depth[0, 0])
    assert not fr.depth.flags.writeable and not fr.rgb.flags.writeable
    assert fr.landmark_scheme == "ibug68" and fr.index == 12 and fr.timestamp == 0.4
    assert fr.is_registered and fr.valid_depth.sum() == 24 * 32 - 1


@pytest.mark.parametrize("kw, match", [
    (dict(rgb=np.full((24, 32, 3), 1.5)), r"outside \[0, 1\]"),
    (dict(rgb=np.full((24, 32, 3), 128, dtype=np.uint8)), "divide 8-bit"),
    (dict(rgb=np.full((24, 32), 0.5)), r"rgb must be \(h, w, 3\)"),
    (dict(depth=np.zeros((24, 32))), "missing measurement is NaN"),
    (dict(depth=np.full((24, 32), 0.8)), "evidently in metres"),
    (dict(depth=np.full((24, 32), 20000.0)), "evidently in 1/10 mm"),
    (dict(depth=np.full((12, 16), 800.0)), "different sizes"),
    (dict(rgb=np.full((12, 16, 3), 0.5), depth=np.full((12, 16), 800.0)), "intrinsics are 32x24"),
    (dict(landmarks=np.zeros((67, 2)), landmark_scheme="ibug68"), "67 landmarks but scheme ibug68 has 68"),
    (dict(landmarks=np.full((68, 2), np.nan)), "68 of 68 landmarks missing"),
])
def test_frame_refuses_bad_input_naming_the_source(kw, match):
    with pytest.raises(InputError, match=match) as err:
        _frame(source="cam0/000003.png", **kw)
    assert str(err.value).startswith("cam0/000003.png: ")


def test_depth_unit_thresholds_cover_faces_at_0_3_to_3_m():
    # plausible millimetre depth of a face, near and far, is accepted ...
    for mm in (300.0, 3000.0, 5000.0):
        _frame(depth=np.full((24, 32), mm))
    # ... and the same scenes in metres, or in 1/10 mm beyond 1.5 m, are refused
    assert 3.0 < DEPTH_METRES_BELOW and 1500 * 10 >= DEPTH_TENTH_MM_ABOVE
    with pytest.raises(InputError, match="metres"):
        _frame(depth=np.full((24, 32), 3.0))
    with pytest.raises(InputError, match="1/10 mm"):
        _frame(depth=np.full((24, 32), 16000.0))
    _frame(depth=np.full((24, 32), np.nan))  # no measurement at all: nothing to judge


# ----------------------------------------------------------------------------- sequences
def test_sequence_is_lazy_and_records_gaps():
    loaded = []

    def load(n):
        loaded.append(n)
        return _frame(index=n)

    seq = FrameSequence([3, 4, 7, 10], load, source="seq")
    assert loaded == [] and len(seq) == 4
    assert seq.gaps == ((5, 6), (8, 9))
    assert seq[2].index == 7 and seq[-1].index == 10 and loaded == [7, 10]
    assert seq.frame(4).index == 4
    assert [f.index for f in seq[1:3]] == [4, 7]
    assert [f.index for f in seq] == [3, 4, 7, 10]
    with pytest.raises(IndexError):
        seq[4]
    with pytest.raises(KeyError):
        seq.frame(5)
    with pytest.raises(InputError, match="strictly increasing"):
        FrameSequence([3, 3], load, source="seq")


# ----------------------------------------------------------------------------- registration
def test_translation_shifts_a_plane_and_keeps_its_depth():
    # a fronto-parallel plane 1000 mm ahead; the colour camera 20 mm to the left of the depth
    # camera (points move +20 mm in x): every depth pixel shifts by fx * 20 / 1000 = 0.8 px
    depth = np.full(CAM.shape, 1000.0)
    out = reproject_depth(depth, CAM, Pose(np.eye(3), [20.0, 0.0, 0.0]), CAM)
    valid = ~np.isnan(out)
    np.testing.assert_allclose(out[valid], 1000.0)
    # u_c = u_d + 0.8 for u_d = 0..31 -> pixels 1..32: column 0 has no data, 32 is off the image
    assert not valid[:, 0].any() and valid[:, 1:].all()


def test_rotated_camera_sees_the_plane_at_its_analytic_depth():
    depth_cam = Camera(fx=70.0, fy=70.0, cx=31.5, cy=23.5, width=64, height=48)
    color_cam = Camera(fx=55.0, fy=56.0, cx=30.0, cy=24.5, width=60, height=46)
    pose = Pose(_rot_y(5.0), [25.0, -10.0, 5.0])  # X_color = R X_depth + t
    depth = np.full(depth_cam.shape, 1000.0)  # the plane z = 1000 of the depth camera
    out = reproject_depth(depth, depth_cam, pose, color_cam)
    # the plane in colour coordinates: n_c . X = d_c with n_c = R e_z, d_c = 1000 + n_c . t
    n_c = pose.R @ [0.0, 0.0, 1.0]
    d_c = 1000.0 + n_c @ pose.t
    grid = color_cam.pixel_grid()
    rays = np.dstack([(grid[..., 0] - color_cam.cx) / color_cam.fx, (grid[..., 1] - color_cam.cy) / color_cam.fy,
                      np.ones(color_cam.shape)])
    truth = d_c / (rays @ n_c)
    # pixels whose true surface point the depth camera sees (1 px margin): all must be filled,
    # since the colour pixels are coarser than the depth pixels (55 / 70 px per unit)
    back = pose.inverse().apply(color_cam.backproject(grid.reshape(-1, 2), truth.reshape(-1)))
    uv = depth_cam.project(back).reshape(*color_cam.shape, 2)
    seen = (uv[..., 0] > 0.5) & (uv[..., 0] < depth_cam.width - 1.5) & (uv[..., 1] > 0.5) & (uv[..., 1] < depth_cam.height - 1.5)
    assert seen.sum() > 0.5 * seen.size
    assert np.isfinite(out[seen]).all()
    # and where the depth camera saw nothing (beyond its image by a pixel) nothing is invented
    beyond = (uv[..., 0] < -1.5) | (uv[..., 0] > depth_cam.width + 0.5) | (uv[..., 1] < -1.5) | (uv[..., 1] > depth_cam.height + 0.5)
    assert beyond.any() and np.isnan(out[beyond]).all()
    # a splat lands within half a pixel of the ray, so the error is below the depth change over
    # 0.71 px (the half diagonal)
    gy, gx = np.gradient(truth)
    tol = 0.71 * np.hypot(gx, gy).max() + 1e-9
    err = np.abs(out - truth)[np.isfinite(out)]
    assert err.max() <= tol and tol < 2.0  # a 5-degree tilt: about 1.6 mm per pixel


def test_z_buffer_keeps_the_nearest_surface_and_leaves_disocclusions_empty():
    depth = np.full(CAM.shape, 1500.0)
    depth[8:16, 12:20] = 600.0  # a near square in front of a far wall
    out, src = reproject_depth(depth, CAM, Pose(np.eye(3), [40.0, 0.0, 0.0]), CAM, return_source=True)
    # the square shifts by 40 * 40 / 600 = 2.67 px, the wall by 40 * 40 / 1500 = 1.07 px: the
    # square now covers wall pixels, and it must win there
    np.testing.assert_allclose(out[9:15, 15:22], 600.0)
    # on the left of the square, wall that the depth camera could not see: no data, not a guess
    assert np.isnan(out[9:15, 13]).all()
    # the source map names the depth pixel each colour pixel came from
    P = CAM.backproject_depth(depth).reshape(-1, 3)
    ok = src >= 0
    np.testing.assert_allclose((P[src[ok]] + [40.0, 0.0, 0.0])[:, 2], out[ok])
    assert (src >= 0).sum() == np.isfinite(out).sum()


def test_reprojection_agrees_with_open3d_project_to_depth_image():
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(3)
    depth_cam = Camera(fx=58.0, fy=58.0, cx=31.5, cy=23.5, width=64, height=48)
    color_cam = Camera(fx=52.0, fy=52.5, cx=32.2, cy=23.1, width=64, height=48)
    yy, xx = np.mgrid[0:48, 0:64]
    depth = 900.0 + 3.0 * xx + 200.0 * np.exp(-((xx - 30) ** 2 + (yy - 22) ** 2) / 60.0) + rng.normal(0, 2, (48, 64))
    depth[rng.random(depth.shape) < 0.05] = np.nan
    pose = Pose(_rot_y(-3.0), [-25.0, 2.0, -4.0])
    ours = reproject_depth(depth, depth_cam, pose, color_cam)
    pts = depth_cam.backproject_depth(depth).reshape(-1, 3)
    pts = pts[np.isfinite(pts[:, 2])]
    pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts.astype(np.float32)))
    img = pcd.project_to_depth_image(64, 48, o3d.core.Tensor(color_cam.K), o3d.core.Tensor(pose.matrix),
                                     depth_scale=1.0, depth_max=1e5)
    theirs = np.asarray(img.to_legacy()).astype(np.float64)
    theirs[theirs == 0] = np.nan
    both = np.isfinite(ours) & np.isfinite(theirs)
    same_mask = np.isfinite(ours) == np.isfinite(theirs)
    # rounding ties at exactly half a pixel may fall differently in float32 and float64
    assert same_mask.mean() > 0.99 and both.sum() > 0.7 * both.size
    close = np.abs(ours[both] - theirs[both]) < 0.01
    assert close.mean() > 0.99


def test_register_depth_to_color_gives_a_one_camera_frame():
    depth_cam = Camera(fx=45.0, fy=45.0, cx=15.5, cy=11.5, width=32, height=24)
    fr = Frame(rgb=np.full((24, 32, 3), 0.2), depth=np.full((24, 32), 1000.0), color_camera=CAM, depth_camera=depth_cam,
               depth_to_color=Pose(np.eye(3), [10.0, 0.0, 0.0]), index=5)
    assert not fr.is_registered
    reg = register_depth_to_color(fr)
    assert reg.is_registered and reg.depth_camera == CAM and reg.index == 5
    np.testing.assert_allclose(reg.depth[np.isfinite(reg.depth)], 1000.0)
    assert register_depth_to_color(reg) is reg
