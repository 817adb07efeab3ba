"""The stages through the command line: the main job on the small synthetic preset, and bad
input reported as one line naming the file, with exit status 2 and earlier artifacts intact."""

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from femtools_cli.main import main


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def built(small_synth, tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "model"
    r = run("build-model", small_synth / "FaceWarehouse", out, "--qa-vertices", "0")
    assert r.exit_code == 0, r.output
    return out, r.output


def test_synth_small_via_cli(tmp_path):
    r = run("synth", tmp_path / "s", "--preset", "small", "--n-identities", "4", "--n-expressions", "3")
    assert r.exit_code == 0, r.output
    opts = json.loads((tmp_path / "s" / "options.json").read_text())["options"]
    # explicit options override the preset, the rest come from it
    assert opts["n_identities"] == 4 and opts["n_expressions"] == 3 and opts["template_vertices"] == 3000
    assert len(list((tmp_path / "s" / "FaceWarehouse").glob("Tester_*"))) == 4
    assert "synth: identities: 4" in r.output and "synth: expressions: 3" in r.output


def test_build_model_via_cli(built, small_synth):
    out, output = built
    # the summary the pipeline records, and the clipping of the asked 50 x 25 dims to the data
    assert "build-model: id_dims: 20" in output and "build-model: exp_dims: 10" in output
    assert "warning: asked for 50 x 25" in output and "clipped to the data's 20 x 10" in output
    from femtools.datasets.facewarehouse import read_facewarehouse
    from femtools.model import load_bundle

    m = load_bundle(out)
    T = read_facewarehouse(small_synth / "FaceWarehouse").tensor
    # full rank on this small set: every training mesh is reproduced
    np.testing.assert_allclose(m.synthesize_training(3, 7), T[3, 7], atol=1e-3)
    saved = json.loads((out / "options.json").read_text())
    assert saved["stage"] == "build-model" and saved["options"]["id_dims"] == 50
    assert (out / "qa" / "index.html").is_file()


def test_qa_and_datasets_check_via_cli(small_synth, tmp_path):
    r = run("qa", small_synth / "FaceWarehouse", tmp_path / "qa")
    assert r.exit_code == 0, r.output
    assert "qa: boundary_loops: 4" in r.output
    r = run("datasets", "check", small_synth, "--json", tmp_path / "check.json")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "check.json").read_text())["ok"] is True
    r = run("datasets", "check", small_synth, "--strict")
    assert r.exit_code == 1 and "FAIL" in r.output


def _one_line_error(r, *needles):
    assert r.exit_code == 2, r.output
    lines = [l for l in r.output.splitlines() if l.startswith("femtools:")]
    assert len(lines) == 1, r.output
    for n in needles:
        assert n in lines[0], lines[0]


def test_build_model_bad_input_keeps_earlier_bundle(built, small_synth, tmp_path):
    out, _ = built
    before = (out / "core.npy").read_bytes()
    bad = tmp_path / "bad"
    shutil.copytree(small_synth / "FaceWarehouse", bad)
    bs = bad / "Tester_7" / "Blendshape" / "shape.bs"
    bs.write_bytes(bs.read_bytes()[:-100])  # truncated
    _one_line_error(run("build-model", bad, out), "Tester_7", "shape.bs", "truncated")
    assert (out / "core.npy").read_bytes() == before
    assert not [p for p in out.parent.iterdir() if "femtools-tmp" in p.name]

    shutil.rmtree(bad / "Tester_7")
    (bad / "Tester_3" / "Blendshape" / "shape.bs").unlink()
    (bad / "Tester_3" / "Blendshape" / "shape_0.obj").unlink()
    _one_line_error(run("build-model", bad, tmp_path / "new"), "Tester_3")
    assert not (tmp_path / "new").exists()
    _one_line_error(run("build-model", tmp_path / "nowhere", tmp_path / "new2"), "nowhere")


def test_bad_option_is_reported(small_synth, tmp_path):
    r = run("synth", tmp_path / "s", "--n-expressions", "99")
    _one_line_error(r, "n_expressions")
    assert not (tmp_path / "s").exists()
    r = run("build-model", small_synth / "FaceWarehouse", tmp_path / "m", "--units", "furlong")
    assert r.exit_code == 2 and "furlong" in r.output
