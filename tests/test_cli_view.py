"""``femtools view``: a report served on 127.0.0.1 (a real server in a subprocess), its bad input."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from femtools.reporting.report import Report

ROOT = Path(__file__).resolve().parents[1]


def _femtools(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "femtools_cli.main", *args], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kwargs)


@pytest.fixture
def output(tmp_path):
    """An output folder as a track writes it: OUT/qa/ (the report) beside OUT/overlay.mp4."""
    out = tmp_path / "out"
    r = Report("served")
    r.add_paragraph("hello from the report")
    r.add_link("video", "../overlay.mp4")
    r.write(out / "qa")
    (out / "overlay.mp4").write_bytes(bytes(range(256)) * 4)
    return out


def _serve(path):
    proc = _femtools("view", str(path), "--no-browser")
    line = proc.stdout.readline()
    assert line.startswith("view: serving"), (line, proc.stderr.read() if proc.poll() is not None else "")
    return proc, line.split(" at ", 1)[1].split(" ", 1)[0]


def test_serves_the_report_and_its_output_and_stops_on_ctrl_c(output):
    proc, url = _serve(output)
    try:
        assert url.startswith("http://127.0.0.1:") and url.endswith("/qa/index.html")
        with urllib.request.urlopen(url, timeout=30) as resp:
            assert resp.status == 200 and "hello from the report" in resp.read().decode()
        base = url.rsplit("/qa/", 1)[0]
        with urllib.request.urlopen(f"{base}/qa/report.json", timeout=30) as resp:
            assert resp.status == 200
        # the video beside the report folder, by byte ranges as a <video> seeks
        req = urllib.request.Request(f"{base}/overlay.mp4", headers={"Range": "bytes=10-19"})
        with urllib.request.urlopen(req, timeout=30) as resp:
            assert resp.status == 206 and resp.read() == bytes(range(10, 20))
            assert resp.headers["Content-Range"] == "bytes 10-19/1024"
        req = urllib.request.Request(f"{base}/overlay.mp4", headers={"Range": "bytes=-4"})
        with urllib.request.urlopen(req, timeout=30) as resp:
            assert resp.read() == bytes(range(252, 256))
        with urllib.request.urlopen(f"{base}/overlay.mp4", timeout=30) as resp:
            assert resp.status == 200 and len(resp.read()) == 1024 and resp.headers["Accept-Ranges"] == "bytes"
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "view: stopped" in out


@pytest.mark.parametrize("given", ["folder", "qa", "index"])
def test_finds_the_page_from_each_kind_of_path(output, given):
    path = {"folder": output, "qa": output / "qa", "index": output / "qa" / "index.html"}[given]
    proc, url = _serve(path)
    try:
        assert url.endswith("/qa/index.html")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)


@pytest.mark.parametrize("case, message", [
    ("missing", "does not exist"),
    ("empty", "is not a femtools report: no index.html"),
    ("not_html", "is not a report page"),
    ("no_record", "no report.json beside it"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, case, message):
    path = tmp_path / case
    if case == "empty":
        path.mkdir()
    elif case == "not_html":
        path = tmp_path / "notes.txt"
        path.write_text("x")
    elif case == "no_record":
        path.mkdir()
        (path / "index.html").write_text("<html></html>")
    proc = _femtools("view", str(path), "--no-browser", env={**os.environ, "BROWSER": "false"})
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and str(path.name) in lines[0], err
