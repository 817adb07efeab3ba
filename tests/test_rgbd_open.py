"""Landmark files as `femtools fit` and `femtools track` open them (femtools.rgbd.open): a .pts
file's name is not a frame number unless it is a documented per-frame name, one image's landmarks
apply to the frame being fitted and are refused for a sequence, and messages about landmarks name
the landmark file, not an image (issue 17, items 6 and 11).

The frames are the session's ``small_frames`` (one 4-frame 160x120 synth-frames sequence).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from femtools.errors import InputError


@pytest.fixture(scope="module")
def folder(small_frames):
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    return read_synth_frames(small_frames).sequences[0].frames_dir


@pytest.fixture(scope="module")
def track68(folder):
    """The folder's landmarks as iBUG 68 (what a detector's .pts holds; the 2 points inner49 drops: NaN)."""
    from femtools.rgbd.landmarks2d import LandmarkTrack, read_landmarks2d
    from femtools.semantics.schema import CONTOUR_IBUG, INNER49

    t = read_landmarks2d(folder / "landmarks.csv", max_missing=1.0)
    order = [i - 1 for _, _, i in INNER49] + [i - 1 for i in CONTOUR_IBUG]
    P = np.full((len(t), 68, 2), np.nan)
    P[:, order] = t.points
    return LandmarkTrack(frames=t.frames, points=P, scheme="ibug68", source="test")


def _pts(path, track68, k):
    from femtools.rgbd.landmarks2d import write_pts

    path.parent.mkdir(parents=True, exist_ok=True)
    return write_pts(path, track68.points[k])


def _csv(path, track68, frames=None, points=None):
    from femtools.rgbd.landmarks2d import LandmarkTrack, write_landmarks2d

    t = LandmarkTrack(frames=track68.frames if frames is None else frames,
                      points=track68.points if points is None else points, scheme="ibug68", source="test")
    return write_landmarks2d(path, t)


def test_pts_frame_numbers_come_only_from_the_documented_names(tmp_path, track68):
    from femtools.rgbd.landmarks2d import pts_frame_number, read_landmarks2d

    names = {"000012.pts": 12, "frame_00012.pts": 12, "frame_00012_rgb.pts": 12, "FRAME_00003_RGB.PTS": 3,
             "subject02.pts": None, "frame_00012_depth.pts": None, "12a.pts": None, "img_0004.pts": None}
    for name, n in names.items():
        assert pts_frame_number(tmp_path / name) == n, name
    # a .pts holds one image: its landmarks are any frame's (the frame being fitted)
    t = read_landmarks2d(_pts(tmp_path / "subject02.pts", track68, 1))
    assert t.single and len(t) == 1
    for n in (0, 2, 6):
        np.testing.assert_array_equal(t.for_frame(n), t.points[0])


def test_open_frame_gives_a_single_pts_to_the_frame_opened(tmp_path, folder, track68):
    from femtools.rgbd.open import open_frame

    pts = _pts(tmp_path / "subject02.pts", track68, 1)
    for index, want in ((None, 0), (0, 0), (3, 3)):
        fr = open_frame(folder, index=index, landmarks=pts)
        assert fr.index == want and fr.landmark_scheme == "ibug68"
        np.testing.assert_allclose(fr.landmarks, track68.points[1], equal_nan=True, atol=1e-5)


def test_open_sequence_refuses_one_image_landmarks_for_several_frames(tmp_path, folder, track68):
    from femtools.rgbd.folder import read_folder
    from femtools.rgbd.open import open_sequence

    for name in ("subject02.pts", "000000.pts"):
        pts = _pts(tmp_path / name, track68, 0)
        with pytest.raises(InputError, match="landmarks of one image") as e:
            open_sequence(folder, landmarks=pts)
        assert e.value.path == str(pts)
        with pytest.raises(InputError, match="landmarks of one image"):
            read_folder(folder, landmarks=pts)
    # a one-frame sequence takes it
    one = tmp_path / "one"
    shutil.copytree(folder, one)
    for sub in ("color", "depth"):
        for p in (one / sub).iterdir():
            if p.stem != "000002":
                p.unlink()
    seq = open_sequence(one, landmarks=pts)
    assert seq.numbers == (2,)
    np.testing.assert_allclose(seq[0].landmarks, track68.points[0], equal_nan=True, atol=1e-5)


def test_per_frame_pts_are_matched_by_their_documented_names_only(tmp_path, folder, track68):
    from femtools.rgbd.biwi import write_biwi
    from femtools.rgbd.open import open_frame, open_sequence

    per = tmp_path / "per"
    shutil.copytree(folder, per)
    (per / "landmarks.csv").unlink()
    for k, n in enumerate(track68.frames):
        _pts(per / "landmarks" / f"{n:06d}.pts", track68, k)
    seq = open_sequence(per)
    np.testing.assert_allclose(seq[2].landmarks, track68.points[2], equal_nan=True, atol=1e-5)
    # another name there is refused, naming it (it was read as frame 2: the digits in its name)
    stray = _pts(per / "landmarks" / "subject02.pts", track68, 0)
    for opener in (open_sequence, open_frame):
        with pytest.raises(InputError, match="not named by its frame number") as e:
            opener(per)
        assert e.value.path == str(stray)
    stray.unlink()
    _pts(per / "landmarks" / "frame_00002.pts", track68, 0)
    with pytest.raises(InputError, match="frame 2 has a second landmark file"):
        open_sequence(per)
    # Biwi: the colour image's stem (frame_00001_rgb.pts) or frame_00001.pts beside the frames
    bw = write_biwi(tmp_path / "biwi" / "01", list(open_sequence(folder)))
    for k, n in enumerate(track68.frames):
        _pts(bw / (f"frame_{n:05d}_rgb.pts" if k % 2 else f"frame_{n:05d}.pts"), track68, k)
    b = open_sequence(bw)
    for k in range(len(track68)):
        np.testing.assert_allclose(b[k].landmarks, track68.points[k], equal_nan=True, atol=1e-5)
    np.testing.assert_allclose(open_frame(bw, index=3).landmarks, track68.points[3], equal_nan=True, atol=1e-5)


def test_landmark_problems_name_the_landmark_file(tmp_path, folder, track68):
    """Frame numbers that match none of the sequence's, a frame the file lacks and all-NaN
    landmarks name the landmark file (they named depth/000000.png, or passed silently)."""
    from femtools.rgbd.open import open_frame, open_sequence

    shifted = _csv(tmp_path / "shifted.csv", track68, frames=track68.frames + 5)
    for opener in (open_sequence, open_frame):
        with pytest.raises(InputError, match=r"frames 5\.\.8") as e:
            opener(folder, landmarks=shifted)
        assert e.value.path == str(shifted)
    only0 = _csv(tmp_path / "only0.csv", track68, frames=track68.frames[:1], points=track68.points[:1])
    with pytest.raises(InputError, match="no landmarks for frame 2") as e:
        open_frame(folder, index=2, landmarks=only0)
    assert e.value.path == str(only0)
    assert len(open_sequence(folder, landmarks=only0)) == 4  # partly covered: the tracker flags the rest
    nan = _csv(tmp_path / "allnan.csv", track68, points=np.full_like(track68.points, np.nan))
    with pytest.raises(InputError, match="every landmark") as e:
        open_sequence(folder, landmarks=nan)
    assert e.value.path == str(nan)
    with pytest.raises(InputError, match="all 68 landmarks are missing") as e:
        open_frame(folder, landmarks=nan)
    assert e.value.path == f"{nan} (frame 0)"
    pts = _pts(tmp_path / "nan.pts", type(track68)(frames=[0], points=np.full((1, 68, 2), np.nan), scheme="ibug68"), 0)
    with pytest.raises(InputError, match="all 68 landmarks are missing") as e:
        open_frame(folder, landmarks=pts)
    assert e.value.path == str(pts)


# ------------------------------------------------------------------------------------ femtools fit
FIT_ARGS = ["--level-schedule", "500", "--image-widths", "80", "--rounds", "2", "--iterations-per-round", "3",
            "--appearance-levels", "", "--photometric-levels", ""]


def test_fit_cli_takes_a_single_pts_for_its_frame_and_names_landmark_files(small_build, folder, track68, tmp_path,
                                                                          monkeypatch):
    from click.testing import CliRunner

    from femtools_cli.main import main

    _pts(tmp_path / "subject02.pts", track68, 0)
    out = tmp_path / "fit"
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(main, ["fit", str(small_build), str(folder), str(out), "--landmarks", "subject02.pts",
                                  *FIT_ARGS])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "fit.json").read_text())["frame"]["index"] == 0
    nan = _csv(tmp_path / "allnan.csv", track68, points=np.full_like(track68.points, np.nan))
    shifted = _csv(tmp_path / "shifted.csv", track68, frames=track68.frames + 5)
    for lm, frame_index, words in ((nan, "0", "allnan.csv (frame 0): all 68 landmarks are missing"),
                                   (shifted, "0", "shifted.csv: has no landmarks for frame 0 (it lists frames 5..8)")):
        r = CliRunner().invoke(main, ["fit", str(small_build), str(folder), str(tmp_path / "x"), "--landmarks",
                                      str(lm), "--frame-index", frame_index, *FIT_ARGS])
        assert r.exit_code == 2 and words in r.output and "depth" not in r.output, r.output
        assert not (tmp_path / "x").exists()
