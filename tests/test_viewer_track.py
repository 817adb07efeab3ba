"""The track report's 3-D view: the scene (frames, pose, float32 targets, its size), the level it
shows, and in Chromium the ready contract, pixels, positions against the Python synthesis and
the view in step with the overlay video."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from femtools.fitting.build import load_fit_build
from femtools.tracking import report as track_report_module
from femtools.tracking.artifacts import read_track
from femtools.tracking.report import VIEW_MAX_VERTICES, track_scene, video_backend, view_level
from tests import browser_util as bu


@pytest.fixture(scope="module")
def tracked(small_build, small_frames, tmp_path_factory):
    """``femtools track`` of the small sequence (its report with the 3-D view): the output folder."""
    from femtools.tracking.stage import track_stage

    out = tmp_path_factory.mktemp("track_view") / "track"
    track_stage(small_build, small_frames / "seq_000", out)
    return out


def _scene_spec(out):
    js = (out / "qa" / "viewer" / "scene_track.js").read_text()
    return json.loads(js.split("] = ", 1)[1].rstrip().rstrip(";"))


def _expected(small_build, out):
    """The view's frames as Python synthesises them: ``(times, frames, posed (T, n, 3) mm)``."""
    t = read_track(out)
    a = t.arrays
    level = load_fit_build(small_build, levels=[t.meta["level"]]).level(t.meta["level"])
    keep = (a["status"] != 2) & np.isfinite(a["t"]).all(axis=1)
    S = level.model.synthesize(a["alpha"], a["beta"][keep])
    posed = np.einsum("fij,fnj->fni", a["R"][keep], S) + a["t"][keep][:, None, :]
    return a["frame"][keep], posed


def test_the_report_holds_the_animation_and_stays_small(small_build, tracked):
    spec = _scene_spec(tracked)
    anim = spec["animation"]
    frames, posed = _expected(small_build, tracked)
    assert len(anim["times"]) == len(frames) >= 3
    assert anim["targets"]["dtype"] == "f4"  # float16 would miss the 1e-3 mm check (module comment)
    assert spec["meshes"][0]["vertices"]["shape"] == [posed.shape[1], 3]
    assert np.allclose(np.asarray(anim["R"]).reshape(-1, 3, 3)[0] @ np.asarray(anim["R"]).reshape(-1, 3, 3)[0].T,
                       np.eye(3), atol=1e-9)
    assert spec["up"] == [0.0, -1.0, 0.0] and spec["camera"]["width"] > 0
    size_mb = sum(p.stat().st_size for p in (tracked / "qa").rglob("*") if p.is_file()) / 1e6
    assert size_mb < 10, size_mb
    page = (tracked / "qa" / "index.html").read_text()
    assert "viewer/track.js" in page and 'data-femtools-scene="track"' in page


def test_lost_frames_are_left_out_and_a_track_without_frames_has_no_view(small_build, tracked):
    t = read_track(tracked)
    level = load_fit_build(small_build, levels=[t.meta["level"]]).level(t.meta["level"])
    a = dict(t.arrays)
    a["status"] = a["status"].copy()
    a["status"][1] = 2  # lost
    scene = track_scene(level, a)
    assert scene.summary()["animation"]["frames"] == len(a["frame"]) - 1
    a["status"][:] = 2
    assert track_scene(level, a) is None


def test_video_frames_map_to_the_frame_the_view_holds(small_build, tracked, tmp_path):
    from femtools.tracking.report import OverlayVideo

    t = read_track(tracked)
    level = load_fit_build(small_build, levels=[t.meta["level"]]).level(t.meta["level"])
    a = dict(t.arrays)
    a["status"] = a["status"].copy()
    a["status"][1] = 2  # lost: the view holds frame 0 through it
    mp4 = OverlayVideo(tmp_path, 30.0, backend="mp4")
    mp4.frames, mp4.n = [int(f) for f in a["frame"]], len(a["frame"])
    spec = json.loads(track_scene(level, a, video=mp4).to_js("track").split("] = ", 1)[1].rstrip().rstrip(";"))
    index = np.frombuffer(base64.b64decode(spec["arrays"]["video_index"]["b64"]), "<u4")
    assert index.tolist() == [0, 0] + list(range(1, len(a["frame"]) - 1))
    gif = OverlayVideo(tmp_path, 30.0, backend="gif")
    gif.frames, gif.n = mp4.frames, mp4.n
    assert "video_index" not in track_scene(level, a, video=gif).summary().get("arrays", {})  # a GIF cannot be seeked


def test_a_level_above_the_budget_is_shown_on_a_coarser_one(small_build, monkeypatch):
    fb = load_fit_build(small_build, levels=["2000"])
    assert view_level(fb, "2000").name == "2000"
    monkeypatch.setattr(track_report_module, "VIEW_MAX_VERTICES", 1200)
    lvl = view_level(fb, "2000")
    assert lvl.name == "1000" and lvl.n_vertices <= 1200
    assert VIEW_MAX_VERTICES >= 4000


