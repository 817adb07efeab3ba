"""Landmarks found on the way (issue 19): ``femtools fit`` / ``track`` detect the landmarks of an
input that has none (dlib, the ``detect`` extra), reuse the face box along a sequence, search a
large image on a reduced copy, and refuse an image without a usable face with one line.

The colour-only astronaut is a generic frame folder with an all-zero depth PNG (the photo reader
of issue 19 reads the image itself; these tests do not need it)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("dlib")
skimage_data = pytest.importorskip("skimage.data")

from femtools.errors import InputError  # noqa: E402
from femtools.geometry.camera import Camera  # noqa: E402
from femtools.rgbd.frame import Frame  # noqa: E402
from femtools_cli.main import main  # noqa: E402

#: the astronaut's face in skimage's 512x512 image, checked by hand once: dlib's box is
#: (175, 76)-(265, 166); jaw, brows and chin lie within this box, with a margin of a few px
ASTRONAUT_FACE = (140.0, 60.0, 300.0, 215.0)


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def _one_line_error(r, *needles):
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.startswith("femtools:")]
    assert len(lines) == 1, r.output
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def _photo_frame(rgb: np.ndarray, source: str = "photo") -> Frame:
    """A colour-only Frame: all-NaN depth in the colour camera (focal 1.2 x the width)."""
    h, w = rgb.shape[:2]
    cam = Camera(fx=1.2 * w, fy=1.2 * w, cx=(w - 1) / 2, cy=(h - 1) / 2, width=w, height=h)
    a = rgb / 255.0 if rgb.dtype == np.uint8 else rgb
    return Frame(rgb=a, depth=np.full((h, w), np.nan), color_camera=cam, depth_camera=cam, source=source)


def _photo_folder(path, rgb):
    from femtools.rgbd.folder import write_folder

    return write_folder(path, [_photo_frame(rgb)])


@pytest.fixture(scope="module")
def astronaut_fit(small_build, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("astronaut")
    frames = _photo_folder(tmp / "astronaut", skimage_data.astronaut())
    r = _run("fit", small_build, frames, tmp / "fit", "--no-use-depth")
    assert r.exit_code == 0, r.output
    return tmp / "fit", frames, r.output


def test_the_astronaut_with_detected_landmarks_lands_on_the_face(astronaut_fit, small_build):
    from femtools.fitting.artifacts import read_fit
    from femtools.fitting.build import load_fit_build
    from femtools.fitting.fit_report import all_landmarks, fitted_landmarks
    from femtools.rgbd.landmarks2d import read_landmarks2d
    from femtools.rgbd.open import open_frame

    out, frames, output = astronaut_fit
    assert "fit: landmarks: detected by dlib" in output and "landmarks.csv" in output
    rec = json.loads((out / "fit.json").read_text())
    assert rec["landmarks"]["detected"] is True and rec["landmarks"]["predictor"] == "shape_predictor_68_face_landmarks.dat"
    assert rec["landmarks"]["dlib"] and "commercial" in rec["landmarks"]["licence"]
    # the file beside the fit: readable by femtools' own reader, naming the detector in its comments
    text = (out / "landmarks.csv").read_text()
    assert "# detector:" in text and "dlib " + rec["landmarks"]["dlib"] in text
    track = read_landmarks2d(out / "landmarks.csv")
    assert track.scheme == "ibug68" and track.points.shape == (1, 68, 2)
    assert "landmarks.csv" in json.loads((out / "options.json").read_text())["output"]["entries"]
    P = track.points[0]
    x0, y0, x1, y1 = ASTRONAUT_FACE
    assert ((P[:, 0] > x0) & (P[:, 0] < x1) & (P[:, 1] > y0) & (P[:, 1] < y1)).all(), P
    # the fit's projected inner landmarks against the detected ones, px of the 512x512 image
    b = load_fit_build(small_build)
    frame = open_frame(frames, landmarks=out / "landmarks.csv")
    fit = read_fit(out)
    fitted, _ = fitted_landmarks(b.full, frame, fit)
    d = fitted[:49] - all_landmarks(frame)[:49]
    rms = float(np.sqrt(np.nanmean(np.sum(d ** 2, axis=1))))
    assert rms <= 3.0, rms
    assert (out / "qa" / "figures" / "overlay.png").is_file()


def test_given_landmarks_are_not_detected_again(astronaut_fit, small_build, tmp_path):
    out, frames, _ = astronaut_fit
    r = _run("fit", small_build, frames, tmp_path / "fit", "--no-use-depth", "--landmarks", out / "landmarks.csv")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "fit" / "fit.json").read_text())["landmarks"] == {"detected": False}
    assert not (tmp_path / "fit" / "landmarks.csv").exists()


def test_without_the_extra_or_with_detection_off_the_frame_is_refused_as_before(small_build, tmp_path, no_dlib):
    frames = _photo_folder(tmp_path / "astronaut", skimage_data.astronaut())
    _one_line_error(_run("fit", small_build, frames, tmp_path / "fit", "--no-use-depth"),
                    "has no landmarks", "femtools[detect]")
    assert not (tmp_path / "fit").exists()


def test_detection_turned_off_refuses_the_frame(small_build, tmp_path):
    frames = _photo_folder(tmp_path / "astronaut", skimage_data.astronaut())
    _one_line_error(_run("fit", small_build, frames, tmp_path / "fit", "--no-use-depth", "--set",
                         "detect_enabled=false"), "has no landmarks")


def test_no_face_found_exits_2_naming_the_image(small_build, tmp_path):
    rng = np.random.default_rng(3)
    frames = _photo_folder(tmp_path / "noise", rng.integers(0, 256, (240, 320, 3), dtype=np.uint8))
    line = _one_line_error(_run("fit", small_build, frames, tmp_path / "fit"), "no face found")
    assert "color/000000.png" in line
    assert not (tmp_path / "fit").exists()


def test_a_face_too_small_for_the_detector_exits_2_with_the_sizes(small_build, tmp_path):
    from PIL import Image

    tiny = np.asarray(Image.fromarray(skimage_data.astronaut()).resize((180, 180), Image.BOX))
    canvas = np.full((960, 1280, 3), 200, np.uint8)
    canvas[400:580, 500:680] = tiny  # a face about 30 px wide
    frames = _photo_folder(tmp_path / "tiny", canvas)
    line = _one_line_error(_run("fit", small_build, frames, tmp_path / "fit"), "too small", "40 px needed",
                           "color/000000.png")
    width = int(line.split("its box is ")[1].split(" px")[0])
    assert 15 <= width < 40, line


def test_a_large_photo_is_searched_reduced_and_landmarked_at_full_resolution():
    """The astronaut 4x upscaled (2048x2048): the box is searched on a 512-wide copy, the 68
    points placed at full resolution agree with the 512 image's, scaled (within 1 px there)."""
    from PIL import Image

    from femtools.rgbd.detect import detect_face

    small = skimage_data.astronaut()
    big = np.asarray(Image.fromarray(small).resize((2048, 2048), Image.BICUBIC))
    a, b = detect_face(small), detect_face(big)
    np.testing.assert_allclose(b.box, (a.box + 0.5) * 4 - 0.5, atol=8)
    err = np.sqrt(np.mean(np.sum(((b.points + 0.5) / 4 - 0.5 - a.points) ** 2, axis=1)))
    assert err < 1.5, err


