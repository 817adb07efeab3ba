"""The ``register`` stage: known-truth registration, artifacts, report, and bad input."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from registration_cases import synthetic_case

from femtools.errors import InputError
from femtools.registration.dense import DenseFitOptions
from femtools.registration.landmarks import LandmarkFitOptions
from femtools.registration.laplacian import LaplacianOptions
from femtools.registration.stage import RegisterOptions, register_stage


def _paths(root: Path) -> tuple[Path, Path]:
    """The model bundle and the donor file of a synthetic case folder (or a copy of it)."""
    return root / "model", root / "donor" / "BFM" / "01_MorphableModel.mat"


def _lm(root: Path) -> dict:
    """The case's landmark files (a hand-made case is no synth output: they are named explicitly)."""
    return {"landmarks_model": root / "donor" / "semantics" / "landmarks_model.json",
            "landmarks_donor": root / "donor" / "semantics" / "landmarks_donor.json"}


@pytest.fixture(scope="module")
def synth_case(tmp_path_factory):
    """(case folder, true surface): the small preset, donor a left-out identity (tests/registration_cases.py)."""
    root = tmp_path_factory.mktemp("reg_synth")
    case = synthetic_case(root)
    return root, (case.truth, case.faces)


@pytest.fixture(scope="module")
def synth_run(synth_case, tmp_path_factory):
    root, truth = synth_case
    out = tmp_path_factory.mktemp("reg_out") / "reg"
    r = register_stage(*_paths(root), out, RegisterOptions(), **_lm(root))
    return r, truth


def _truth_distance(V, truth):
    from femtools.geometry.surface import SurfaceQuery

    return SurfaceQuery(*truth).closest_points(V).distance


def test_known_truth_errors_fall_step_by_step(synth_run):
    r, truth = synth_run
    d = {k: _truth_distance(s.V, truth) for k, s in r.steps.items()}
    means = [d[k].mean() for k in ("landmarks", "dense", "laplacian")]
    assert means[0] >= means[1] >= means[2], means
    assert means[2] <= 0.05, means
    m = [r.distance_stats[k]["mean"] for k in ("landmarks", "dense", "laplacian")]
    assert m[0] >= m[1] >= m[2] and m[0] > 0.5
    assert r.step3.converged and r.step1.iterations >= 1 and r.step3.stats["factorizations"] <= 6


def test_artifacts_and_report(synth_run):
    r, _ = synth_run
    out = r.out_dir
    for k, name in enumerate(("landmarks", "dense", "laplacian"), start=1):
        V = np.load(out / f"step{k}_vertices.npy")
        np.testing.assert_allclose(V, r.steps[name].V)
        d = np.load(out / f"step{k}_distance_mm.npy")
        assert d.shape == (len(V),) and np.isfinite(d).all()
        assert (out / f"step{k}.obj").stat().st_size > 0
    from femtools.registration.artifacts import read_register

    reg = read_register(out)
    doc = reg.meta
    assert (reg.bundle_dir / "bilinear.json").is_file() and not Path(doc["model"]["bundle"]).is_absolute()
    np.testing.assert_array_equal(reg.registered_vertices(), r.step3.V)
    assert set(doc["steps"]) == {"landmarks", "dense", "laplacian"}
    for s in doc["steps"].values():
        assert {"mean", "median", "p95", "max"} <= set(s["distance_to_donor_mm"])
        assert s["iterations"] >= 1 and len(s["energy_history"]) >= 1
    assert len(doc["alpha"]) > 0 and np.allclose(np.asarray(doc["rigid"]["R"]) @ np.asarray(doc["rigid"]["R"]).T, np.eye(3))
    assert doc["landmarks"]["pairing"] == "by name"
    opts = json.loads((out / "options.json").read_text())
    assert opts["stage"] == "register" and "sha256" in opts["inputs"]["donor"]
    html = r.report_html.read_text()
    assert "Step 3" in html and "p95" in html
    figs = {p.name for p in (out / "qa" / "figures").iterdir()}
    assert "energy.png" in figs
    from femtools.reporting.render import rendering_available

    if rendering_available()[0]:
        assert {"laplacian_overlay.png", "laplacian_heat.png", "landmarks_heat.png"} <= figs


def _case_copy(root: Path, tmp_path: Path) -> Path:
    import shutil

    dst = tmp_path / "case"
    shutil.copytree(root, dst)
    return dst


