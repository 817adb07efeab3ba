"""``femtools batch`` on a small build: Dask LocalCluster (2 workers) and the process pool on 4
small jobs, one broken; reruns skip finished jobs; results bit-identical to the serial run; one
BLAS thread per worker; an unreachable scheduler fails within seconds.

The jobs are of a kind defined here (:func:`synth_job`, registered with ``kinds=``, the batch's
extension point), so these tests do not wait for the fitter; ``test_batch_fit.py`` runs the real
``fit`` kind.
"""

from __future__ import annotations

import importlib.util
import json
import time
from pathlib import Path

import numpy as np
import pytest

from femtools.batch import BatchOptions, JobKind, batch_stage, read_batch
from femtools.batch.worker import BLAS_ENV
from femtools.errors import InputError

JOB_IDS = ("a01", "a02", "a03", "broken")


def _importable(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):  # ValueError: blocked by a None in sys.modules
        return False


HAVE_DASK = _importable("distributed")
#: the threads each job ran with are read with threadpoolctl (part of femtools[batch])
HAVE_THREADPOOLCTL = _importable("threadpoolctl")


def synth_job(build, job, out_dir: Path) -> dict:
    """A job kind for tests: the model's vertices for the ``(alpha, beta)`` stored in ``job["frame"]``
    (a GEMM on the shared build's core) and their singular values (LAPACK)."""
    from femtools.atomic import save_npy

    level = build.level(job["options"].get("level", "full"))
    w = np.load(job["frame"])
    m = level.model
    V = m.synthesize(w[: m.id_dims], w[m.id_dims:])
    s = np.linalg.svd(V - V.mean(axis=0), compute_uv=False)
    save_npy(out_dir / "vertices.npy", V)
    save_npy(out_dir / "spectrum.npy", s)
    # how the worker holds the shared build: aligned (fast BLAS paths) and read-only, as loaded
    return {"level": level.name, "vertices": int(V.shape[0]), "spread_mm": float(s[0]),
            "core_aligned": bool(m.core.flags.aligned), "core_writeable": bool(m.core.flags.writeable)}


def crash_job(build, job, out_dir: Path) -> dict:
    """A job kind for tests whose worker process dies (as on a segfault or the OOM killer)."""
    import os

    os._exit(3)


KINDS = {"synth": JobKind("synth", synth_job, paths=("frame",), help="model vertices of stored weights (tests)"),
         "crash": JobKind("crash", crash_job, paths=("frame",))}


@pytest.fixture(scope="module")
def build(small_build):
    """The session's small build (conftest.small_build): jobs only read it."""
    return small_build


@pytest.fixture(scope="module")
def manifest(build, tmp_path_factory):
    """4 jobs (3 weight files, one job naming a file that does not exist) in ``batch/m.json``."""
    from femtools.fitting.build import load_fit_build

    m = load_fit_build(build, levels=["full"], albedo=False).full.model
    d = tmp_path_factory.mktemp("batch_in")
    rng = np.random.default_rng(7)
    (d / "frames").mkdir()
    jobs = []
    for i, job_id in enumerate(JOB_IDS[:3]):
        w = np.concatenate([m.mu_alpha + m.sigma_alpha * rng.normal(size=m.id_dims),
                            m.mu_beta + m.sigma_beta * rng.normal(size=m.exp_dims)])
        np.save(d / "frames" / f"{job_id}.npy", w)
        jobs.append({"id": job_id, "kind": "synth", "frame": f"frames/{job_id}.npy",
                     "options": {"level": ["full", "2000", "1000"][i]}})
    jobs.append({"id": "broken", "kind": "synth", "frame": "frames/missing.npy"})
    p = d / "m.json"
    p.write_text(json.dumps({"format": "femtools.batch.v1", "jobs": jobs}))
    return p


