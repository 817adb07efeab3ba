"""``femtools synth-frames --format``: the same frames as JPEG, TUM and MP4, fitted and tracked.

The issue's test: synth-frames written as JPEG and TUM are fitted and tracked (``femtools fit``,
``femtools track``) to within 10 % of the generic-folder figures. TUM's depth is registered to
the colour camera (the writer reprojects synth-frames' depth-camera depth, as a Kinect's
registration does), which moves depth to the nearest colour pixel and so raises the depth
residual itself (measured 0.83 -> 1.02 mm on the fit): TUM's depth figures are held against the
same frames registered into a generic folder, its landmark and truth figures against the
generic folder. The MP4 has colour only (its sidecars carry the landmarks and the camera): it is
held against the folder fitted without depth (``--no-use-depth``), and its track's landmark
figures against the folder's.
"""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from femtools.rgbd.synth_frames import preset_options, synth_frames_stage
from femtools.rgbd.synth_frames_artifacts import read_synth_frames
from femtools_cli.main import main


def _run(*args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return r


@pytest.fixture(scope="module")
def outputs(small_build, tmp_path_factory):
    from femtools.rgbd.folder import write_folder
    from femtools.rgbd.frame import register_depth_to_color

    tmp = tmp_path_factory.mktemp("formats")
    out = {}
    for fmt in ("folder", "jpeg", "tum", "mp4"):
        out[fmt] = synth_frames_stage(small_build, tmp / fmt, preset_options("small", qa=False, format=fmt)).out_dir
    seq = read_synth_frames(out["folder"]).sequences[0].frames()
    out["registered"] = write_folder(tmp / "registered", (register_depth_to_color(f) for f in seq))
    return tmp, out


@pytest.fixture(scope="module")
def figures(small_build, outputs):
    """fit.json and track.json figures, and the fit's truth error, of each readable format."""
    from femtools.fitting.artifacts import read_fit
    from femtools.fitting.build import load_fit_build
    from femtools.tracking.artifacts import read_track

    tmp, out = outputs
    fb = load_fit_build(small_build)
    V = np.asarray(read_synth_frames(out["folder"]).sequences[0].vertices(), np.float64)
    figs = {}
    for fmt in ("folder", "jpeg", "tum", "registered"):
        src = out[fmt] if fmt == "registered" else out[fmt] / "seq_000"
        _run("fit", small_build, src, tmp / f"fit_{fmt}")
        _run("track", small_build, src, tmp / f"track_{fmt}", "--no-video")
        f, t = read_fit(tmp / f"fit_{fmt}"), read_track(tmp / f"track_{fmt}")
        P = fb.full.model.synthesize(f.alpha, f.beta) @ f.R.T + f.t
        err = np.linalg.norm(P - V[0], axis=1)[fb.full.face_region]
        figs[fmt] = {"fit_landmark_rms_px": f.record["landmark_rms_px"], "fit_depth_rms_mm": f.record["depth_rms_mm"],
                     "fit_truth_mm": float(np.median(err)),
                     "track_landmark_rms_px": t.summary["landmark_rms_px_median"],
                     "track_depth_rms_mm": t.summary["depth_rms_mm_median"], "track_status": t.summary["status"]}
    for fmt, src in (("folder_colour", out["folder"] / "seq_000"), ("mp4", out["mp4"] / "seq_000.mp4")):
        _run("fit", small_build, src, tmp / f"fit_{fmt}", *(["--no-use-depth"] if fmt == "folder_colour" else []))
        f = read_fit(tmp / f"fit_{fmt}")
        P = fb.full.model.synthesize(f.alpha, f.beta) @ f.R.T + f.t
        figs[fmt] = {"fit_landmark_rms_px": f.record["landmark_rms_px"],
                     "fit_truth_mm": float(np.median(np.linalg.norm(P - V[0], axis=1)[fb.full.face_region]))}
    _run("track", small_build, out["mp4"] / "seq_000.mp4", tmp / "track_mp4", "--no-video")
    t = read_track(tmp / "track_mp4")
    figs["mp4"].update(track_landmark_rms_px=t.summary["landmark_rms_px_median"], track_status=t.summary["status"])
    return figs


def _close(a, b, rel=0.10):
    return abs(a - b) <= rel * abs(b)


def test_jpeg_is_fitted_and_tracked_as_the_folder(figures):
    f, j = figures["folder"], figures["jpeg"]
    assert j["track_status"] == "ok"
    for k in ("fit_landmark_rms_px", "fit_depth_rms_mm", "track_landmark_rms_px", "track_depth_rms_mm"):
        assert _close(j[k], f[k]), (k, j[k], f[k])
    assert j["fit_truth_mm"] < 1.5 * f["fit_truth_mm"] + 0.1, (j, f)


def test_tum_is_fitted_and_tracked_as_the_folder(figures):
    f, r, t = figures["folder"], figures["registered"], figures["tum"]
    assert t["track_status"] == "ok"
    for k in ("fit_landmark_rms_px", "track_landmark_rms_px"):
        assert _close(t[k], f[k]), (k, t[k], f[k])
    for k in ("fit_depth_rms_mm", "track_depth_rms_mm"):
        assert _close(t[k], r[k]), (k, t[k], r[k])
    # a median truth error of a few tenths of a mm: within 10 % of the registered folder's or 0.1 mm
    assert abs(t["fit_truth_mm"] - r["fit_truth_mm"]) <= max(0.1 * r["fit_truth_mm"], 0.1), (t, r)


def test_mp4_is_fitted_and_tracked_as_the_folder_without_depth(figures):
    f, c, m = figures["folder"], figures["folder_colour"], figures["mp4"]
    assert m["track_status"] == "ok"
    assert _close(m["fit_landmark_rms_px"], c["fit_landmark_rms_px"]), (m, c)
    assert _close(m["track_landmark_rms_px"], f["track_landmark_rms_px"]), (m, f)
    assert m["fit_truth_mm"] < 1.1 * c["fit_truth_mm"] + 0.1, (m, c)


def test_every_format_reads_back(outputs):
    _, out = outputs
    ref = read_synth_frames(out["folder"]).sequences[0]
    for fmt in ("jpeg", "tum", "mp4"):
        s = read_synth_frames(out[fmt]).sequences[0]
        assert s.format == fmt and s.n_frames == ref.n_frames
        np.testing.assert_array_equal(s.truth()["alpha"], ref.truth()["alpha"])
    tum = read_synth_frames(out["tum"]).sequences[0].frames()
    assert len(tum) == ref.n_frames and tum[0].is_registered and tum[0].landmarks is not None
    assert tum[1].timestamp == pytest.approx(1 / 30, abs=1e-6)
    jpg = read_synth_frames(out["jpeg"]).sequences[0].frames()
    assert sorted(p.suffix for p in (out["jpeg"] / "seq_000" / "color").iterdir()) == [".jpg"] * ref.n_frames
    assert np.mean(np.abs(jpg[0].rgb - ref.frames()[0].rgb)) < 0.02  # JPEG at quality 95


def test_mp4_is_written_with_its_landmarks_and_camera(outputs):
    import av

    from femtools.geometry.camera import Camera
    from femtools.rgbd.landmarks2d import read_landmarks2d
    from femtools.rgbd.synth_frames_formats import mp4_sidecars

    _, out = outputs
    ref = read_synth_frames(out["folder"]).sequences[0].frames()
    video = out["mp4"] / "seq_000.mp4"
    with av.open(str(video)) as box:
        stream = box.streams.video[0]
        assert stream.codec_context.name == "h264" and float(stream.average_rate) == pytest.approx(30.0)
        frames = [f.to_ndarray(format="rgb24") for f in box.decode(stream)]
    assert len(frames) == len(ref)
    for a, b in zip(frames, ref):
        assert a.shape == b.rgb.shape
        assert np.mean(np.abs(a / 255.0 - b.rgb)) < 0.02  # H.264 at crf 10, 4:2:0
    side = mp4_sidecars(video)
    assert Camera.read(side["intrinsics"]) == ref[0].color_camera
    track = read_landmarks2d(side["landmarks"], max_missing=1.0)
    np.testing.assert_allclose(track.for_frame(2), ref[2].landmarks)


def test_cli_format_flag_and_biwi_needs_a_folder(small_build, tmp_path):
    r = _run("synth-frames", small_build, tmp_path / "f", "--preset", "small", "--format", "tum", "--no-qa")
    assert (tmp_path / "f" / "seq_000" / "rgb.txt").is_file(), r.output
    r = CliRunner().invoke(main, ["synth-frames", str(small_build), str(tmp_path / "g"), "--preset", "small",
                                  "--format", "mp4", "--biwi"])
    assert r.exit_code == 2 and "biwi needs format folder or jpeg" in r.output, r.output