def test_failure_leaves_nothing_half_written(synth_case, tmp_path, monkeypatch):
    root = synth_case[0]
    mat = _paths(root)[1]
    out = tmp_path / "reg"
    # no overlap after rejection (more pairs required than the model has vertices): clear error
    with pytest.raises(InputError, match="empty overlap"):
        register_stage(root / "model", mat, out, RegisterOptions(render=False, dense=DenseFitOptions(min_pairs=10 ** 6)),
                       **_lm(root))
    assert not out.exists()
    # a failure while the output is being written leaves the previous output exactly as it was
    register_stage(root / "model", mat, out, RegisterOptions(render=False, laplacian=LaplacianOptions(stiffness=(1.0,))),
                   **_lm(root))
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    import femtools.registration.figures as figures

    def boom(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(figures, "registration_report", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        register_stage(root / "model", mat, out, RegisterOptions(render=False), **_lm(root))
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["reg"]  # no temporary siblings left


def test_donor_in_metres_detected(synth_case, tmp_path):
    from femtools.datasets.bfm2009 import read_bfm2009, write_bfm2009

    case = _case_copy(synth_case[0], tmp_path)
    mat = _paths(case)[1]
    donor = read_bfm2009(mat)
    write_bfm2009(mat, dataclasses.replace(donor, shape_mean=donor.shape_mean / 1000.0))
    with pytest.raises(InputError, match=r"other units \(metres\?\).*--landmark-scale") as e:
        register_stage(case / "model", mat, tmp_path / "out", RegisterOptions(render=False), **_lm(case))
    assert str(mat) in str(e.value)
    assert not (tmp_path / "out").exists()


def test_donor_without_landmarks_is_a_clear_error(synth_case, tmp_path):
    case = _case_copy(synth_case[0], tmp_path)
    # a donor that is no synth output's, without a donor landmark file: told which flag to pass
    with pytest.raises(InputError, match="--landmarks-donor"):
        register_stage(*_paths(case), tmp_path / "out",
                       landmarks_model=_lm(case)["landmarks_model"])
    # a landmark file that does not exist: named
    (case / "donor" / "semantics" / "landmarks_donor.json").unlink()
    with pytest.raises(InputError, match="landmarks_donor.json"):
        register_stage(*_paths(case), tmp_path / "out", **_lm(case))
    assert not (tmp_path / "out").exists()


def test_landmark_index_out_of_range_names_the_file(synth_case, tmp_path):
    case = _case_copy(synth_case[0], tmp_path)
    path = case / "donor" / "semantics" / "landmarks_model.json"
    doc = json.loads(path.read_text())
    doc["n_vertices"] = None
    doc["landmarks"][3]["vertex"] = 10 ** 7
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="out of range") as e:
        register_stage(*_paths(case), tmp_path / "out", **_lm(case))
    assert str(path) in str(e.value)


def test_refuses_to_replace_unrelated_directory(synth_case, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "precious.txt").write_text("keep")
    with pytest.raises(InputError, match="refusing"):
        register_stage(*_paths(synth_case[0]), out, **_lm(synth_case[0]))
    assert (out / "precious.txt").read_text() == "keep"


def test_options_nest_the_step_options_and_flatten_them_for_the_cli():
    from femtools.errors import OptionsError
    from femtools.options import build_options, flat_fields

    o = RegisterOptions()
    assert o.landmark == LandmarkFitOptions() and o.dense == DenseFitOptions() and o.laplacian == LaplacianOptions()
    o2 = build_options(RegisterOptions, {"laplacian_stiffness": "2,0.5", "dense_point_to_plane": "false"})
    assert o2.laplacian.stiffness == (2.0, 0.5) and o2.dense.point_to_plane is False
    assert o2 == RegisterOptions(laplacian=LaplacianOptions(stiffness=(2.0, 0.5)),
                                 dense=DenseFitOptions(point_to_plane=False))
    with pytest.raises(OptionsError, match="laplacian_updates_per_stiffness"):
        build_options(RegisterOptions, {"laplacian_updates_per_stiffness": "0"})
    names = [f.name for f in flat_fields(RegisterOptions)]
    assert "dense_max_distance_mm" in names and "landmark_scale" in names and "render" in names
    for f in flat_fields(RegisterOptions):
        assert f.help, f.name


def test_cli_register(synth_case, tmp_path):
    from click.testing import CliRunner

    from femtools_cli.main import main

    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["register", *map(str, _paths(synth_case[0])), str(out), "--no-render",
                                    "--laplacian-stiffness", "3,1,0.3",
                                    "--landmarks-model", str(_lm(synth_case[0])["landmarks_model"]),
                                    "--landmarks-donor", str(_lm(synth_case[0])["landmarks_donor"])])
    assert res.exit_code == 0, res.output
    assert "laplacian" in res.output and "report" in res.output
    assert json.loads((out / "options.json").read_text())["options"]["laplacian_stiffness"] == [3.0, 1.0, 0.3]
    bad = CliRunner().invoke(main, ["register", str(_paths(synth_case[0])[0]), str(tmp_path / "nope.mat"), str(out)])
    assert bad.exit_code == 2 and "donor file not found" in bad.output


def test_clockwise_h5_donor_is_turned_outward_and_the_user_is_told(synth_case, synth_run, tmp_path):
    """Issue 17 item 17: a BFM 2017 .h5 whose cells run clockwise registered badly and silently
    (here, on the small preset, it failed with a misleading "empty overlap after rejection")."""
    from click.testing import CliRunner

    from femtools.datasets.bfm2009 import read_bfm2009
    from femtools.datasets.bfm2017 import write_bfm2017
    from femtools.geometry.orientation import reverse_faces
    from femtools_cli.main import main

    root = synth_case[0]
    donor = read_bfm2009(_paths(root)[1])
    h5 = write_bfm2017(tmp_path / "cw.h5", dataclasses.replace(donor, F=reverse_faces(donor.F)))
    out = tmp_path / "reg"
    res = CliRunner().invoke(main, ["register", str(root / "model"), str(h5), str(out), "--no-render",
                                    "--landmarks-model", str(_lm(root)["landmarks_model"]),
                                    "--landmarks-donor", str(_lm(root)["landmarks_donor"])])
    assert res.exit_code == 0, res.output
    warned = [ln for ln in res.output.splitlines() if ln.startswith("register: warning: ")]
    assert len(warned) == 1 and f"{h5}: the triangles of /shape/representer/cells face inward" in warned[0], res.output
    doc = json.loads((out / "registration.json").read_text())
    assert doc["warnings"] == [warned[0].removeprefix("register: warning: ")]
    # the same figures as the donor read the right way round (synth_run: the .mat, BFM's winding)
    ref = synth_run[0].distance_stats["laplacian"]
    got = doc["steps"]["laplacian"]["distance_to_donor_mm"]
    assert got["median"] < 0.01 and got["mean"] == pytest.approx(ref["mean"], abs=0.01), (got, ref)