@pytest.fixture(scope="module")
def no_blas_env():
    """The BLAS variables removed from this process's environment and Dask's own defaults for its
    workers emptied, so a worker runs one BLAS thread only if the batch engines set it."""
    import contextlib

    mp = pytest.MonkeyPatch()
    for k in BLAS_ENV:
        mp.delenv(k, raising=False)
    cfg = contextlib.nullcontext()
    if HAVE_DASK:
        import dask

        cfg = dask.config.set({"distributed.nanny.pre-spawn-environ": {}})
    with cfg:
        yield
    mp.undo()


@pytest.fixture(scope="module")
def dask_run(build, manifest, no_blas_env, tmp_path_factory):
    pytest.importorskip("distributed", reason="the dask engine needs femtools[batch]")
    out = tmp_path_factory.mktemp("dask") / "out"
    r = batch_stage(build, manifest, out, BatchOptions(engine="dask", n_workers=2), kinds=KINDS)
    return out, r


@pytest.fixture(scope="module")
def cluster(no_blas_env):
    """One LocalCluster for the tests that connect to a scheduler by address."""
    distributed = pytest.importorskip("distributed", reason="the dask engine needs femtools[batch]")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  env=dict(BLAS_ENV)) as c:
        yield c


@pytest.fixture(scope="module")
def serial_run(build, manifest, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial") / "out"
    return out, batch_stage(build, manifest, out, BatchOptions(engine="serial"), kinds=KINDS)


def _arrays(out: Path) -> dict:
    return {(j, f): np.load(out / "jobs" / j / f"{f}.npy") for j in JOB_IDS[:3] for f in ("vertices", "spectrum")}


def _same_bits(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and a[k].tobytes() == b[k].tobytes(), k


def _same_to_rounding(a: dict, b: dict) -> None:
    """:func:`synth_job`'s arrays of runs with different BLAS threads: vertices within the float32
    synthesis bound of these weights (tests/tolerances.py: 3.6e-3 mm), singular values within the
    Frobenius norm of the vertices' difference (Weyl) and float64 rounding."""
    assert a.keys() == b.keys()
    for job, name in a:
        if name == "vertices":
            np.testing.assert_allclose(a[job, name], b[job, name], rtol=0, atol=5e-3)
        else:
            dV = np.linalg.norm(a[job, "vertices"] - b[job, "vertices"])
            np.testing.assert_allclose(a[job, name], b[job, name], rtol=1e-12, atol=dV + 1e-9)


def test_local_cluster_runs_three_jobs_and_records_the_broken_one(dask_run, manifest):
    out, r = dask_run
    assert r.summary()["done"] == 3 and r.summary()["failed"] == 1 and r.n_workers == 2
    assert r.engine.startswith("dask LocalCluster, 2 workers, build scattered")
    rec = read_batch(out)
    by_id = {j["id"]: j for j in rec["jobs"]}
    assert [j["id"] for j in rec["jobs"]] == list(JOB_IDS) and rec["state"] == "finished"
    bad = by_id["broken"]
    assert bad["status"] == "failed" and bad["error"]["type"] == "femtools.errors.InputError"
    missing = str(manifest.parent / "frames" / "missing.npy")
    assert bad["error"]["message"] == f"{missing}: does not exist (the 'frame' of job 'broken')"
    tb = (out / bad["error"]["traceback"]).read_text()
    assert "Traceback" in tb and "does not exist" in tb
    assert not (out / "jobs" / "broken").exists()  # nothing half-written
    for j in JOB_IDS[:3]:
        d = by_id[j]
        assert d["status"] == "done" and d["seconds"] > 0 and d["worker"].startswith("tcp://")
        assert d["reasons"] == ["first run"] and d["summary"]["vertices"] > 0
        # scattered as a plain pickle: not zero-copy views at odd offsets (5x slower GEMM), not writeable
        assert d["summary"]["core_aligned"] and not d["summary"]["core_writeable"]
        # the env of the cluster's workers took effect before numpy was imported there
        if HAVE_THREADPOOLCTL:
            assert d["blas_threads"] and set(d["blas_threads"].values()) == {1}, d["blas_threads"]
        job = json.loads((out / "jobs" / j / "job.json").read_text())
        assert job["key"] and job["spec"]["options"]["level"] == d["summary"]["level"]
        assert job["batch_options"]["engine"] == "dask" and job["key_parts"]["inputs"]["frame"]["sha256"]
    assert {by_id[j]["summary"]["level"] for j in JOB_IDS[:3]} == {"full", "2000", "1000"}
    html = (out / "report" / "index.html").read_text()
    assert "broken" in html and "does not exist" in html and "timeline.png" in html
    assert "../errors/broken.txt" in html


def test_rerun_skips_finished_jobs_and_says_why_others_run(dask_run, build, manifest, cluster):
    out, _ = dask_run
    o = BatchOptions(scheduler=cluster.scheduler_address, connect_timeout_s=10)
    again = batch_stage(build, manifest, out, o, kinds=KINDS)
    st = {r.id: r for r in again.records}
    assert [st[j].status for j in JOB_IDS] == ["skipped", "skipped", "skipped", "failed"]
    assert st["broken"].reasons == ("it failed last time",)
    assert st["a01"].seconds is not None  # the earlier run's time is kept for a skipped job
    # a changed option reruns that job only, and says so; the broken job still fails
    doc = json.loads(manifest.read_text())
    doc["jobs"][1]["options"]["level"] = "500"
    changed = manifest.parent / "m2.json"
    changed.write_text(json.dumps(doc))
    third = batch_stage(build, changed, out, o, kinds=KINDS)
    st = {r.id: r for r in third.records}
    assert [st[j].status for j in JOB_IDS] == ["skipped", "done", "skipped", "failed"]
    assert st["a02"].reasons == ('option level: "2000" -> "500"',) and st["a02"].summary["level"] == "500"
    assert st["a02"].worker.startswith("tcp://")
    # back to the first manifest: a02 reruns (its key changed again); force reruns everything
    forced = batch_stage(build, manifest, out, BatchOptions(engine="serial", force=True), kinds=KINDS)
    assert {r.status for r in forced.records} == {"done", "failed"} and forced.records[0].reasons == ("--force",)


def test_process_pool_and_serial_results_are_bit_identical_to_dask(serial_run, build, manifest, no_blas_env,
                                                                   tmp_path, request):
    out = tmp_path / "out"
    r = batch_stage(build, manifest, out, BatchOptions(engine="process", n_workers=2), kinds=KINDS)
    assert r.engine == "process pool, 2 workers"
    assert [x.status for x in r.records] == ["done", "done", "done", "failed"]
    assert r.records[3].error["message"].endswith("does not exist (the 'frame' of job 'broken')")
    for x in r.records[:3]:
        if HAVE_THREADPOOLCTL:
            assert set(x.blas_threads.values()) == {1}, x.blas_threads  # set by the initializer before numpy
        assert not x.worker.startswith("tcp://")
    ref = _arrays(serial_run[0])
    # the same bits need one BLAS thread in the serial run too, which only threadpoolctl sets in a
    # process that has loaded numpy (without it the engine warns that the last bits may differ)
    same = _same_bits if HAVE_THREADPOOLCTL else _same_to_rounding
    for x in serial_run[1].records[:3]:
        assert not HAVE_THREADPOOLCTL or set(x.blas_threads.values()) == {1}, x.blas_threads
    same(_arrays(out), ref)
    if HAVE_DASK:  # the process pool is the fallback without Dask: this test runs without it too
        same(_arrays(request.getfixturevalue("dask_run")[0]), ref)
    assert serial_run[1].records[3].status == "failed"


def test_a_process_pool_worker_that_dies_fails_its_job_only(build, manifest, tmp_path):
    doc = json.loads(manifest.read_text())
    doc["jobs"] = [{"id": "dies", "kind": "crash", "frame": "frames/a01.npy"}, *doc["jobs"][:3]]
    p = manifest.parent / "m_crash.json"
    p.write_text(json.dumps(doc))
    r = batch_stage(build, p, tmp_path / "out", BatchOptions(engine="process", n_workers=2, report=False),
                    kinds=KINDS)
    st = {x.id: x for x in r.records}
    assert [st[j].status for j in JOB_IDS[:3]] == ["done"] * 3, [st[j].error for j in JOB_IDS[:3]]
    assert st["dies"].status == "failed" and st["dies"].error["type"] == "femtools.batch.engines.WorkerDied"
    assert "died while running job 'dies' alone" in st["dies"].error["message"]
    assert not [q for q in (tmp_path / "out" / "jobs").iterdir() if q.name.startswith(".dies.")]


def test_dask_workers_loading_the_build_themselves_give_the_same_bits(cluster, build, manifest, serial_run, tmp_path):
    o = BatchOptions(scheduler=cluster.scheduler_address, build_transfer="load")
    r = batch_stage(build, manifest, tmp_path / "out", o, kinds=KINDS)
    assert "loaded by each worker" in r.engine and r.summary()["done"] == 3
    _same_bits(_arrays(tmp_path / "out"), _arrays(serial_run[0]))


def _hop(payload):
    """One transfer as Dask makes it: pickle protocol 5 with the buffers out of band, unpickled
    onto views at an odd offset (what Dask's frames can hand out)."""
    import pickle

    buffers = []
    data = pickle.dumps(payload, protocol=5, buffer_callback=buffers.append)
    frames = []
    for b in buffers:
        raw = b.raw()
        odd = memoryview(bytearray(raw.nbytes + 1))[1:]
        odd[:] = raw
        frames.append(odd)
    return pickle.loads(data, buffers=frames)


def test_the_scattered_build_gets_aligned_read_only_arrays(build):
    pytest.importorskip("distributed", reason="the dask engine needs femtools[batch]")
    from femtools.batch.dask_engine import BuildPayload
    from femtools.fitting.build import load_fit_build

    odd = np.frombuffer(bytearray(4 * 1000 + 1), dtype=np.float32, offset=1)
    assert not odd.flags.aligned
    assert not _hop({"a": np.arange(1001, dtype=np.float32)})["a"].flags.aligned  # the hazard, without the wrapper
    # client -> worker, then worker -> worker (broadcast copies from the first worker)
    first = _hop(BuildPayload({"a": odd, "b": [odd[:10]]}))
    for back in (first(), _hop(first)()):
        assert back["a"].flags.aligned and not back["a"].flags.writeable and back["a"].tobytes() == odd.tobytes()
        assert back["b"][0].flags.aligned and not back["b"][0].flags.writeable
    b = load_fit_build(build)
    once = _hop(BuildPayload(b))
    for got in (once(), _hop(once)()):
        for name, lvl in b.levels.items():
            core = got.levels[name].model.core
            assert core.flags.aligned and not core.flags.writeable and core.tobytes() == lvl.model.core.tobytes()
            assert not got.levels[name].level_to_full.flags.writeable


def _probe_alignment(payload) -> list:
    arrays = payload() if callable(payload) else payload  # as run_job takes it
    return [(k, bool(a.flags.aligned), bool(a.flags.writeable)) for k, a in sorted(arrays.items())]


def test_every_worker_of_a_broadcast_holds_aligned_arrays(cluster):
    # scatter(broadcast=True) sends to one worker and the others copy from it: probe each worker
    from distributed import Client

    from femtools.batch.dask_engine import BuildPayload

    # sizes as a build's (a small level's map, a core): the replica's small array came out at 61 mod 64
    arrays = {f"a{n}": np.arange(n, dtype=np.float32) for n in (5000, 123_456, 1_000_002)}
    with Client(cluster, set_as_default=False) as client:
        ref = client.scatter(BuildPayload(arrays), broadcast=True, hash=False)
        workers = sorted(client.scheduler_info()["workers"])
        assert len(workers) == 2
        got = client.gather([client.submit(_probe_alignment, ref, workers=[w], allow_other_workers=False, pure=False)
                             for w in workers])
        assert set(client.who_has(ref)[ref.key]) == set(workers)
    want = [(k, True, False) for k in sorted(arrays)]
    assert got == [want, want]


@pytest.fixture
def silent_server():
    """A TCP port that accepts connections and never answers (a hung or firewalled host)."""
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(8)
    yield f"tcp://127.0.0.1:{s.getsockname()[1]}"
    s.close()


@pytest.fixture
def closed_port():
    """A local port nobody listens on (connection refused)."""
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return f"tcp://127.0.0.1:{port}"


@pytest.mark.parametrize("where", ["closed_port", "silent_server"])
def test_unreachable_scheduler_fails_within_seconds(build, manifest, tmp_path, where, request):
    pytest.importorskip("distributed", reason="the dask engine needs femtools[batch]")
    address = request.getfixturevalue(where)
    t = time.perf_counter()
    with pytest.raises(InputError) as e:
        batch_stage(build, manifest, tmp_path / "out", BatchOptions(scheduler=address, connect_timeout_s=2),
                    kinds=KINDS)
    # a hang guard, not a speed target: ~3 s (2 s timeout + start-up) on a loaded machine, 5 x
    # that, and under Dask's own 30 s connect default, which a lost connect_timeout_s would hit
    assert time.perf_counter() - t < 15
    assert str(e.value).startswith(f"{address}: no Dask scheduler reachable there within 2 s")
    assert "dask scheduler" in str(e.value)
    assert [p.name for p in (tmp_path / "out" / "jobs").iterdir()] == []  # no job started


def test_a_scheduler_without_workers_fails_within_seconds(build, manifest, tmp_path):
    distributed = pytest.importorskip("distributed", reason="the dask engine needs femtools[batch]")
    with distributed.LocalCluster(n_workers=0, dashboard_address=":0") as empty:
        t = time.perf_counter()
        with pytest.raises(InputError, match="the scheduler has no workers"):
            batch_stage(build, manifest, tmp_path / "out", BatchOptions(scheduler=empty.scheduler_address,
                                                                        connect_timeout_s=1), kinds=KINDS)
        # a hang guard (without the timeout wait_for_workers waits forever): ~1.2 s loaded, 8 x that
        assert time.perf_counter() - t < 10


def test_a_kind_whose_module_is_missing_fails_its_jobs_only(build, manifest, tmp_path):
    doc = json.loads(manifest.read_text())
    doc["jobs"].append({"id": "later", "kind": "future", "frame": "frames/a01.npy"})
    p = manifest.parent / "m_future.json"
    p.write_text(json.dumps(doc))
    kinds = {**KINDS, "future": JobKind("future", "femtools_not_written_yet.stage:job", paths=("frame",))}
    r = batch_stage(build, p, tmp_path / "out", BatchOptions(engine="serial", report=False), kinds=kinds)
    st = {x.id: x for x in r.records}
    assert [st[j].status for j in JOB_IDS[:3]] == ["done"] * 3
    assert st["later"].status == "failed" and st["later"].error["type"] == "femtools.batch.kinds.JobKindError"
    assert "cannot import femtools_not_written_yet.stage" in st["later"].error["message"]
    assert "report" not in r.paths


def test_a_changed_input_file_reruns_its_job(build, manifest, tmp_path):
    d = tmp_path / "in"
    (d / "frames").mkdir(parents=True)
    w = np.load(manifest.parent / "frames" / "a01.npy")
    np.save(d / "frames" / "x.npy", w)
    p = d / "m.jsonl"
    p.write_text(json.dumps({"id": "x", "kind": "synth", "frame": "frames/x.npy"}) + "\n")
    o = BatchOptions(engine="serial", report=False)
    assert batch_stage(build, p, tmp_path / "out", o, kinds=KINDS).records[0].status == "done"
    np.save(d / "frames" / "x.npy", w * 1.01)
    r = batch_stage(build, p, tmp_path / "out", o, kinds=KINDS).records[0]
    assert r.status == "done" and r.reasons == ("input frame changed",)


def test_batch_refuses_a_foreign_folder_and_an_incomplete_build(build, manifest, tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    with pytest.raises(InputError, match="not a batch output"):
        batch_stage(build, manifest, tmp_path / "mine", BatchOptions(engine="serial"), kinds=KINDS)
    with pytest.raises(InputError, match="is not a complete build: no model/"):
        batch_stage(tmp_path, manifest, tmp_path / "out", BatchOptions(engine="serial"), kinds=KINDS)
    assert not (tmp_path / "out").exists()


def test_cli_runs_the_batch_and_exits_1_when_a_job_failed(build, tmp_path):
    from click.testing import CliRunner

    from femtools_cli.main import main

    p = tmp_path / "m.json"  # the CLI knows the fit and track kinds; these frames do not exist
    p.write_text(json.dumps({"jobs": [{"id": "f1", "kind": "fit", "frame": "nowhere/f1"},
                                      {"id": "t1", "kind": "track", "sequence": "nowhere/t1"}]}))
    res = CliRunner().invoke(main, ["batch", str(build), str(p), str(tmp_path / "out"), "--engine", "serial",
                                    "--no-report"])
    assert res.exit_code == 1, res.output
    assert "batch: jobs: 2" in res.output and "batch: failed: 2" in res.output
    assert f"batch: job f1 failed: femtools.errors.InputError: {tmp_path / 'nowhere/f1'}: does not exist" in res.output
    assert f"traceback {tmp_path / 'out/errors/f1.txt'}" in res.output
    res = CliRunner().invoke(main, ["batch", str(build), str(p), str(tmp_path / "o2"), "--engine", "serial",
                                    "--scheduler", "tcp://x:1"])
    assert res.exit_code == 2 and "needs engine dask or auto" in res.output


@pytest.fixture(scope="module")
def frames(build, tmp_path_factory):
    """``femtools synth-frames BUILD OUT --preset small``: one sequence of 4 frames at 160x120."""
    from femtools.rgbd.synth_frames import preset_options, synth_frames_stage

    out = tmp_path_factory.mktemp("batch_frames") / "frames"
    synth_frames_stage(build, out, preset_options("small", qa=False))
    return out


def _npz(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: np.array(z[k]) for k in z.files}


def test_real_fit_and_track_kinds_on_dask_match_the_serial_run(build, frames, cluster, tmp_path):
    from femtools.fitting.artifacts import read_fit
    from femtools.tracking.artifacts import read_track

    p = tmp_path / "m.json"
    p.write_text(json.dumps({"jobs": [{"id": "f2", "kind": "fit", "frame": str(frames / "seq_000"), "index": 2},
                                      {"id": "t0", "kind": "track", "sequence": str(frames / "seq_000")}]}))
    serial = batch_stage(build, p, tmp_path / "serial", BatchOptions(engine="serial", report=False))
    dask = batch_stage(build, p, tmp_path / "dask", BatchOptions(scheduler=cluster.scheduler_address))
    for r in (serial, dask):
        assert [x.status for x in r.records] == ["done"] * 2, [x.error for x in r.records]
    assert {x.worker for x in dask.records} <= set(cluster.scheduler_info["workers"])
    fit = read_fit(tmp_path / "dask" / "jobs" / "f2")  # the job folder is an ordinary fit output
    assert fit.status == dask.records[0].summary["status"] and fit.record["frame"]["index"] == 2
    _same_bits(_npz(tmp_path / "dask" / "jobs" / "f2" / "parameters.npz"),
               _npz(tmp_path / "serial" / "jobs" / "f2" / "parameters.npz"))
    read_track(tmp_path / "dask" / "jobs" / "t0")
    tracks = [{k: v for k, v in _npz(tmp_path / run / "jobs" / "t0" / "tracks.npz").items() if "timing" not in k}
              for run in ("dask", "serial")]  # every array but the wall times
    assert "beta" in tracks[0]
    _same_bits(*tracks)
    html = (tmp_path / "dask" / "report" / "index.html").read_text()
    assert "../jobs/f2/qa/index.html" in html  # the fits' own reports are linked


def test_job_summaries_are_strict_json():
    from femtools.batch.job import _summary_json

    got = _summary_json({"depth_rms_mm": float("nan"), "n": np.int64(3), "x": np.arange(2.0), "out": Path("a/b")})
    assert got == {"depth_rms_mm": None, "n": 3, "x": [0.0, 1.0], "out": "a/b"}
    with pytest.raises(TypeError):
        _summary_json({"f": object()})


def verdict_job(build, job, out_dir: Path) -> dict:
    """A job kind for tests whose result carries the verdict its options name, as fit's and track's do."""
    from femtools.atomic import write_json

    write_json(out_dir / "verdict.json", {"status": job["options"]["verdict"]})
    return {"status": job["options"]["verdict"], "reason": f"told to be {job['options']['verdict']}"}


def test_a_diverged_or_unreliable_result_is_not_reported_as_a_success(build, tmp_path, monkeypatch):
    """A fit job whose fit is unreliable or diverged (a track failed) ran without an error, so the
    job is done and a rerun skips it; but the batch says which results are not usable, counts them
    in batch.json and exits 4 (1 when a job also failed), instead of exit 0."""
    from click.testing import CliRunner

    from femtools.batch import kinds as kinds_module
    from femtools_cli.main import main

    monkeypatch.setitem(kinds_module.DEFAULT_KINDS, "verdict", JobKind("verdict", verdict_job, paths=()))
    jobs = [{"id": f"j{k}", "kind": "verdict", "options": {"verdict": v}}
            for k, v in enumerate(["converged", "unreliable", "diverged", "ok", "failed"])]
    manifest = tmp_path / "m.json"
    manifest.write_text(json.dumps({"format": "femtools.batch.v1", "jobs": jobs}))
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["batch", str(build), str(manifest), str(out), "--engine", "serial", "--no-report"])
    assert r.exit_code == 4, r.output
    said = [ln for ln in r.output.splitlines() if ln.startswith("batch: job ")]
    assert [ln.split(":")[1].strip() for ln in said] == ["job j1", "job j2", "job j4"], r.output
    assert "result unreliable: told to be unreliable" in said[0]
    rec = read_batch(out)
    assert rec["counts"]["done"] == 5 and rec["counts"]["unusable"] == 3
    # a rerun skips them (same result) and says the same
    r = CliRunner().invoke(main, ["batch", str(build), str(manifest), str(out), "--engine", "serial", "--no-report"])
    assert r.exit_code == 4 and read_batch(out)["counts"]["skipped"] == 5, r.output


def test_an_interrupt_records_as_done_only_the_jobs_this_batch_ran(serial_run, build, manifest):
    """After SIGTERM the jobs whose folders hold their key are recorded done; under --force an
    earlier result (the same key) did not run this time, and must stay pending (review of item 8)."""
    import time

    from femtools.batch.fingerprint import build_fingerprint
    from femtools.batch.kinds import resolve_kinds
    from femtools.batch.manifest import read_manifest
    from femtools.batch.stage import _collect_finished, _plan

    out, _ = serial_run
    kinds = resolve_kinds(KINDS)
    m = read_manifest(manifest, kinds)
    _, tasks, reasons = _plan(m, kinds, build_fingerprint(build), out, BatchOptions(engine="serial", force=True))
    assert len(tasks) == 4
    now, earlier = {}, {}
    _collect_finished(out, tasks, reasons, now, since=time.time() + 5)
    _collect_finished(out, tasks, reasons, earlier, since=0.0)
    assert now == {} and sorted(earlier) == sorted(JOB_IDS[:3])
