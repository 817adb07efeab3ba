"""``femtools batch`` killed and interrupted: workers end with the batch (SIGKILL included),
SIGTERM records what finished as done and starts nothing after it on every engine, Dask's start-up
included, and no temporary of a temporary is made or survives (issue 17, items 3, 8, 9).

Each batch runs in a subprocess (as the CLI runs it: SIGTERM unwinds as ``SystemExit``) on jobs
of a kind written here that log their start and sleep, so the moment of the signal is known.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from femtools.batch import BatchOptions, JobKind, batch_stage, read_batch

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds processes through /proc")

SLOW_KIND = textwrap.dedent('''
    import os, time
    from pathlib import Path

    def slow(build, job, out_dir):
        with open(Path(job["frame"]).with_name("starts.log"), "a") as f:
            f.write(f"{job['id']} {time.time()!r} {os.getpid()}\\n")
        (Path(out_dir) / "partial.txt").write_text("a job's artifact")
        time.sleep(float(Path(job["frame"]).with_name("seconds.txt").read_text()))  # not part of the key
        return {"pid": os.getpid()}
''')

RUN = textwrap.dedent('''
    import signal, sys
    from femtools_cli.main import _terminate
    from femtools.batch import BatchOptions, JobKind, batch_stage

    if __name__ == "__main__":
        signal.signal(signal.SIGTERM, _terminate)  # what the CLI does
        build, manifest, out, engine = sys.argv[1:5]
        kinds = {"slow": JobKind("slow", "slowkind:slow", paths=("frame",))}
        batch_stage(build, manifest, out, BatchOptions(engine=engine, n_workers=2, report=False), kinds=kinds)
''')


def _dask() -> None:
    pytest.importorskip("distributed", reason="the dask engine needs femtools[batch]")


def _children() -> dict:
    out: dict = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            out.setdefault(ppid, []).append(int(d.name))
    return out


def _descendants(pid: int) -> list[int]:
    children, out, todo = _children(), [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _running(pid: int) -> bool:
    try:
        return (Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]) != "Z"
    except OSError:
        return False


class Batch:
    """A batch of ``n`` slow jobs run by a subprocess in ``tmp_path``."""

    def __init__(self, tmp_path: Path, build: Path, engine: str, n: int = 8, seconds: float = 1.5):
        self.dir, self.build, self.engine = tmp_path, build, engine
        (tmp_path / "slowkind.py").write_text(SLOW_KIND)
        (tmp_path / "run.py").write_text(RUN)
        (tmp_path / "in.txt").write_text("input")
        (tmp_path / "seconds.txt").write_text(str(seconds))
        jobs = [{"id": f"j{i}", "kind": "slow", "frame": "in.txt"} for i in range(n)]
        (tmp_path / "m.json").write_text(json.dumps({"jobs": jobs}))
        self.out = tmp_path / "out"
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
        # output to files, not pipes: orphaned workers would hold a pipe open (and communicate() wait)
        with open(tmp_path / "stdout.txt", "w") as o, open(tmp_path / "stderr.txt", "w") as e:
            self.proc = subprocess.Popen([sys.executable, "run.py", str(build), "m.json", "out", engine],
                                         cwd=tmp_path, env=env, stdout=o, stderr=e)

    def starts(self) -> list[tuple[str, float]]:
        p = self.dir / "starts.log"
        lines = p.read_text().splitlines() if p.exists() else []
        return [(w[0], float(w[1])) for w in (x.split() for x in lines) if len(w) == 3]

    def wait_for_starts(self, n: int, timeout: float = 120.0) -> None:
        t = time.monotonic()
        while len(self.starts()) < n:
            assert self.proc.poll() is None, (self.dir / "stderr.txt").read_text()
            assert time.monotonic() - t < timeout, f"{len(self.starts())} of {n} jobs started in {timeout} s"
            time.sleep(0.05)

    def signal(self, sig) -> float:
        t = time.time()
        self.proc.send_signal(sig)
        return t

    def finish(self, timeout: float = 60.0) -> tuple[int, str]:
        self.proc.wait(timeout=timeout)
        return self.proc.returncode, (self.dir / "stderr.txt").read_text()


def _rerun(b: Batch) -> dict:
    (b.dir / "seconds.txt").write_text("0.05")
    sys.path.insert(0, str(b.dir))
    try:
        kinds = {"slow": JobKind("slow", "slowkind:slow", paths=("frame",))}
        r = batch_stage(b.build, b.dir / "m.json", b.out, BatchOptions(engine="serial", report=False), kinds=kinds)
    finally:
        sys.path.remove(str(b.dir))
    return {x.id: x for x in r.records}


def _leftovers(out: Path) -> list[str]:
    return sorted([p.name for p in out.iterdir() if p.name.startswith(".")]
                  + [f"jobs/{p.name}" for p in (out / "jobs").iterdir() if p.name.startswith(".")])


@pytest.mark.parametrize("engine", ["process", "dask"])
def test_sigkill_leaves_no_worker_and_the_next_run_no_temporary(small_build, tmp_path, engine):
    if engine == "dask":
        _dask()
    b = Batch(tmp_path, small_build, engine, seconds=30)
    b.wait_for_starts(2)
    time.sleep(0.3)
    family = _descendants(b.proc.pid)
    assert len(family) >= 2, family  # the workers (and the resource tracker)
    b.signal(signal.SIGKILL)
    b.finish()
    deadline = time.monotonic() + 10
    while any(_running(p) for p in family) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = [p for p in family if _running(p)]
    for p in left:  # do not leave them to the next test
        os.kill(p, signal.SIGKILL)
    assert not left, f"still running 10 s after SIGKILL of the batch: {left} of {family}"
    # the killed jobs left temporaries; the next run (--force or not) removes them, nested ones included
    assert _leftovers(b.out)
    st = _rerun(b)
    assert [st[f"j{i}"].status for i in range(2)] == ["done", "done"]
    assert _leftovers(b.out) == []


@pytest.mark.parametrize("engine", ["serial", "process", "dask"])
def test_sigterm_records_finished_jobs_as_done_and_starts_none_after(small_build, tmp_path, engine):
    if engine == "dask":
        _dask()
    n_workers = 1 if engine == "serial" else 2
    b = Batch(tmp_path, small_build, engine)
    b.wait_for_starts(2 * n_workers)  # the first round finished, the second running
    time.sleep(0.5)  # mid-job: the next start is about a second away
    t_signal = b.signal(signal.SIGTERM)
    code, err = b.finish(timeout=30)
    assert code == 128 + signal.SIGTERM and "Traceback" not in err, err
    late = [(j, round(t - t_signal, 3)) for j, t in b.starts() if t > t_signal]
    assert not late, f"jobs started after the signal: {late}"
    rec = read_batch(b.out)
    assert rec["state"] == "interrupted"
    status = {j["id"]: j["status"] for j in rec["jobs"]}
    on_disk = {p.name for p in (b.out / "jobs").iterdir() if (p / "job.json").is_file()}
    assert len(on_disk) >= n_workers and {status[j] for j in on_disk} == {"done"}, (status, on_disk)
    assert {status[j] for j in set(status) - on_disk} == {"pending"}
    assert _leftovers(b.out) == []  # the stopped jobs' temporaries went with them
    st = _rerun(b)  # resumes: the finished jobs are skipped, the others run
    assert {j: st[j].status for j in on_disk} == {j: "skipped" for j in on_disk}
    rest = set(st) - on_disk
    assert {st[j].status for j in rest} == {"done"}
    assert {st[j].reasons for j in rest} == {("it did not finish last time (the batch was interrupted)",)}
    assert read_batch(b.out)["state"] == "finished"


def test_sigterm_while_the_local_cluster_starts(small_build, tmp_path):
    _dask()
    b = Batch(tmp_path, small_build, "dask", n=2)
    deadline = time.monotonic() + 60
    while not (b.out / "batch.json").is_file() and time.monotonic() < deadline:  # the cluster starts next
        time.sleep(0.05)
    time.sleep(0.5)
    family = _descendants(b.proc.pid)
    b.signal(signal.SIGTERM)
    code, err = b.finish(timeout=60)
    assert code == 128 + signal.SIGTERM and "Traceback" not in err, err
    assert read_batch(b.out)["state"] == "interrupted" and b.starts() == []
    time.sleep(1)
    assert not [p for p in family if _running(p)]


def _listing_kind(build, job, out_dir: Path) -> dict:
    """A kind that is a stage of its own (as fit and track are) and looks around while it runs."""
    from femtools.stage import run_stage

    with run_stage("listing", out_dir, None, BatchOptions, marker="listing.json", what="listing output") as run:
        (run.tmp / "listing.json").write_text("{}")
        jobs = Path(out_dir).parent.parent / "jobs"
        names = sorted(p.name for p in jobs.iterdir())
    return {"jobs_dir": names, "depth_ok": Path(out_dir).parent.parent.resolve() == jobs.parent.resolve()}


def test_a_job_that_runs_a_stage_makes_no_temporary_of_a_temporary(small_build, tmp_path):
    (tmp_path / "in.txt").write_text("x")
    (tmp_path / "m.json").write_text(json.dumps({"jobs": [{"id": "f0", "kind": "listing", "frame": "in.txt"}]}))
    kinds = {"listing": JobKind("listing", _listing_kind, paths=("frame",))}
    r = batch_stage(small_build, tmp_path / "m.json", tmp_path / "out", BatchOptions(engine="serial", report=False),
                    kinds=kinds)
    (rec,) = r.records
    assert rec.status == "done", rec.error
    # while the kind ran: the job's own temporary only (before: ..f0.femtools-tmp-<pid>-x.femtools-tmp-<pid>-y too)
    assert len(rec.summary["jobs_dir"]) == 1 and rec.summary["jobs_dir"][0].startswith(".f0."), rec.summary
    assert rec.summary["depth_ok"]  # paths the kind records relative to its output stay right
    assert sorted(p.name for p in (tmp_path / "out" / "jobs" / "f0").iterdir()) == ["job.json", "listing.json",
                                                                                   "options.json"]
    assert _leftovers(tmp_path / "out") == []


NESTED = textwrap.dedent('''
    import os, sys, time
    from femtools.atomic import atomic_directory

    with atomic_directory(sys.argv[1]) as t1, atomic_directory(t1) as t2:  # what earlier versions left
        print(t2.name, flush=True)
        time.sleep(60) if sys.argv[2] == "live" else os.kill(os.getpid(), 9)
''')


def test_nested_temporaries_of_dead_writers_are_removed_live_ones_kept(small_build, tmp_path):
    (tmp_path / "in.txt").write_text("x")
    (tmp_path / "m.json").write_text(json.dumps({"jobs": [{"id": "f0", "kind": "listing", "frame": "in.txt"}]}))
    kinds = {"listing": JobKind("listing", _listing_kind, paths=("frame",))}
    o = BatchOptions(engine="serial", report=False, force=True)
    batch_stage(small_build, tmp_path / "m.json", tmp_path / "out", o, kinds=kinds)  # a batch output
    jobs = tmp_path / "out" / "jobs"
    script = tmp_path / "nested.py"
    script.write_text(NESTED)
    subprocess.run([sys.executable, str(script), str(jobs / "f0"), "dead"], capture_output=True)
    live = subprocess.Popen([sys.executable, str(script), str(jobs / "old"), "live"], stdout=subprocess.PIPE, text=True)
    try:
        live_name = live.stdout.readline().strip()
        names = sorted(p.name for p in jobs.iterdir())
        assert len(names) == 5 and sum(n.count("femtools-tmp") == 2 for n in names) == 2, names
        assert batch_stage(small_build, tmp_path / "m.json", tmp_path / "out", o, kinds=kinds).records[0].status == "done"
        kept = sorted(p.name for p in jobs.iterdir() if p.name.startswith("."))
        assert len(kept) == 2 and live_name in kept and all(".old." in n for n in kept), kept  # a live writer's
    finally:
        live.kill()
        live.wait()
    batch_stage(small_build, tmp_path / "m.json", tmp_path / "out", o, kinds=kinds)
    assert sorted(p.name for p in jobs.iterdir()) == ["f0"]
