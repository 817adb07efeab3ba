"""`femtools track` on faulty input (issue 17, items 5, 6 and 15): a track with too few frames
fitted is written with status failed and exits 4; one image's landmarks (.pts) are refused for a
sequence; an unreadable frame in the middle is skipped as a gap (``--bad-frames skip``) or stops
the track keeping the frames before it (``stop``), in a frame folder and in a Biwi sequence.

The session's small build and its 4-frame 160x120 synth-frames sequence; about 2 s a track
(``--identity-source level``).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from femtools.errors import InputError
from femtools.tracking.options import TrackOptions

FAST = ["--no-video", "--identity-source", "level"]


@pytest.fixture(scope="module")
def folder(small_frames):
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames

    return read_synth_frames(small_frames).sequences[0].frames_dir


def _track(build, seq, out, *args):
    from click.testing import CliRunner

    from femtools_cli.main import main

    return CliRunner().invoke(main, ["track", str(build), str(seq), str(out), *FAST, *args])


def _landmarks(folder, path, keep):
    """``folder``'s landmarks.csv with only the frames in ``keep``."""
    from femtools.rgbd.landmarks2d import LandmarkTrack, read_landmarks2d, write_landmarks2d

    t = read_landmarks2d(folder / "landmarks.csv", max_missing=1.0)
    sel = np.isin(t.frames, keep)
    return write_landmarks2d(path, LandmarkTrack(frames=t.frames[sel], points=t.points[sel], scheme=t.scheme,
                                                 source="test"))


def test_too_few_frames_fitted_is_a_failed_track(small_build, folder, tmp_path):
    from femtools.tracking.artifacts import read_track
    from femtools.tracking.stage import EXIT_STATUS

    lm = _landmarks(folder, tmp_path / "only0.csv", [0])  # frames 1-3 have none: lost
    out = tmp_path / "t"
    r = _track(small_build, folder, out, "--landmarks", str(lm))
    assert r.exit_code == EXIT_STATUS["failed"] == 4, r.output
    assert "track: error: track failed: only 1 of 4 frames tracked or re-initialised (25%)" in r.output
    t = read_track(out)  # written all the same, for inspection
    assert t.meta["status"] == "failed" and t.summary["status"] == "failed" and "25%" in t.meta["reason"]
    assert t.summary["lost"] == 3 and len(t.frames) == 4
    # the share is an option: 25% passes at 0.2
    r = _track(small_build, folder, tmp_path / "t2", "--landmarks", str(lm), "--min-tracked-fraction", "0.2")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "t2" / "track.json").read_text())["status"] == "ok"


def test_no_frame_fitted_fails_whatever_the_share(small_build, small_frames):
    from femtools.fitting.build import load_fit_build
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames
    from femtools.tracking.options import LostOptions
    from femtools.tracking.track import track

    s = read_synth_frames(small_frames).sequences[0]
    o = TrackOptions(identity_source="level", lost=LostOptions(landmark_rms_px=1e-6), min_tracked_fraction=0.0)
    r = track(load_fit_build(small_build), s.frames(), o)
    assert r.counts()["lost"] == 4 and r.status == "failed" and "no frame was tracked or re-initialised" in r.reason
    assert r.summary()["status"] == "failed"
    with pytest.raises(Exception, match="min_tracked_fraction"):
        TrackOptions(min_tracked_fraction=float("nan"))
    with pytest.raises(Exception, match="bad_frames"):
        TrackOptions(bad_frames="ignore")


def test_one_image_landmarks_are_refused_for_a_sequence(small_build, folder, tmp_path):
    """The issue's case: a one-frame .pts for a 4-frame sequence tracked 0 frames and exited 0."""
    from femtools.rgbd.landmarks2d import read_landmarks2d, write_pts
    from femtools.semantics.schema import CONTOUR_IBUG, INNER49

    t = read_landmarks2d(folder / "landmarks.csv", max_missing=1.0)
    P = np.full((68, 2), np.nan)
    P[[i - 1 for _, _, i in INNER49] + [i - 1 for i in CONTOUR_IBUG]] = t.points[0]
    pts = write_pts(tmp_path / "subject02.pts", P)
    r = _track(small_build, folder, tmp_path / "t", "--landmarks", str(pts))
    assert r.exit_code == 2, r.output
    assert f"{pts}: holds the landmarks of one image (a .pts file), but {folder} has 4 frames" in r.output
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize("damage", ["truncated depth PNG", "corrupt colour PNG"])
def test_an_unreadable_frame_in_the_middle_is_skipped_as_a_gap(small_build, folder, tmp_path, damage):
    from femtools.tracking.artifacts import read_track

    bad = tmp_path / "bad"
    shutil.copytree(folder, bad)
    if damage == "truncated depth PNG":
        p = bad / "depth" / "000002.png"
        p.write_bytes(p.read_bytes()[:300])
    else:
        p = bad / "color" / "000002.png"
        p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)
    out = tmp_path / "t"
    r = _track(small_build, bad, out)
    assert r.exit_code == 0, r.output
    assert f"track: warning: frame 2 unreadable, skipped (a gap): {p}: not a readable image" in r.output
    t = read_track(out)
    assert t.meta["status"] == "ok" and t.summary["bad_frames"] == 1 and t.summary["source_frames"] == 4
    assert [b["frame"] for b in t.meta["bad_frames"]] == [2]
    assert (out / t.meta["bad_frames"][0]["file"]).resolve() == p.resolve()
    assert t.arrays["frame"].tolist() == [0, 1, 3] and t.arrays["gap"].tolist() == [0, 0, 1]
    assert [f["status"] for f in t.frames] == ["reinit", "tracked", "tracked"]