def test_detect_missing_detects_only_the_frames_without_landmarks_and_writes_them(tmp_path, monkeypatch):
    """The one helper of ``fit`` and of the multi-photo fit: only frames without landmarks are
    detected (kept in order, contour silhouette), the record names their boxes by frame index,
    the file holds those frames alone with the detector's comments; nothing when a file is given,
    detection is off, every frame has landmarks, or the extra is missing."""
    from dataclasses import replace

    from femtools.rgbd import detect
    from femtools.rgbd.landmarks2d import read_landmarks2d
    from femtools.rgbd.photos import read_image

    path = tmp_path / "astronaut.png"
    from PIL import Image

    Image.fromarray(skimage_data.astronaut()).save(path)
    bare = replace(read_image(path), index=3)
    marked = replace(bare, index=7).with_landmarks(np.full((68, 2), 250.0), "ibug68")
    d = detect.detect_missing([bare, marked], detect.DetectOptions())
    assert [f.index for f in d.frames] == [3, 7] and d.frames[1] is marked and set(d.found) == {3}
    got = d.frames[0]
    assert got.landmark_scheme == "ibug68" and got.landmark_contour == "silhouette"
    np.testing.assert_array_equal(got.landmarks, d.found[3].points)
    assert got.rgb8 is bare.rgb8 and got.rgb is bare.rgb  # the images shared, not checked and copied again
    x0, y0, x1, y1 = ASTRONAUT_FACE
    assert ((got.landmarks >= [x0, y0]) & (got.landmarks <= [x1, y1])).all()
    rec = d.record("landmarks.csv")
    assert rec["detected"] and rec["file"] == "landmarks.csv" and set(rec["boxes"]) == {3}
    assert rec["dlib"] and rec["licence"] == detect.LICENCE_NOTE
    detect.write_detected_landmarks(tmp_path / "landmarks.csv", d.frames, rec)
    track = read_landmarks2d(tmp_path / "landmarks.csv")
    assert list(track.frames) == [3] and track.contour == "silhouette"
    np.testing.assert_allclose(track.for_frame(3), got.landmarks)
    assert "dlib" in (tmp_path / "landmarks.csv").read_text().split("\nframe,")[0]
    assert detect.detect_missing([bare], detect.DetectOptions(), given="given.csv") is None
    assert detect.detect_missing([bare], detect.DetectOptions(enabled=False)) is None
    assert detect.detect_missing([marked]) is None

    def missing():
        raise detect.DetectorNotInstalledError("no dlib")

    monkeypatch.setattr(detect, "detector_info", missing)
    assert detect.detect_missing([bare]) is None


