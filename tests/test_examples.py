"""The runnable examples double as smoke tests (each in a fresh interpreter, small settings)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = {
    "build_small_model.py": lambda tmp: [str(tmp / "out")],
    "mesh_qa.py": lambda tmp: [str(tmp / "qa_out")],  # its own mask mesh; only an output folder given
    "synth_preview.py": lambda tmp: [str(tmp / "preview.png"), "--small"],
    "synth_frames_preview.py": lambda tmp: [str(tmp / "frames.png"), "--small"],  # builds a small build in tmp
    "transfer_albedo.py": lambda tmp: [str(tmp / "out")],
}


def test_every_example_is_listed():
    assert sorted(p.name for p in (ROOT / "examples").glob("*.py")) == sorted(EXAMPLES)


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_example_runs(name, tmp_path):
    args = EXAMPLES[name](tmp_path)
    r = subprocess.run([sys.executable, str(ROOT / "examples" / name), *args], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    if name == "mesh_qa.py":
        assert (tmp_path / "qa_out" / "index.html").is_file()


def test_synth_preview_default_writes_no_tracked_file(tmp_path):
    tracked = ROOT / "docs" / "images" / "synthetic_faces.png"
    before = tracked.stat().st_mtime_ns
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "synth_preview.py"), "--small"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "out" / "examples" / "synthetic_faces.png").is_file()
    assert tracked.stat().st_mtime_ns == before
