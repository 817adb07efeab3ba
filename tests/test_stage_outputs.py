"""The stage skeleton replaces only folders femtools wrote (issue 17, items 1, 11 and 12).

An output folder is replaced whole only when its record (``options.json`` of a stage) says
femtools wrote it for that stage and it holds nothing else; a symbolic link as OUT is followed;
a dangling one, and a full disk, are reported naming the user's path.
"""

import errno
import json
import os
import pathlib
from dataclasses import dataclass

import pytest
from click.testing import CliRunner

from femtools import atomic
from femtools.errors import InputError
from femtools.stage import check_output, run_stage


@dataclass(frozen=True, kw_only=True)
class ToyOptions:
    size: int = 1


def toy_stage(out, name="toy", files=("toy.json", "a.npy"), body=None):
    """A stage writing ``files`` (marker first) through the skeleton; returns its run."""
    with run_stage(name, out, None, ToyOptions, marker=files[0], what=f"{name} output") as run:
        for f in files:
            atomic.write_text(run.tmp / f, f"{name} {f}")
        if body is not None:
            body(run)
    return run


def _temporaries(d):
    return [p.name for p in d.iterdir() if "femtools-tmp" in p.name]


def test_the_issue_case_through_the_cli_refuses_and_keeps_the_thesis(tmp_path):
    """mkdir d; echo '{}' > d/fit.json; echo x > d/thesis.tex; femtools fit BUILD FRAME d."""
    from femtools_cli.main import main as cli

    d = tmp_path / "d"
    d.mkdir()
    (d / "fit.json").write_text("{}\n")
    (d / "thesis.tex").write_text("x\n")
    # BUILD and FRAME need not exist: OUT is checked before anything is read
    r = CliRunner().invoke(cli, ["fit", str(tmp_path / "BUILD"), str(tmp_path / "FRAME"), str(d)])
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert len(line.splitlines()) == 1 and "refusing to replace" in line and str(d) in line
    assert "fit.json and 1 more" in line
    assert (d / "thesis.tex").read_text() == "x\n" and (d / "fit.json").read_text() == "{}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


@pytest.mark.parametrize("stage", ["fit", "track", "synth-frames", "batch"])
def test_an_earlier_output_is_replaced_and_records_its_entries(tmp_path, stage):
    out = tmp_path / "out"
    toy_stage(out, stage, files=("m.json", "a.npy", "b.txt"))
    rec = json.loads((out / "options.json").read_text())
    assert rec["stage"] == stage and rec["output"] == {
        "writer": "femtools", "stage": stage, "entries": ["a.npy", "b.txt", "m.json", "options.json"]}
    toy_stage(out, stage, files=("m.json", "c.txt"))  # a rerun writing other files replaces it whole
    assert sorted(p.name for p in out.iterdir()) == ["c.txt", "m.json", "options.json"]
    assert _temporaries(tmp_path) == []


@pytest.mark.parametrize("stage", ["fit", "track", "uv"])
def test_a_file_added_to_an_output_is_never_deleted(tmp_path, stage):
    out = tmp_path / "out"
    toy_stage(out, stage)
    (out / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match=f"notes.txt was not written by femtools {stage}"):
        toy_stage(out, stage)
    assert (out / "notes.txt").read_text() == "mine" and (out / "a.npy").is_file()


def test_a_file_added_during_the_run_is_kept_and_the_new_output_dropped(tmp_path):
    out = tmp_path / "out"
    toy_stage(out)
    with pytest.raises(InputError, match="late.txt was not written by femtools toy"):
        toy_stage(out, body=lambda run: (out / "late.txt").write_text("saved while it ran"))
    assert sorted(p.name for p in out.iterdir()) == ["a.npy", "late.txt", "options.json", "toy.json"]
    assert _temporaries(tmp_path) == []


def test_marker_alone_another_stage_and_old_outputs_are_refused(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "toy.json").write_text("{}")
    (d / "thesis.tex").write_text("x")
    with pytest.raises(InputError, match=r"not a toy output written by femtools \(it has toy.json"):
        toy_stage(d)
    (d / "options.json").write_text(json.dumps({"stage": "toy", "femtools_version": "0.1"}))
    with pytest.raises(InputError, match="written before femtools recorded the entries"):
        toy_stage(d)
    assert (d / "thesis.tex").read_text() == "x"
    other = tmp_path / "other"
    toy_stage(other, "track")
    with pytest.raises(InputError, match="a femtools track output, not a fit output"):
        toy_stage(other, "fit")
    assert (other / "toy.json").read_text() == "track toy.json"


