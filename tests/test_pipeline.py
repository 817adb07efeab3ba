"""``femtools build``: the whole pipeline on the small synthetic preset, resumability, failure."""

import json
import shutil

import pytest
from click.testing import CliRunner

from femtools.errors import InputError, OptionsError
from femtools.pipeline import PipelineOptions, apply_overrides, run_pipeline
from femtools.pipeline.runner import default_stage_options
from femtools_cli.main import main


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("build") / "fem"
    r = run_pipeline(out, PipelineOptions(preset="small"))
    return out, r


def test_every_stage_runs_and_one_report(built):
    out, r = built
    names = [s.name for s in r.stages]
    assert names == ["synth", "build-model", "register", "transfer", "uv", "sample", "semantics", "decimate"]
    assert all(s.status == "ran" for s in r.stages)
    assert r.report_html == out / "report" / "index.html" and r.report_html.is_file()
    html = r.report_html.read_text()
    assert "../register/qa/index.html" in html and "Registration" in html
    state = json.loads((out / "pipeline.json").read_text())["stages"]
    assert set(names) <= set(state) and all(state[n]["key"] for n in names)
    assert (out / "model" / "bilinear.json").is_file() and (out / "transfer" / "albedo_mean.npy").is_file()
    from femtools.model import load_bundle
    from femtools.semantics import read_semantics

    for level in (2000, 1000, 500):  # every level carries model, maps, albedo, UVs and semantics
        d = out / "pyramid" / f"level_{level}"
        for f in ("bilinear.json", "maps.npz", "albedo_mean.npy", "model_uv.npy", "semantics.json"):
            assert (d / f).is_file(), (level, f)
        m = load_bundle(d)
        assert abs(m.n_vertices - level) <= 0.02 * level
        # validated against the level mesh: every landmark and contour vertex is on a face
        sem = read_semantics(d / "semantics.json", n_vertices=m.n_vertices, faces=m.faces)
        assert len(sem.landmarks) == 49 and len(sem.contours) == 17


def test_unchanged_stages_are_skipped_and_changed_ones_rerun(built):
    out, _ = built
    again = run_pipeline(out, PipelineOptions(preset="small"))
    assert {s.status for s in again.stages} == {"skipped"}
    before = (out / "model" / "core.npy").stat().st_mtime_ns
    changed = run_pipeline(out, PipelineOptions(preset="small"), overrides=["transfer.mode=nearest"])
    status = {s.name: s.status for s in changed.stages}
    assert status["build-model"] == status["register"] == "skipped"
    assert status["transfer"] == status["sample"] == "ran"  # downstream of the change reruns
    assert (out / "model" / "core.npy").stat().st_mtime_ns == before
    assert json.loads((out / "pipeline.json").read_text())["stages"]["transfer"]["options"]["mode"] == "nearest"
    forced = run_pipeline(out, PipelineOptions(preset="small", force=True), overrides=["transfer.mode=nearest"])
    assert all(s.status == "ran" for s in forced.stages)


def test_failed_stage_keeps_earlier_artifacts_and_resumes(small_synth, tmp_path):
    donor = tmp_path / "donor.mat"
    donor.write_bytes((small_synth / "BFM" / "01_MorphableModel.mat").read_bytes()[:5000])  # truncated
    opts = PipelineOptions(facewarehouse=str(small_synth / "FaceWarehouse"), donor=str(donor),
                           landmarks_model=str(small_synth / "semantics" / "landmarks26_model.json"),
                           landmarks_donor=str(small_synth / "semantics" / "landmarks26_donor.json"))
    out = tmp_path / "fem"
    small = ["decimate.levels=2000,1000"]  # the 3K-vertex test data: the paper's 8K level does not fit
    with pytest.raises(InputError, match="donor.mat"):
        run_pipeline(out, opts, overrides=small)
    state = json.loads((out / "pipeline.json").read_text())["stages"]
    assert state["build-model"]["status"] == "ran" and state["register"]["status"] == "failed"
    assert "donor.mat" in state["register"]["error"]
    assert (out / "model" / "core.npy").is_file() and not (out / "register").exists()
    assert "synth" not in state  # real data: nothing synthetic is written
    shutil.copy(small_synth / "BFM" / "01_MorphableModel.mat", donor)
    r = run_pipeline(out, opts, overrides=small)
    status = {s.name: s.status for s in r.stages}
    assert status["build-model"] == "skipped" and status["register"] == "ran"
    assert "semantics" not in status and status["decimate"] == "ran"  # no semantics file for real data


