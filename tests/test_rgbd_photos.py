"""Photos and folders of photos as inputs, the camera of a photo, and the camera options (issue 19)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from femtools.errors import InputError
from femtools.geometry.camera import Camera
from femtools.rgbd.camera_options import CameraOverride, camera_from_options, fit_camera
from femtools.rgbd.open import open_frame, open_sequence
from femtools.rgbd.photos import (
    DEFAULT_FOCAL_35MM,
    FILM_DIAGONAL_MM,
    CameraWarning,
    ColorFrame,
    is_image_folder,
    photo_camera,
    read_image,
    read_image_folder,
)

skimage = pytest.importorskip("skimage")
Image = pytest.importorskip("PIL.Image")


def _astronaut():
    from skimage.data import astronaut

    return astronaut()


def _exif(**tags):
    """Pillow EXIF with the given Exif-IFD tags (numbers by tag id)."""
    ex = Image.Exif()
    ifd = ex.get_ifd(0x8769)
    for k, v in tags.items():
        ifd[int(k[1:], 16)] = v
    return ex


def _save(path, arr=None, **tags):
    img = Image.fromarray(_astronaut() if arr is None else arr)
    if tags:
        img.save(path, exif=_exif(**tags))
    else:
        img.save(path)
    return path


# --------------------------------------------------------------------------------------------- read_image
@pytest.mark.parametrize("suffix", [".png", ".jpg"])
def test_a_photo_is_a_colour_only_frame_in_the_default_camera(tmp_path, suffix):
    p = _save(tmp_path / f"astro{suffix}")
    f = read_image(p)
    assert isinstance(f, ColorFrame) and f.color_only
    assert f.rgb.shape == (512, 512, 3) and f.rgb.dtype == np.float64
    assert np.isnan(f.depth).all() and f.depth.shape == (512, 512) and f.is_registered
    tol = 0 if suffix == ".png" else 0.1  # JPEG is lossy
    assert np.abs(f.rgb - _astronaut() / 255.0).mean() <= max(tol, 1e-12)
    cam = f.color_camera
    assert (cam.cx, cam.cy) == (255.5, 255.5) and cam.fx == cam.fy
    # the default field of view: 28 mm equivalent on the diagonal
    assert cam.fx == pytest.approx(DEFAULT_FOCAL_35MM * math.hypot(512, 512) / FILM_DIAGONAL_MM)
    fov = 2 * math.degrees(math.atan(math.hypot(256, 256) / cam.fx))
    assert 70 < fov < 80
    assert "default field of view" in f.camera_source


def test_the_exif_35mm_focal_length_sets_the_camera(tmp_path):
    f = read_image(_save(tmp_path / "a.jpg", xA405=50))
    assert f.color_camera.fx == pytest.approx(50 * math.hypot(512, 512) / FILM_DIAGONAL_MM)
    assert f.camera_source == "EXIF FocalLengthIn35mmFilm 50 mm"


def test_the_exif_focal_length_and_sensor_density_set_the_camera(tmp_path):
    # 4.25 mm lens, 100 px per mm (unit 4 = mm): 425 px
    f = read_image(_save(tmp_path / "a.jpg", x920A=4.25, xA20E=100.0, xA210=4))
    assert f.color_camera.fx == pytest.approx(425.0)
    # the same in inches (unit 2), for a file resized to half its width (PixelXDimension 1024)
    f = read_image(_save(tmp_path / "b.jpg", x920A=4.25, xA20E=2540.0, xA210=2, xA002=1024))
    assert f.color_camera.fx == pytest.approx(212.5)
    assert "FocalLength 4.25 mm" in f.camera_source


@pytest.mark.parametrize("tags", [dict(xA405=0), dict(xA405=100000), dict(x920A=0.0, xA20E=100.0, xA210=4),
                                  dict(x920A=-3.0, xA20E=100.0, xA210=4), dict(x920A=4.0, xA20E=100.0, xA210=9)])
def test_nonsense_exif_warns_naming_the_file_and_uses_the_default(tmp_path, tags):
    p = _save(tmp_path / "bad.jpg", **tags)
    with pytest.warns(CameraWarning, match="bad.jpg: EXIF"):
        f = read_image(p)
    assert "default field of view" in f.camera_source
    assert f.color_camera.fx == pytest.approx(DEFAULT_FOCAL_35MM * math.hypot(512, 512) / FILM_DIAGONAL_MM)


def test_an_unparsable_rational_is_nonsense_not_a_crash():
    from PIL.TiffImagePlugin import IFDRational

    img = Image.fromarray(_astronaut())
    img.getexif().get_ifd(0x8769)[0xA405] = IFDRational(3, 0)  # 3/0: NaN to Pillow
    with pytest.warns(CameraWarning, match="astro.png"):
        cam, how = photo_camera(img, 512, 512, name="astro.png")
    assert "default" in how and cam.fx > 0


def test_the_exif_orientation_is_applied(tmp_path):
    arr = _astronaut()[:, :400]  # 400 wide, 512 high
    img = Image.fromarray(arr)
    ex = img.getexif()
    ex[0x0112] = 6  # rotate 90 degrees clockwise to display
    img.save(tmp_path / "rot.jpg", exif=ex)
    f = read_image(tmp_path / "rot.jpg")
    assert f.rgb.shape == (400, 512, 3) and f.color_camera.shape == (400, 512)


def test_a_16_bit_grey_photo_is_read_as_its_top_8_bits(tmp_path):
    """A 16-bit grey PNG (a scientific or IR camera's) is read, grey in all three channels; a 32-bit
    grey image whose values do not fit 16 bits is refused naming the file."""
    grey = _astronaut()[..., 1].astype(np.uint16) * 256 + 7  # the 8-bit values in the top byte
    Image.fromarray(grey).save(tmp_path / "g16.png")
    f = read_image(tmp_path / "g16.png")
    assert f.rgb8.shape == grey.shape + (3,) and f.rgb8.dtype == np.uint8
    np.testing.assert_array_equal(f.rgb8[..., 0], _astronaut()[..., 1])
    np.testing.assert_array_equal(f.rgb8[..., 0], f.rgb8[..., 2])
    Image.fromarray(np.full((8, 8), 70000, np.int32)).save(tmp_path / "g32.tif")
    with pytest.raises(InputError, match="g32.tif: image is 32-bit grey"):
        read_image(tmp_path / "g32.tif")


def test_an_unreadable_image_names_the_file(tmp_path):
    p = tmp_path / "broken.png"
    p.write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    with pytest.raises(InputError, match="broken.png: not a readable image"):
        read_image(p)
    with pytest.raises(InputError, match="broken.png: not a readable image"):
        open_frame(p)


def test_a_file_of_no_readable_kind_lists_what_is_readable(tmp_path):
    p = tmp_path / "notes.txt"
    p.write_text("hello")
    with pytest.raises(InputError, match=r"notes.txt: is a file femtools does not read.*\.png.*\.mp4.*\.poses"):
        open_sequence(p)


# ------------------------------------------------------------------------------------------ image folders
def _folder(tmp_path):
    d = tmp_path / "photos"
    d.mkdir()
    a = _astronaut()
    _save(d / "img10.png", a[::2, ::2].copy())
    _save(d / "img2.jpg", a, xA405=35)
    _save(d / "img1.png", a[:300].copy())
    (d / "notes.txt").write_text("not a photo")
    return d


def test_a_folder_of_photos_is_a_lazy_sequence_in_natural_order(tmp_path):
    d = _folder(tmp_path)
    assert is_image_folder(d)
    seq = read_image_folder(d)
    assert seq.numbers == (0, 1, 2) and not seq.gaps
    assert [p.name for p in seq.files] == ["img1.png", "img2.jpg", "img10.png"]
    frames = list(seq)
    assert [f.rgb.shape[:2] for f in frames] == [(300, 512), (512, 512), (256, 256)]
    assert [f.index for f in frames] == [0, 1, 2]
    assert frames[1].camera_source == "EXIF FocalLengthIn35mmFilm 35 mm"
    assert "default" in frames[0].camera_source
    # through open: the same sequence; one frame by its number
    assert open_sequence(d).numbers == (0, 1, 2)
    assert open_frame(d, index=2).rgb.shape == (256, 256, 3)


def test_a_folder_with_a_marker_of_another_layout_is_not_a_photo_folder(tmp_path):
    d = _folder(tmp_path)
    (d / "intrinsics.json").write_text("{}")
    assert not is_image_folder(d)
    assert not is_image_folder(tmp_path / "nothing")


def test_a_photo_takes_the_pts_named_like_it(tmp_path):
    from femtools.rgbd.landmarks2d import write_pts

    p = _save(tmp_path / "face.png")
    L = np.column_stack([np.linspace(150, 350, 68), np.linspace(200, 380, 68)])
    write_pts(tmp_path / "face.pts", L)
    f = open_frame(p)
    assert f.landmark_scheme == "ibug68" and np.allclose(f.landmarks, L)


# ------------------------------------------------------------------------------------------------ camera
def test_camera_from_options_reads_open3d_json_and_scales_it(tmp_path):
    import open3d as o3d

    path = tmp_path / "cam.json"
    o3d.io.write_pinhole_camera_intrinsic(str(path), o3d.camera.PinholeCameraIntrinsic(1024, 1024, 900, 900, 511.5, 511.5))
    cam = camera_from_options(path, width=512, height=512)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx((450, 450, 255.5, 255.5))
    cam = camera_from_options(path, fx=500, cx=250, width=512, height=512)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx((500, 500, 250, 255.5))
    with pytest.raises(InputError, match="cam.json: is for 1024x1024 images.*another aspect ratio"):
        camera_from_options(path, width=640, height=480)
    cam = camera_from_options(fy=700, width=640, height=480)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (700, 700, 319.5, 239.5)
    with pytest.raises(InputError, match="--fx: must be a positive"):
        camera_from_options(fx=-1, width=640, height=480)
    with pytest.raises(InputError, match="--cx: 700 lies off the image"):
        camera_from_options(cx=700, width=640, height=480)


def test_fit_camera_keeps_the_image_edges():
    cam = Camera.kinect_v1()
    half = fit_camera(cam, 320, 240)
    assert half == cam.scaled(0.5)


def test_the_camera_override_replaces_a_registered_rgbd_frames_cameras(tmp_path):
    from femtools.rgbd.folder import read_folder, write_folder

    rgb = np.full((48, 64, 3), 0.5)
    depth = np.full((48, 64), 800.0)
    cam = Camera(fx=60, fy=60, cx=31.5, cy=23.5, width=64, height=48)
    from femtools.rgbd.frame import Frame

    write_folder(tmp_path / "f", [Frame(rgb=rgb, depth=depth, color_camera=cam, depth_camera=cam)])
    given = Camera(fx=120, fy=120, cx=63.5, cy=47.5, width=128, height=96)  # twice the size: scaled
    f = open_frame(tmp_path / "f", camera=given)
    assert f.color_camera == f.depth_camera == given.scaled(0.5) and f.is_registered
    seq = open_sequence(tmp_path / "f", camera=CameraOverride(fx=99))
    assert seq[0].color_camera.fx == 99 and seq[0].depth_camera.fx == 99 and seq.camera_source == "given: --fx 99"
    assert read_folder(tmp_path / "f")[0].color_camera == cam  # the source itself is untouched


def test_the_camera_override_of_a_photo_is_recorded(tmp_path):
    p = _save(tmp_path / "a.png")
    f = open_frame(p, camera=CameraOverride(fx=800, cy=250))
    assert (f.color_camera.fx, f.color_camera.fy, f.color_camera.cy) == (800, 800, 250)
    assert f.camera_source == "given: --fx 800, --cy 250" and f.is_registered


# -------------------------------------------------------------------------------------------------- CLI
def _cli(*args):
    from femtools_cli.main import main

    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def astronaut_with_landmarks(tmp_path_factory):
    """The astronaut PNG and the landmarks the detector finds on it (skipped without dlib)."""
    pytest.importorskip("dlib")
    from femtools.rgbd.detect import detect_landmarks
    from femtools.rgbd.landmarks2d import write_pts

    d = tmp_path_factory.mktemp("astronaut")
    p = _save(d / "astronaut.png")
    write_pts(d / "astronaut_detected.pts", detect_landmarks(read_image(p).rgb, source=p))
    return p, d / "astronaut_detected.pts"


def test_fit_on_a_photo_says_no_depth_was_used(small_build, astronaut_with_landmarks, tmp_path):
    photo, pts = astronaut_with_landmarks
    r = _cli("fit", small_build, photo, tmp_path / "out", "--landmarks", pts)
    assert r.exit_code == 0, r.output
    assert "fit: depth: none (a colour-only source)" in r.output
    assert "fit: camera: default field of view" in r.output
    assert "warning" not in r.output
    rec = json.loads((tmp_path / "out" / "fit.json").read_text())
    assert rec["status"] == "converged" and rec["frame"]["has_depth"] is False
    assert "depth" not in rec["active_terms"] and rec["frame"]["camera"].startswith("default field of view")


def test_fit_takes_the_camera_flags(small_build, astronaut_with_landmarks, tmp_path):
    photo, pts = astronaut_with_landmarks
    intr = tmp_path / "cam.json"
    Camera(fx=900, fy=900, cx=511.5, cy=511.5, width=1024, height=1024).write(intr)
    r = _cli("fit", small_build, photo, tmp_path / "a", "--landmarks", pts, "--intrinsics", intr, "--set", "rounds=2")
    assert r.exit_code == 0, r.output
    rec = json.loads((tmp_path / "a" / "fit.json").read_text())
    assert rec["camera"]["intrinsic_matrix"][0] == pytest.approx(450) and "--intrinsics" in rec["frame"]["camera"]
    r = _cli("fit", small_build, photo, tmp_path / "b", "--landmarks", pts, "--fx", 600, "--set", "rounds=2")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "b" / "fit.json").read_text())["camera"]["intrinsic_matrix"][4] == 600


@pytest.mark.parametrize("make,words", [
    (lambda d: (d / "cam.json").write_text('{"width": 640, "height": 480, "intrinsic_matrix": [1, 2]}'),
     "cam.json: intrinsic_matrix must have 9 numbers"),
    (lambda d: Camera(fx=500, fy=500, cx=319.5, cy=239.5, width=640, height=480).write(d / "cam.json"),
     "cam.json: is for 640x480 images"),
])
def test_bad_intrinsics_are_one_line_naming_the_file_and_exit_2(small_build, tmp_path, make, words):
    photo = _save(tmp_path / "a.png")
    make(tmp_path)
    for cmd in ("fit", "track"):
        r = _cli(cmd, small_build, photo, tmp_path / f"out_{cmd}", "--intrinsics", tmp_path / "cam.json")
        assert r.exit_code == 2, r.output
        err = [ln for ln in r.output.splitlines() if "error" in ln]
        assert len(err) == 1 and words in err[0], r.output


def test_a_bad_focal_flag_is_one_line_and_exit_2(small_build, tmp_path):
    photo = _save(tmp_path / "a.png")
    r = _cli("fit", small_build, photo, tmp_path / "out", "--fx", "-5")
    assert r.exit_code == 2 and "--fx: must be a positive finite number of pixels" in r.output, r.output


def test_batch_jobs_take_the_camera_keys():
    from femtools.batch.kinds import DEFAULT_KINDS

    for kind in ("fit", "track"):
        allowed = DEFAULT_KINDS[kind].allowed
        assert {"intrinsics", "fx", "fy", "cx", "cy"} <= set(allowed)
    assert CameraOverride.from_job({"frame": "x"}) is None
    assert CameraOverride.from_job({"fx": 700, "intrinsics": "cam.json"}) == CameraOverride(intrinsics="cam.json", fx=700)


def test_a_photos_pyramid_is_read_from_its_8_bit_pixels_and_equals_the_float_one(tmp_path):
    """read_image keeps the decoded uint8 pixels (rgb8 == rgb * 255); the pyramid reduces those
    with exact integer sums, to the float reduction's values, and a level drops them (its rgb is
    no longer the 8-bit image); the detector's reduced search copy is the float path's too."""
    from femtools.fitting.frame_pyramid import downsample_frame
    from femtools.rgbd.detect import _reduced
    from femtools.rgbd.frame import Frame

    path = _save(tmp_path / "big.png", np.asarray(Image.fromarray(_astronaut()).resize((1800, 1800))))
    f = read_image(path)
    assert f.rgb8 is not None and f.rgb8.dtype == np.uint8 and not f.rgb8.flags.writeable
    np.testing.assert_array_equal(f.rgb8 / 255.0, f.rgb)
    plain = Frame(rgb=f.rgb, depth=f.depth, color_camera=f.color_camera, depth_camera=f.depth_camera)
    for scale in (0.5, 1 / 3, 1 / 7):
        a, b = downsample_frame(f, scale), downsample_frame(plain, scale)
        assert a.rgb8 is None and a.rgb.shape == b.rgb.shape and a.color_camera == b.color_camera
        np.testing.assert_allclose(a.rgb, b.rgb, rtol=0, atol=1e-12)
    assert np.shares_memory(f.with_landmarks(np.zeros((68, 2)) + 900, "ibug68").rgb8, f.rgb8)
    u, ku = _reduced(f.rgb8, 640, "big.png")
    v, kv = _reduced(f.rgb, 640, "big.png")
    assert ku == kv == 3 and u.shape == v.shape and np.abs(u.astype(int) - v).max() <= 1