def test_bad_frames_stop_keeps_the_frames_before(small_build, folder, tmp_path):
    from femtools.tracking.artifacts import read_track

    bad = tmp_path / "bad"
    shutil.copytree(folder, bad)
    p = bad / "depth" / "000002.png"
    p.write_bytes(p.read_bytes()[:300])
    out = tmp_path / "t"
    r = _track(small_build, bad, out, "--bad-frames", "stop")
    assert r.exit_code == 2, r.output
    assert f"track: error: track stopped: unreadable frame 2 ({p}: not a readable image" in r.output
    t = read_track(out)
    assert t.meta["status"] == "stopped" and t.arrays["frame"].tolist() == [0, 1]
    # a bad first frame: nothing to keep, the reader's error as it is, nothing written
    (bad / "color" / "000000.png").write_bytes(b"not a png")
    r = _track(small_build, bad, tmp_path / "t0", "--bad-frames", "stop")
    assert r.exit_code == 2 and f"femtools: input error: {bad / 'color' / '000000.png'}: not a readable image" \
        in r.output, r.output
    assert not (tmp_path / "t0").exists()


def test_a_truncated_biwi_depth_file_is_skipped(small_build, folder, tmp_path):
    from femtools.fitting.build import load_fit_build
    from femtools.rgbd.biwi import write_biwi
    from femtools.rgbd.open import open_sequence
    from femtools.tracking.track import track

    bw = write_biwi(tmp_path / "01", list(open_sequence(folder)))
    p = bw / "frame_00001_depth.bin"
    p.write_bytes(p.read_bytes()[:-6])
    seq = open_sequence(bw, landmarks=folder / "landmarks.csv")
    o = TrackOptions(identity_source="level", video=False)
    r = track(load_fit_build(small_build), seq, o)
    assert r.status == "ok" and [b["frame"] for b in r.bad_frames] == [1] and "truncated" in r.bad_frames[0]["problem"]
    assert [f.frame for f in r.frames] == [0, 2, 3] and r.frames[1].gap == 1
    with pytest.raises(InputError, match="truncated"):
        list(seq)  # the reader itself still refuses the frame


def test_an_unreliable_or_diverged_identity_fit_is_not_an_ok_track(small_build, small_frames):
    """The identity of --identity-source fit is the whole fit of the first frame: when that fit is
    unreliable (its checks warned) the track says so (status unreliable, exit 5 as fit's), and a
    diverged one fails the track, instead of an 'ok' track of someone else's face."""
    import dataclasses

    from femtools.fitting.build import load_fit_build
    from femtools.rgbd.synth_frames_artifacts import read_synth_frames
    from femtools.tracking.stage import EXIT_STATUS
    from femtools.tracking.track import track

    build = load_fit_build(small_build)
    frames = read_synth_frames(small_frames).sequences[0].frames()
    o = TrackOptions(identity_source="level")
    ok = track(build, frames, o)
    assert ok.status == "ok"
    warned = {"status": "unreliable", "reason": "the depth at the landmarks is 0.66 of where they put the face",
              "warnings": ["the depth at the landmarks is 0.66 of where they put the face"]}
    r = track(build, frames, o, identity=dataclasses.replace(ok.identity, info={**ok.identity.info, **warned}))
    assert r.status == "unreliable" and "0.66" in r.reason and EXIT_STATUS[r.status] == 5
    assert r.summary()["status"] == "unreliable"
    r = track(build, frames, o, identity=dataclasses.replace(ok.identity, info={"status": "diverged", "reason": "x"}))
    assert r.status == "failed" and "diverged" in r.reason