def test_options_and_overrides_are_checked(tmp_path):
    with pytest.raises(OptionsError, match="both"):
        PipelineOptions(facewarehouse="/data/fw")
    with pytest.raises(OptionsError, match="landmarks"):
        PipelineOptions(facewarehouse="/data/fw", donor="/data/bfm.mat")
    d = default_stage_options(PipelineOptions())
    assert apply_overrides(d, ["build-model.id_dims=40"])["build-model"].id_dims == 40
    assert apply_overrides(d, ["build_model.qa=false"])["build-model"].qa is False
    for bad, msg in (["nope.x=1"], "there is no stage 'nope'"), (["build-model.nope=1"], "no option 'nope'"), \
                    (["build-model.id_dims=abc"], r"^--set build-model.id_dims=abc: 'abc' is not a whole number$"), \
                    (["register.dense_max_distance_mm=abc"],
                     r"^--set register.dense_max_distance_mm=abc: 'abc' is not a number$"), \
                    (["register.dense_max_distance_mm=-1"],
                     r"^--set register.dense_max_distance_mm=-1: dense_max_distance_mm must be"), \
                    (["build-model"], "STAGE.FIELD"):
        with pytest.raises(OptionsError, match=msg):
            apply_overrides(d, bad)
    assert apply_overrides(d, ["decimate.levels=6000,3000"])["decimate"].levels == (6000, 3000)
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "precious.txt").write_text("keep")
    with pytest.raises(InputError, match="not a femtools build"):
        run_pipeline(tmp_path / "x", PipelineOptions(preset="small"))


def test_inputs_are_checked_before_the_first_stage(small_synth, tmp_path):
    sem = small_synth / "semantics"
    base = dict(facewarehouse=str(small_synth / "FaceWarehouse"), landmarks_model=str(sem / "landmarks26_model.json"),
                landmarks_donor=str(sem / "landmarks26_donor.json"))
    out = tmp_path / "fem"
    with pytest.raises(InputError, match=r"BFM: --donor: is a folder; give the file"):
        run_pipeline(out, PipelineOptions(donor=str(small_synth / "BFM"), **base))
    assert not out.exists()  # nothing ran: build-model did not take its minute first
    with pytest.raises(InputError, match="--landmarks-model: file does not exist"):
        run_pipeline(out, PipelineOptions(donor=str(small_synth / "BFM" / "01_MorphableModel.mat"),
                                          **{**base, "landmarks_model": str(tmp_path / "none.json")}))
    with pytest.raises(InputError, match="--facewarehouse: folder does not exist"):
        run_pipeline(out, PipelineOptions(donor=str(small_synth / "BFM" / "01_MorphableModel.mat"),
                                          **{**base, "facewarehouse": str(tmp_path / "nofw")}))
    with pytest.raises(OptionsError, match="--landmarks-model and --landmarks-donor"):
        PipelineOptions(facewarehouse="/x", donor="/y.mat")
    assert not out.exists()


def test_rerun_reasons_name_the_change(built):
    out, _ = built
    run_pipeline(out, PipelineOptions(preset="small"))  # whatever earlier tests left: back to the defaults
    r = run_pipeline(out, PipelineOptions(preset="small"), overrides=["transfer.mode=nearest"])
    st = {s.name: s for s in r.stages}
    assert st["transfer"].status == "ran" and "option mode: barycentric -> nearest" in st["transfer"].reasons
    assert any(x == "upstream stage transfer changed" for x in st["uv"].reasons)
    assert st["register"].status == "skipped"
    r = run_pipeline(out, PipelineOptions(preset="small"))  # the --set dropped: told why it reruns
    st = {s.name: s for s in r.stages}
    assert "option mode: nearest -> barycentric" in st["transfer"].reasons


def test_build_cli(built):
    out, _ = built
    r = CliRunner().invoke(main, ["build", str(out), "--preset", "small", "--set", "transfer.mode=nearest"])
    assert r.exit_code == 0, r.output
    assert "skipped" in r.output and "report" in r.output
    r = CliRunner().invoke(main, ["build", "--show-options", "--set", "register.dense_max_distance_mm=2.5"])
    assert r.exit_code == 0 and '"build-model"' in r.output
    assert json.loads(r.output)["register"]["dense_max_distance_mm"] == 2.5  # resolved, no OUT_DIR needed
    r = CliRunner().invoke(main, ["build", "--show-options", "--set", "register.dense_max_distance_mm=abc"])
    assert r.exit_code == 2 and "'abc' is not a number" in r.output and "--set --set" not in r.output
    r = CliRunner().invoke(main, ["build", str(out), "--set", "bogus"])
    assert r.exit_code == 2 and "STAGE.FIELD" in r.output