def test_a_photos_block_sums_are_made_once_and_shared_by_the_detector_and_the_pyramid(tmp_path):
    """A 1920-wide photo: the detector's search copy (at most 640 wide) and the fit's finest level
    (at least 640 wide) both reduce by 3; the frame sums its pixels once, exactly (the reshape's
    integer sums), and the level and the search copy are made from them."""
    from PIL import Image

    from femtools.fitting.frame_pyramid import downsample_frame
    from femtools.rgbd.detect import _reduced
    from femtools.rgbd.photos import block_sums_u8, read_image

    big = np.asarray(Image.fromarray(skimage_data.astronaut()).resize((1920, 1921), Image.BICUBIC))
    path = tmp_path / "big.png"
    Image.fromarray(big).save(path)
    f = read_image(path)
    assert f.depth.strides == (0, 0) and np.isnan(f.depth).all()
    for k in (3, 17):
        ref = big[:1921 // k * k, :1920 // k * k].reshape(1921 // k, k, 1920 // k, k, 3).sum(axis=(1, 3))
        np.testing.assert_array_equal(block_sums_u8(big, k), ref)
    small, k = _reduced(f, 640, path)
    assert k == 3 and list(f._sums) == [3]
    g = f.with_landmarks(np.full((68, 2), 900.0), "ibug68")
    level = downsample_frame(g, 1 / 3)
    assert list(f._sums) == [3] and g._sums is f._sums  # the pyramid found the detector's sums
    np.testing.assert_array_equal(np.rint(level.rgb * 255.0).astype(np.uint8), small)
    np.testing.assert_array_equal(level.rgb, f._sums[3] / (9 * 255.0))


def test_the_pyramid_keeps_the_arithmetic_of_the_reshape_for_small_blocks():
    """Levels at 1/2 and 1/4 are bit-identical to the block reshape they replace; larger blocks
    (a large photo) agree to rounding."""
    from femtools.fitting.frame_pyramid import EXACT_BLOCKS_UP_TO, _block_mean, _depth

    def reshape_blocks(a, k):
        h, w = (a.shape[0] // k) * k, (a.shape[1] // k) * k
        a = a[:h, :w]
        return a.reshape(h // k, k, w // k, k, *a.shape[2:]).swapaxes(1, 2).reshape(h // k, w // k, k * k,
                                                                                     *a.shape[2:])

    rng = np.random.default_rng(0)
    rgb = rng.random((481, 641, 3))
    depth = rng.uniform(500, 900, (481, 641))
    depth[rng.random(depth.shape) < 0.3] = np.nan
    for k in (2, 3, 4, 8, 16):
        ref = reshape_blocks(rgb, k).mean(axis=2)
        if k <= EXACT_BLOCKS_UP_TO:
            assert np.array_equal(_block_mean(rgb, k), ref)
        else:
            np.testing.assert_allclose(_block_mean(rgb, k), ref, rtol=0, atol=1e-13)
        b = reshape_blocks(depth, k)
        valid = np.isfinite(b)
        n = valid.sum(axis=2)
        with np.errstate(invalid="ignore"):
            mean = np.where(valid, b, 0.0).sum(axis=2) / np.maximum(n, 1)
            span = np.where(valid, b, -np.inf).max(axis=2) - np.where(valid, b, np.inf).min(axis=2)
        want = np.where((n * 2 >= k * k) & (span <= 20.0), mean, np.nan)
        assert np.array_equal(_depth(depth, k, 20.0), want, equal_nan=True)


# ----------------------------------------------------------------------------- sequences
@pytest.fixture(scope="module")
def face_frames(small_build, tmp_path_factory):
    """Synthetic 640x480 frames of one face near the camera, and a copy without landmarks."""
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    out = tmp_path_factory.mktemp("face_frames") / "frames"
    synth_frames_stage(small_build, out, preset_options("small", qa=False, n_frames=6, seed=5, scale=1.0,
                                                        pose_yaw_deg=20, pose_pitch_deg=10,
                                                        pose_distance_mm="500,600"))
    s = read_synth_frames(out).sequences[0]
    bare = out.parent / "bare"
    shutil.copytree(s.frames_dir, bare)
    (bare / "landmarks.csv").unlink()
    return s.frames_dir, bare


def _rms(a, b) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def test_box_reuse_gives_the_landmarks_of_a_search_per_frame(face_frames):
    from femtools.rgbd.detect import DetectOptions
    from femtools.rgbd.detect_sequence import SequenceDetector
    from femtools.rgbd.open import open_sequence

    seq = open_sequence(face_frames[1])
    reuse, search = SequenceDetector(DetectOptions()), SequenceDetector(DetectOptions(box_reuse=False))
    d = []
    for fr in seq:
        a, b = reuse(fr.rgb), search(fr.rgb)
        assert a is not None and b is not None
        d.append(_rms(a.points, b.points))
    assert np.median(d) <= 2.0 and max(d) <= 4.0, d
    assert reuse.n_search == 1 and reuse.n_box == len(seq) - 1, reuse.summary()
    assert search.n_search == len(seq) and search.n_box == 0


def test_track_detects_on_the_way_and_reuses_the_box(face_frames, small_build, tmp_path):
    from femtools.rgbd.detect import DetectOptions
    from femtools.rgbd.detect_sequence import SequenceDetector
    from femtools.rgbd.landmarks2d import read_landmarks2d
    from femtools.rgbd.open import open_sequence

    r = _run("track", small_build, face_frames[1], tmp_path / "track", "--set", "video=false")
    assert r.exit_code == 0, r.output
    assert "landmarks: detected dlib" in r.output
    rec = json.loads((tmp_path / "track" / "track.json").read_text())
    lm = rec["landmarks"]
    n = rec["summary"]["frames"]
    assert lm["detected"] and lm["frames_with_face"] == n and lm["detections_per_s"] > 0
    assert lm["box_reused"] >= n - 2 and lm["searched"] + lm["box_reused"] == n, lm
    assert rec["summary"]["lost"] == 0
    found = read_landmarks2d(tmp_path / "track" / "landmarks.csv")
    assert len(found) == n
    # each frame's landmarks from the reused box against a search of that frame
    search = SequenceDetector(DetectOptions(box_reuse=False))
    d = [_rms(found.for_frame(fr.index), search(fr.rgb).points) for fr in open_sequence(face_frames[1])]
    assert np.median(d) <= 2.0 and max(d) <= 4.0, d


def test_a_sequence_without_faces_is_refused_naming_the_detector(small_build, tmp_path):
    from femtools.rgbd.folder import write_folder

    rng = np.random.default_rng(1)
    frames = [_photo_frame(rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)) for _ in range(2)]
    frames = [Frame(rgb=f.rgb, depth=f.depth, color_camera=f.color_camera, depth_camera=f.depth_camera, index=i,
                    source="noise") for i, f in enumerate(frames)]
    write_folder(tmp_path / "noise", frames)
    with pytest.raises(InputError, match="no face found"):
        from femtools.tracking.stage import track_stage

        track_stage(small_build, tmp_path / "noise", tmp_path / "track")
    assert not (tmp_path / "track").exists()