def test_nothing_runs_when_out_is_refused(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "keep").write_text("x")
    ran = []
    with pytest.raises(InputError, match="no toy.json"):
        toy_stage(d, body=ran.append)
    assert ran == [] and _temporaries(tmp_path) == []


def test_writers_outside_stages_follow_the_same_rule(tmp_path):
    import numpy as np

    from femtools.model import build_bilinear, save_bundle
    from femtools.reporting.report import Report

    rng = np.random.default_rng(0)
    T = rng.normal(size=(3, 2, 4, 3)).astype(np.float32)
    model = build_bilinear(T, faces=np.array([[0, 1, 2], [1, 3, 2]]))
    p = save_bundle(tmp_path / "model", model)
    save_bundle(p, model)  # its own output: replaced
    (p / "mine.txt").write_text("x")
    with pytest.raises(InputError, match="mine.txt was not written by femtools build-model"):
        save_bundle(p, model)
    rep = tmp_path / "rep"
    Report("t").write(rep)
    Report("t2").write(rep)
    (rep / "draft.md").write_text("x")
    with pytest.raises(InputError, match="draft.md was not written by femtools report"):
        Report("t3").write(rep)
    assert (rep / "draft.md").is_file()
    with pytest.raises(InputError, match="not empty"):
        with atomic.atomic_directory(rep):  # no writer named: only an absent or empty folder
            pass


def test_a_batch_job_folder_of_someone_else_is_kept(tmp_path):
    """Every batch job's folder goes through the skeleton: a foreign OUT/jobs/<id> fails the job."""
    from femtools.batch.job import JobTask, run_job
    from femtools.batch.kinds import JobKind
    from femtools.batch.manifest import Job
    from femtools.batch.options import BatchOptions

    jobs = tmp_path / "out" / "jobs"
    (jobs / "j0").mkdir(parents=True)
    (jobs / "j0" / "results.csv").write_text("mine")
    kind = JobKind("toy", f"{__name__}:_toy_job")
    task = JobTask(job=Job(id="j0", kind="toy", paths={}, raw={}, fields={}, options={}, number=1), kind=kind, key="k", key_parts={},
                   out_dir=str(tmp_path / "out"), options=BatchOptions(engine="serial"))
    rec = run_job(None, task)
    assert rec.status == "failed" and "refusing to replace" in rec.error["message"]
    assert (jobs / "j0" / "results.csv").read_text() == "mine"
    (jobs / "j0" / "results.csv").unlink()
    rec = run_job(None, task)
    assert rec.status == "done", rec.error
    rec = run_job(None, task)  # a rerun replaces its own job folder
    assert rec.status == "done", rec.error
    names = sorted(p.name for p in (jobs / "j0").iterdir())
    assert names == ["job.json", "options.json", "toy.txt"]


def _toy_job(build, job, out_dir):
    (pathlib.Path(out_dir) / "toy.txt").write_text("done")
    return {"status": "done"}


def test_a_symlink_as_out_is_followed_and_the_link_kept(tmp_path):
    toy_stage(tmp_path / "fit_0412", files=("toy.json", "old.npy"))
    (tmp_path / "latest").symlink_to("fit_0412")
    # what an earlier version left: the link moved aside by a writer that is gone
    (tmp_path / ".latest.femtools-tmp-999999999-x").symlink_to("fit_0412")
    toy_stage(tmp_path / "latest", files=("toy.json", "new.npy"))
    assert (tmp_path / "latest").is_symlink() and os.readlink(tmp_path / "latest") == "fit_0412"
    assert sorted(p.name for p in (tmp_path / "fit_0412").iterdir()) == ["new.npy", "options.json", "toy.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit_0412", "latest"]  # no hidden leftover


def test_a_dangling_symlink_or_a_link_to_a_file_is_refused_before_any_work(tmp_path):
    (tmp_path / "gone").symlink_to("nowhere")
    ran = []
    with pytest.raises(InputError, match="is a symbolic link to nowhere, which does not exist"):
        toy_stage(tmp_path / "gone", body=ran.append)
    (tmp_path / "f").write_text("x")
    (tmp_path / "to_file").symlink_to("f")
    with pytest.raises(InputError, match="not a directory"):
        check_output(tmp_path / "to_file", "toy", marker="toy.json", what="toy output")
    assert ran == [] and sorted(p.name for p in tmp_path.iterdir()) == ["f", "gone", "to_file"]


