"""Atomic writes: a failure leaves the earlier artifact intact and no temp files behind."""

import json
import os

import numpy as np
import pytest

from femtools import atomic
from femtools.provenance import input_fingerprint, options_dict, provenance, write_options


def _leftovers(d):
    return [p.name for p in d.iterdir() if "femtools-tmp" in p.name]


def test_write_file_and_replace(tmp_path):
    p = tmp_path / "a.txt"
    atomic.write_text(p, "one")
    atomic.write_text(p, "two")
    assert p.read_text() == "two"
    assert _leftovers(tmp_path) == []


def test_failed_file_write_keeps_old(tmp_path):
    p = tmp_path / "a.npy"
    atomic.save_npy(p, np.arange(3))
    with pytest.raises(RuntimeError):
        with atomic.atomic_path(p) as tmp:
            tmp.write_bytes(b"partial")
            raise RuntimeError("disk on fire")
    np.testing.assert_array_equal(np.load(p), np.arange(3))
    assert _leftovers(tmp_path) == []


def test_directory_swap_and_failure(tmp_path):
    out = tmp_path / "bundle"
    with atomic.atomic_directory(out, kind="test") as d:
        (d / "x.txt").write_text("v1")
    assert (out / "x.txt").read_text() == "v1"
    with pytest.raises(ValueError):
        with atomic.atomic_directory(out, kind="test") as d:
            (d / "x.txt").write_text("v2-partial")
            raise ValueError("stage failed")
    assert (out / "x.txt").read_text() == "v1"
    with atomic.atomic_directory(out, kind="test") as d:
        (d / "y.txt").write_text("v2")
    assert sorted(p.name for p in out.iterdir()) == ["options.json", "y.txt"]
    assert _leftovers(tmp_path) == []


def test_json_handles_numpy(tmp_path):
    p = atomic.write_json(tmp_path / "a.json", {"a": np.float32(1.5), "b": np.arange(2), "c": tmp_path})
    d = json.loads(p.read_text())
    assert d["a"] == 1.5 and d["b"] == [0, 1] and d["c"] == str(tmp_path)


def test_provenance_records_options_version_and_inputs(tmp_path):
    import dataclasses

    @dataclasses.dataclass(frozen=True, kw_only=True)
    class Opts:
        dims: tuple[int, ...] = (50, 25)
        seed: int = 0

    f = tmp_path / "in.bin"
    f.write_bytes(b"abc")
    (tmp_path / "dir").mkdir()
    (tmp_path / "dir" / "a").write_bytes(b"1")
    rec = provenance("stage", Opts(), {"file": f, "dir": tmp_path / "dir"})
    assert rec["options"] == {"dims": [50, 25], "seed": 0}
    assert rec["inputs"]["file"]["sha256"] == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    assert rec["inputs"]["dir"]["files"] == 1
    fp1 = input_fingerprint(tmp_path / "dir")
    (tmp_path / "dir" / "b").write_bytes(b"2")
    assert input_fingerprint(tmp_path / "dir")["listing_sha256"] != fp1["listing_sha256"]
    (tmp_path / "out").mkdir()
    p = write_options(tmp_path / "out", "stage", Opts())
    assert json.loads(p.read_text())["femtools_version"]
    with pytest.raises(TypeError):
        options_dict({"not": "a dataclass"})


def test_artifacts_get_ordinary_permissions(tmp_path):
    import os
    import stat

    mask = os.umask(0o022)
    try:
        p = atomic.write_text(tmp_path / "f.txt", "x")
        with atomic.atomic_directory(tmp_path / "d") as d:
            (d / "a").write_text("y")
    finally:
        os.umask(mask)
    assert stat.S_IMODE(p.stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o755


def test_stale_temporaries_of_a_killed_writer_are_removed_by_the_next_write(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "artifact"
    atomic.write_text(tmp_path / "keep.txt", "x")
    code = (
        "import os, signal, sys\n"
        "from femtools.atomic import atomic_directory\n"
        f"with atomic_directory({str(out)!r}) as tmp:\n"
        "    (tmp / 'half.npy').write_bytes(b'0' * 100)\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True)
    assert proc.returncode == -9
    assert len(_leftovers(tmp_path)) == 1 and not out.exists()
    # a temporary of a live process (this one) is never touched
    live = tmp_path / f".artifact.femtools-tmp-{os.getpid()}-abc"
    live.mkdir()
    with atomic.atomic_directory(out) as tmp:
        (tmp / "whole.npy").write_bytes(b"1")
    assert _leftovers(tmp_path) == [live.name] and (out / "whole.npy").is_file()
    assert (tmp_path / "keep.txt").read_text() == "x"


def test_sigterm_during_a_stage_leaves_the_earlier_output_and_no_temporary(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "qa_out"
    mesh = tmp_path / "m.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    ok = subprocess.run([sys.executable, "-m", "femtools_cli.main", "qa", str(mesh), str(out), "--no-render"],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    # a stage that is killed while it writes: the qa stage body made slow by a patched report writer
    code = (
        "import time, femtools.reporting.report as r\n"
        "orig = r.Report.write_contents\n"
        "def slow(self, d):\n"
        "    print('writing', flush=True); time.sleep(30); return orig(self, d)\n"
        "r.Report.write_contents = slow\n"
        "import sys; from femtools_cli.main import main\n"
        f"sys.argv = ['femtools', 'qa', {str(mesh)!r}, {str(out)!r}, '--no-render']\n"
        "main()\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=20) == 128 + signal.SIGTERM
    time.sleep(0.1)
    assert _leftovers(tmp_path) == []
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


def test_one_rule_for_stale_temporaries_of_atomic_and_batch(tmp_path):
    """atomic and the batch's clean-up judge a temporary by the same pids (femtools.writers): a
    nested temporary is stale when any of its writers is gone; a live writer's is kept."""
    import subprocess
    import sys

    from femtools.atomic import remove_stale_temporaries
    from femtools.batch.temporaries import remove_stale
    from femtools.writers import stale, temporary_pids

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    dead, me = int(gone.stdout), os.getpid()
    nested = f"..f0.femtools-tmp-{me}-ab.femtools-tmp-{dead}-cd"
    assert temporary_pids(nested) == [me, dead] and stale(nested)
    assert not stale(f".f0.femtools-tmp-{me}-ab") and not stale("f0") and temporary_pids("f0") == []
    (tmp_path / "jobs").mkdir()
    for name in (nested, f".f0.femtools-tmp-{me}-ab", f".f0.femtools-tmp-{dead}-ef"):
        (tmp_path / "jobs" / name).mkdir()
    removed = {p.name for p in remove_stale(tmp_path, "jobs")}
    assert removed == {nested, f".f0.femtools-tmp-{dead}-ef"}
    (tmp_path / "jobs" / f".f0.femtools-tmp-{dead}-gh").mkdir()
    assert [p.name for p in remove_stale_temporaries(tmp_path / "jobs" / "f0")] == [f".f0.femtools-tmp-{dead}-gh"]
    assert (tmp_path / "jobs" / f".f0.femtools-tmp-{me}-ab").is_dir()