@pytest.mark.browser
def test_track_view_in_chromium(browser, small_build, tracked):
    frames, posed = _expected(small_build, tracked)
    times = _scene_spec(tracked)["animation"]["times"]
    page, log = bu.open_page(browser, tracked / "qa" / "index.html")
    try:
        assert bu.wait_ready(page, "track") > 0
        first = bu.canvas_pixels(page, "track")
        assert bu.not_blank(first)
        # vertex positions at three frames equal the synthesis, posed in the camera axes
        for f in (0, len(times) // 2, len(times) - 1):
            page.evaluate("s => window.femtoolsViewers.track.setTime(s)", times[f])
            got = bu.viewer_positions(page, "track", "face", world=True)
            assert np.abs(got - posed[f]).max() < 1e-3, (f, np.abs(got - posed[f]).max())
        # moving the time slider changes the rendered pixels
        page.evaluate("s => window.femtoolsViewers.track.setTime(s)", times[0])
        before = bu.canvas_pixels(page, "track")
        slider = f'{bu.container("track")} input[data-action="time"]'
        page.eval_on_selector(slider, "(el, s) => { el.value = s; el.dispatchEvent(new Event('input')); }", times[-1])
        after = bu.canvas_pixels(page, "track")
        assert np.abs(after.astype(int) - before).sum() > 0
        assert page.evaluate("window.femtoolsViewers.track.time()") == pytest.approx(times[-1])
        assert log.errors == [], log.errors
    finally:
        page.close()


@pytest.mark.browser
@pytest.mark.skipif(video_backend() != "mp4", reason="imageio-ffmpeg is not installed: the overlay is a GIF, "
                                                     "which a page cannot seek (pip install -e '.[video]')")
def test_track_view_follows_the_overlay_video(browser, tracked):
    spec = _scene_spec(tracked)
    times = spec["animation"]["times"]
    page, log = bu.open_page(browser, tracked / "qa" / "index.html")
    try:
        bu.wait_ready(page, "track")
        page.wait_for_selector(f'{bu.container("track")}[data-femtools-video-sync="ready"]', state="attached")
        video = 'video[data-femtools-video="track"]'
        page.wait_for_function(f"document.querySelector('{video}').readyState >= 2", timeout=bu.READY_TIMEOUT_MS)
        index = page.evaluate("Array.from(window.femtoolsViewers.track.arrays.video_index.data)")
        fps = page.evaluate("window.femtoolsViewers.track.arrays.video_fps.data[0]")
        assert len(index) >= 3
        # seeking the video moves the view to the video frame's animation frame
        last = len(index) - 1
        page.evaluate(f"""() => new Promise(ok => {{ const v = document.querySelector('{video}');
            v.addEventListener('seeked', () => setTimeout(ok, 50), {{once: true}}); v.currentTime = {(last + 0.5) / fps}; }})""")
        assert page.evaluate("window.femtoolsViewers.track.time()") == pytest.approx(times[index[last]])
        # the view's slider seeks the video to the frame the view shows
        slider = f'{bu.container("track")} input[data-action="time"]'
        page.evaluate(f"""() => new Promise(ok => {{ const v = document.querySelector('{video}');
            v.addEventListener('seeked', () => setTimeout(ok, 50), {{once: true}});
            const el = document.querySelector('{slider}'); el.value = {times[0]}; el.dispatchEvent(new Event('input')); }})""")
        t = page.evaluate(f"document.querySelector('{video}').currentTime")
        assert int(t * fps) == 0 and page.evaluate("window.femtoolsViewers.track.time()") == pytest.approx(times[0])
        # the view's Play button plays the video; at its end the view shows the video's last frame
        page.click(f'{bu.container("track")} button[data-action="play"]')
        page.wait_for_function(f"document.querySelector('{video}').ended", timeout=bu.READY_TIMEOUT_MS)
        page.wait_for_timeout(100)
        assert page.evaluate("window.femtoolsViewers.track.time()") == pytest.approx(times[index[last]])
        assert log.errors == [], log.errors
    finally:
        page.close()


@pytest.mark.browser
@pytest.mark.skipif(video_backend() != "mp4", reason="imageio-ffmpeg is not installed: no MP4 overlay to seek")
def test_track_view_served_by_femtools_view(browser, tracked):
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "femtools_cli.main", "view", str(tracked), "--no-browser"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().split(" at ", 1)[1].split(" ", 1)[0]
        page = browser.new_page()
        log = bu.PageLog()
        page.on("console", lambda m: m.type == "error" and log.errors.append(m.text))
        page.goto(url)
        assert bu.wait_ready(page, "track") > 0
        video = 'video[data-femtools-video="track"]'
        page.wait_for_function(f"document.querySelector('{video}').readyState >= 2", timeout=bu.READY_TIMEOUT_MS)
        # over http the video seeks by byte ranges (femtools view answers them)
        fps = page.evaluate("window.femtoolsViewers.track.arrays.video_fps.data[0]")
        page.evaluate(f"""() => new Promise(ok => {{ const v = document.querySelector('{video}');
            v.addEventListener('seeked', () => setTimeout(ok, 50), {{once: true}}); v.currentTime = {2.5 / fps}; }})""")
        index = page.evaluate("Array.from(window.femtoolsViewers.track.arrays.video_index.data)")
        times = page.evaluate("window.femtoolsViewers.track.spec.animation.times")
        assert page.evaluate("window.femtoolsViewers.track.time()") == pytest.approx(times[index[2]])
        assert log.errors == [], log.errors
        page.close()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
    assert proc.returncode == 0