def _full_disk(monkeypatch, after: int = 0):
    """Path.write_bytes raising ENOSPC (as a full disk does, naming no file) after ``after`` writes."""
    real = pathlib.Path.write_bytes
    calls = []

    def write_bytes(self, data):
        calls.append(self)
        if len(calls) > after:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, data)

    monkeypatch.setattr(pathlib.Path, "write_bytes", write_bytes)


def test_a_full_disk_names_the_file_of_out_and_keeps_the_earlier_output(tmp_path, monkeypatch):
    out = tmp_path / "out"
    toy_stage(out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    _full_disk(monkeypatch, after=1)
    with pytest.raises(OSError) as e:
        toy_stage(out)
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(out / "a.npy")
    assert "no space left on device" in e.value.strerror
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before and _temporaries(tmp_path) == []


def test_a_full_disk_through_the_cli_is_one_line_naming_the_path(tmp_path, monkeypatch):
    import numpy as np

    from femtools.mesh import write_obj
    from femtools_cli.main import main as cli

    mesh = tmp_path / "g.obj"
    write_obj(mesh, np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]))
    _full_disk(monkeypatch)
    r = CliRunner().invoke(cli, ["qa", str(mesh), str(tmp_path / "qa"), "--no-render"])
    assert r.exit_code == 3, r.output
    line = r.output.strip()
    assert len(line.splitlines()) == 1 and f"{tmp_path / 'qa'}{os.sep}" in line, line
    assert "no space left on device" in line and "femtools-tmp" not in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.obj"]


def test_a_build_folder_holding_only_a_killed_first_stage_temporary_resumes(tmp_path):
    """SIGKILL during the first stage leaves ``out/.synth.femtools-tmp-<pid>-x`` and no pipeline.json."""
    from femtools.pipeline.runner import _load_state

    out = tmp_path / "out"
    (out / ".synth.femtools-tmp-999999999-abc").mkdir(parents=True)
    assert _load_state(out) == {}
    (out / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="not a femtools build"):
        _load_state(out)
    (tmp_path / "gone").symlink_to("nowhere")
    with pytest.raises(InputError, match="symbolic link to nowhere, which does not exist"):
        _load_state(tmp_path / "gone")


def test_report_folders_of_a_build_and_a_batch_are_checked_before_any_work(tmp_path):
    from femtools.batch.stage import batch_stage
    from femtools.pipeline import PipelineOptions, run_pipeline

    build = tmp_path / "build"
    (build / "report").mkdir(parents=True)
    (build / "pipeline.json").write_text("{}")
    (build / "report" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match=r"report: refusing to replace it: not a femtools report \(no report.json\)"):
        run_pipeline(build, PipelineOptions(preset="small"))
    assert sorted(p.name for p in build.iterdir()) == ["pipeline.json", "report"]  # no stage ran
    out = tmp_path / "batch"
    (out / "report").mkdir(parents=True)
    (out / "batch.json").write_text("{}")
    (out / "report" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="would delete notes.txt"):
        batch_stage(tmp_path / "no-build", tmp_path / "no-manifest.json", out)
    assert (out / "report" / "notes.txt").read_text() == "mine"


def test_a_full_disk_inside_a_nested_folder_names_its_final_path(tmp_path, monkeypatch):
    """synth-frames writes each sequence with its own atomic folder inside the stage's temporary."""
    def body(run):
        with atomic.atomic_directory(run.tmp / "seq_000", kind="frame-folder") as seq:
            atomic.write_text(seq / "landmarks.csv", "x")

    _full_disk(monkeypatch, after=2)
    with pytest.raises(OSError) as e:
        toy_stage(tmp_path / "out", body=body)
    assert e.value.filename == str(tmp_path / "out" / "seq_000" / "landmarks.csv")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_final_path_strips_nested_temporaries():
    p = "/b/jobs/..f0.femtools-tmp-12-ab.femtools-tmp-12-cd/qa/.x.json.femtools-tmp-12-ef"
    assert atomic.final_path(p) == pathlib.Path("/b/jobs/f0/qa/x.json")
    assert atomic.final_path("out/.seq_000.femtools-tmp-9-z/a.csv") == pathlib.Path("out/seq_000/a.csv")
