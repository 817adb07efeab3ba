"""The batch manifest: format, path resolution, defaults, and every validation error naming the
file and the job; job kinds resolved lazily; keys and rerun reasons; options checks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from femtools.batch.fingerprint import job_key_parts, rerun_reasons
from femtools.batch.kinds import DEFAULT_KINDS, JobKind, JobKindError, resolve_kinds
from femtools.batch.manifest import read_manifest
from femtools.batch.options import BatchOptions
from femtools.errors import InputError, OptionsError
from femtools.provenance import digest

KINDS = resolve_kinds({"echo": JobKind("echo", "json:dumps", paths=("frame",), optional_paths=("landmarks",),
                                       fields=("index",))})


def _write(tmp_path: Path, doc, name="m.json") -> Path:
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return p


def test_paths_resolve_against_the_manifest_folder_and_defaults_merge(tmp_path):
    sub = tmp_path / "batches"
    sub.mkdir()
    p = _write(sub, {"format": "femtools.batch.v1",
                     "defaults": {"fit": {"level_schedule": "2000", "max_depth_rms_mm": 1}, "echo": {"x": 1}},
                     "jobs": [{"id": "f01", "kind": "fit", "frame": "../frames/seq_000",
                               "options": {"max_depth_rms_mm": 2}},
                              {"id": "s01", "kind": "track", "sequence": str(tmp_path / "abs")},
                              {"id": "e01", "kind": "echo", "frame": "x", "options": {"y": 2}}]})
    m = read_manifest(p, KINDS)
    f, s, e = m.jobs
    assert f.paths["frame"] == str((tmp_path / "frames/seq_000").resolve())
    assert f.raw == {"frame": "../frames/seq_000"}  # as written: the key survives moving the folder
    # the job's own options over the kind's defaults (as written: the kind's function builds them)
    assert f.options == {"level_schedule": "2000", "max_depth_rms_mm": 2}
    assert e.options == {"x": 1, "y": 2}  # a kind without an options dataclass: not checked
    assert s.paths["sequence"] == str(tmp_path / "abs") and s.options == {}
    assert f.spec() == {"id": "f01", "kind": "fit", "frame": f.paths["frame"], "options": f.options}


@pytest.mark.parametrize("doc,expected", [
    ({"defaults": {"fit": {"level_schedul": "auto"}}, "jobs": [{"id": "f0", "kind": "fit", "frame": "x"}]},
     "1 problem: defaults: fit has no option 'level_schedul'; did you mean 'level_schedule'?"),
    ({"jobs": [{"id": "f0", "kind": "fit", "frame": "x", "options": {"level_schedul": "auto"}}]},
     "1 problem: job 1 ('f0'): fit has no option 'level_schedul'; did you mean 'level_schedule'?"),
    ({"jobs": [{"id": "t0", "kind": "track", "sequence": "x", "options": {"zzz": 1}}]},
     "job 1 ('t0'): track has no option 'zzz'"),
    ({"jobs": [{"id": "f0", "kind": "fit", "frame": "x", "index": "abc"}]},
     "job 1 ('f0'): 'index' must be a frame number (a whole number >= 0), got 'abc'"),
    ({"jobs": [{"id": "f0", "kind": "fit", "frame": "x", "index": 1.5}]}, "got 1.5"),
    ({"jobs": [{"id": "f0", "kind": "fit", "frame": "x", "options": {"max_depth_rms_mm": None}}]},
     "job 1 ('f0'): option 'max_depth_rms_mm': null is not a value (leave the option out for its default)"),
    ({"jobs": [{"id": "f0", "kind": "fit", "frame": "x", "index": -1}]}, "got -1"),
    ({"jobs": [{"id": "f0", "kind": "fit", "frame": "x", "options": {"iterations_no_depth": "abc"}}]},
     "job 1 ('f0'): option 'iterations_no_depth': 'abc' is not a whole number"),
    ({"jobs": [{"id": "f0", "kind": "fit", "frame": "x", "options": {"terms_depth_loss": "hubber"}}]},
     "option 'terms_depth_loss': 'hubber' is not one of linear, huber, soft_l1, cauchy, arctan"),
    ({"jobs": [{"id": "t0", "kind": "track", "sequence": "x", "options": {"lost_min_landmarks": 2}}]},
     "job 1 ('t0'): option 'lost_min_landmarks': lost_min_landmarks must be in [4, 49], got 2"),
    ({"defaults": {"track": {"smooth_bet": 1}},  # listed once, under defaults, not again in every job
      "jobs": [{"id": "t0", "kind": "track", "sequence": "x", "options": {"iterations": "x"}},
               {"id": "t1", "kind": "track", "sequence": "y"},
               {"id": "f0", "kind": "fit", "frame": "x", "options": {"use_depth": "maybe"}}]},
     "3 problems: defaults: track has no option 'smooth_bet'; did you mean 'smooth_beta'?; job 1 ('t0'): option "
     "'iterations': 'x' is not a whole number; job 3 ('f0'): option 'use_depth': 'maybe' is not true or false"),
])
def test_job_options_are_checked_before_any_job_starts(tmp_path, doc, expected):
    p = _write(tmp_path, doc)
    with pytest.raises(InputError) as e:
        read_manifest(p, DEFAULT_KINDS)
    assert str(e.value).startswith(f"{p}: invalid batch manifest") and expected in str(e.value), str(e.value)


def test_a_kind_declares_its_options_by_class_or_path(tmp_path):
    from femtools.fitting.fit import FitOptions

    p = _write(tmp_path, {"jobs": [{"id": "a", "kind": "mine", "options": {"use_dept": True}}]})
    for options in (FitOptions, "femtools.fitting.fit:FitOptions"):
        with pytest.raises(InputError, match="mine has no option 'use_dept'; did you mean 'use_depth'"):
            read_manifest(p, resolve_kinds({"mine": JobKind("mine", "json:dumps", options=options)}))
    # not importable here (a module only the workers have): the jobs run and fail there with the reason
    (job,) = read_manifest(p, resolve_kinds({"mine": JobKind("mine", "json:dumps", options="nowhere.x:Y")})).jobs
    assert job.options == {"use_dept": True}


def test_cli_refuses_a_misspelt_job_option_with_exit_2_and_starts_nothing(tmp_path):
    from click.testing import CliRunner

    from femtools_cli.main import main

    p = _write(tmp_path, {"jobs": [{"id": "f0", "kind": "fit", "frame": "x", "options": {"level_schedul": "auto"}}]})
    (tmp_path / "build").mkdir()  # the manifest is checked first: no build needed to be told
    res = CliRunner().invoke(main, ["batch", str(tmp_path / "build"), str(p), str(tmp_path / "out")])
    assert res.exit_code == 2, res.output
    assert res.output.strip().splitlines() == [f"femtools: input error: {p}: invalid batch manifest, 1 problem: job 1 "
                                               "('f0'): fit has no option 'level_schedul'; did you mean "
                                               "'level_schedule'?"]
    assert not (tmp_path / "out").exists()


def test_json_lines_numbers_jobs_by_line(tmp_path):
    p = _write(tmp_path, '{"id": "a", "kind": "echo", "frame": "a.npy"}\n\n{"id": "b", "kind": "echo"}\n', "m.jsonl")
    with pytest.raises(InputError) as e:
        read_manifest(p, KINDS)
    assert str(e.value).startswith(str(p)) and "job 3 ('b'): no 'frame'" in str(e.value)
    p.write_text('{"id": "a", "kind": "echo", "frame": "a.npy", "index": 3}\n')
    (job,) = read_manifest(p, KINDS).jobs
    assert job.fields == {"index": 3} and job.spec()["index"] == 3


@pytest.mark.parametrize("jobs,expected", [
    ([{"id": "a b", "kind": "fit", "frame": "x"}], "job 1: id 'a b' must be letters"),
    ([{"id": "../up", "kind": "fit", "frame": "x"}], "job 1: id '../up'"),
    ([{"kind": "fit", "frame": "x"}], "job 1: id None"),
    ([{"id": "a", "kind": "fitt", "frame": "x"}], "job 1 ('a'): kind 'fitt' is not one of echo, fit, track"),
    ([{"id": "a", "kind": "fit"}], "job 1 ('a'): no 'frame'"),
    ([{"id": "a", "kind": "fit", "frame": ""}], "'frame' must be a non-empty path string"),
    ([{"id": "a", "kind": "fit", "frame": 3}], "'frame' must be a non-empty path string, got 3"),
    ([{"id": "a", "kind": "track", "sequnce": "x", "sequence": "y"}], "unknown field 'sequnce'"),
    ([{"id": "a", "kind": "fit", "frame": "x", "options": [1]}], "options must be an object, got list"),
    ([{"id": "a", "kind": "fit", "frame": "x"}, {"id": "A", "kind": "fit", "frame": "y"}],
     "job 2 ('A'): job 1 has the id 'a', differing only in case"),
    ([{"id": "a", "kind": "fit", "frame": "x"}, {"id": "a", "kind": "fit", "frame": "y"}],
     "job 2 ('a'): job 1 has the same id"),
    (["fit x"], "job 1: is a str, expected an object"),
    ([], "lists no jobs"),
])
def test_invalid_jobs_are_named(tmp_path, jobs, expected):
    p = _write(tmp_path, {"jobs": jobs})
    with pytest.raises(InputError) as e:
        read_manifest(p, KINDS)
    assert str(e.value).startswith(f"{p}: ") and expected in str(e.value), str(e.value)


def test_every_problem_is_listed_at_once(tmp_path):
    p = _write(tmp_path, {"jobs": [{"id": "a", "kind": "fit"}, {"id": "b", "kind": "nope"}, {"id": "c", "kind": "fit",
                                                                                          "frame": "ok"}]})
    with pytest.raises(InputError) as e:
        read_manifest(p, KINDS)
    msg = str(e.value)
    assert "2 problems" in msg and "job 1 ('a')" in msg and "job 2 ('b')" in msg and "'c'" not in msg


@pytest.mark.parametrize("doc,expected", [
    ("{not json", "is not JSON (Expecting property name enclosed in double quotes at line 1, column 2)"),
    ("[1, 2]", "must be a JSON object with a 'jobs' list"),
    ({"job": []}, "unknown top-level field 'job'"),
    ({"jobs": {}}, "'jobs' must be a list, got dict"),
    ({"format": "v2", "jobs": [{"id": "a", "kind": "fit", "frame": "x"}]}, "format 'v2' is not 'femtools.batch.v1'"),
    ({"defaults": {"fitt": {}}, "jobs": [{"id": "a", "kind": "fit", "frame": "x"}]}, "defaults: kind 'fitt'"),
    ({"defaults": {"fit": 3}, "jobs": [{"id": "a", "kind": "fit", "frame": "x"}]}, "defaults: options of 'fit'"),
])
def test_invalid_manifest_files(tmp_path, doc, expected):
    p = _write(tmp_path, doc)
    with pytest.raises(InputError) as e:
        read_manifest(p, KINDS)
    assert str(e.value).startswith(str(p)) and expected in str(e.value), str(e.value)


def test_missing_manifest_and_bad_jsonl_line(tmp_path):
    with pytest.raises(InputError, match="batch manifest does not exist"):
        read_manifest(tmp_path / "none.json", KINDS)
    p = _write(tmp_path, '{"id": "a", "kind": "echo", "frame": "x"}\n{oops\n', "m.jsonl")
    with pytest.raises(InputError, match="line 2 is not JSON"):
        read_manifest(p, KINDS)


def test_kinds_resolve_lazily_with_clear_reasons():
    assert JobKind("x", "json:dumps").load() is json.dumps
    with pytest.raises(JobKindError, match=r"job kind 'x' is not available here: cannot import femtools_no_such\.mod"):
        JobKind("x", "femtools_no_such.mod:fn").load()
    with pytest.raises(JobKindError, match="json has no 'nope'"):
        JobKind("x", "json:nope").load()
    with pytest.raises(JobKindError, match="is not callable"):
        JobKind("x", "json:__doc__").load()
    kinds = resolve_kinds({"mine": "json:dumps", "fn": json.loads, "fit": JobKind("other", "json:dumps")})
    assert kinds["mine"].target == "json:dumps" and kinds["fn"].target == "json:loads"
    assert kinds["fit"].name == "fit" and kinds["track"] is DEFAULT_KINDS["track"]
    with pytest.raises(OptionsError, match="not an import path"):
        resolve_kinds({"bad": "json.dumps"})
    with pytest.raises(OptionsError, match="expected a JobKind"):
        resolve_kinds({"bad": 3})


def test_keys_change_with_spec_options_and_inputs(tmp_path):
    frame = tmp_path / "f.npy"
    frame.write_bytes(b"one")
    p = _write(tmp_path, {"jobs": [{"id": "a", "kind": "echo", "frame": "f.npy", "options": {"level": "2000"}}]})
    build_fp = {"model": {"listing_sha256": "x", "files": 3}}
    (job,) = read_manifest(p, KINDS).jobs
    parts = job_key_parts(job, KINDS["echo"], build_fp)
    assert digest(parts) == digest(job_key_parts(job, KINDS["echo"], build_fp))
    p.write_text(json.dumps({"jobs": [{"id": "a", "kind": "echo", "frame": "f.npy", "options": {"level": "4000"}}]}))
    (job2,) = read_manifest(p, KINDS).jobs
    frame.write_bytes(b"two")
    new = job_key_parts(job2, KINDS["echo"], {"model": {"listing_sha256": "y", "files": 3}})
    assert digest(new) != digest(parts)
    assert rerun_reasons(parts, new) == ['option level: "2000" -> "4000"', "input frame changed", "build changed (model)"]
    assert rerun_reasons(None, new) == ["no earlier record of its inputs"]


def test_options_are_checked():
    with pytest.raises(OptionsError, match="n_workers must be >= 0"):
        BatchOptions(n_workers=-1)
    with pytest.raises(OptionsError, match="connect_timeout_s must be > 0"):
        BatchOptions(connect_timeout_s=0)
    with pytest.raises(OptionsError, match="needs engine dask or auto, not process"):
        BatchOptions(engine="process", scheduler="tcp://localhost:8786")


def test_auto_engine_falls_back_to_the_process_pool_without_dask(monkeypatch):
    from femtools.batch import engines

    monkeypatch.setattr(engines, "dask_available", lambda: False)
    assert engines.choose_engine(BatchOptions()) == "process"
    with pytest.raises(OptionsError, match=r"pip install 'femtools\[batch\]'"):
        engines.choose_engine(BatchOptions(engine="dask"))
    with pytest.raises(OptionsError, match="--scheduler needs Dask"):
        engines.choose_engine(BatchOptions(scheduler="tcp://x:1"))
    monkeypatch.setattr(engines, "dask_available", lambda: True)
    assert engines.choose_engine(BatchOptions()) == "dask"
    assert engines.choose_engine(BatchOptions(engine="serial")) == "serial"


def test_the_batch_package_imports_no_numpy():
    # a spawned pool worker unpickles femtools.batch.worker before its BLAS limits are set
    import subprocess
    import sys

    code = ("import sys, femtools.batch.worker, femtools.batch.kinds, femtools.batch.options, femtools.batch.job; "
            "sys.exit(1 if 'numpy' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
