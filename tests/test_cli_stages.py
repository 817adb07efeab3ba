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


# -- marking the registration landmarks on real data: export-mesh -> PickPoints -> import-pp -----

def _write_pp(path, names, points):
    rows = "".join(f' <point x="{x!r}" y="{y!r}" z="{z!r}" active="1" name="{n}"/>\n'
                   for n, (x, y, z) in zip(names, points.tolist()))
    path.write_text(f"<!DOCTYPE PickedPoints>\n<PickedPoints>\n{rows}</PickedPoints>\n")
    return path


def test_export_mesh_and_import_pickpoints_recover_the_synth_landmarks(small_synth, tmp_path):
    """The README's marking steps on the synthetic data, whose 26 landmarks are the known truth:
    points 'picked' 0.05 mm off the true vertices of the exported meshes come back as exactly
    the synth's landmark files, and the registration's reader accepts them."""
    from femtools.datasets.bfm import read_donor
    from femtools.landmarks import read_landmarks
    from femtools.mesh.ply import read_ply_colors

    donor_mat = small_synth / "BFM" / "01_MorphableModel.mat"
    truth = {"donor": read_landmarks(small_synth / "semantics" / "landmarks26_donor.json"),
             "model": read_landmarks(small_synth / "semantics" / "landmarks26_model.json")}
    r = run("export-mesh", donor_mat, tmp_path / "donor_mean.ply")
    assert r.exit_code == 0, r.output
    assert "vertex colours" in r.output and f"output {tmp_path / 'donor_mean.ply'}" in r.output
    r = run("landmarks", "template", tmp_path / "femtools26.pptpl")
    assert r.exit_code == 0 and "26 names" in r.output and (tmp_path / "femtools26.pptpl").is_file(), r.output
    r = run("export-mesh", small_synth / "FaceWarehouse", tmp_path / "template.obj")
    assert r.exit_code == 0 and "Tester_1 neutral" in r.output and "uv" in r.output, r.output
    run("export-mesh", small_synth / "FaceWarehouse", tmp_path / "template.ply")
    donor = read_donor(donor_mat)
    rng = np.random.default_rng(0)
    for kind, mesh in (("donor", tmp_path / "donor_mean.ply"), ("model", tmp_path / "template.ply")):
        V = read_ply_colors(mesh)[0].V
        lm = truth[kind]
        off = rng.normal(size=(len(lm), 3))
        off *= 0.05 / np.linalg.norm(off, axis=1, keepdims=True)
        pp = _write_pp(tmp_path / f"{kind}.pp", lm.names, V[lm.vertices] + off)
        # MESH as the exported file or as its source: the same vertices
        for source in (mesh, donor_mat if kind == "donor" else small_synth / "FaceWarehouse"):
            out = tmp_path / f"{kind}_{source.name}.json"
            r = run("landmarks", "import-pp", pp, source, out)
            assert r.exit_code == 0, r.output
            # the only warning: landmarks the synth itself puts on one vertex (the lips' inner midpoints
            # of the slightly open mouth on the coarse donor)
            shared = [n for n, v in zip(lm.names, lm.vertices) if (lm.vertices == v).sum() > 1]
            warned = [ln for ln in r.output.splitlines() if "warning" in ln]
            assert all("snap to the same vertex" in ln for ln in warned) and len(warned) == len(shared) // 2
            assert all(n in "".join(warned) for n in shared) and "26 landmarks on" in r.output
            assert "nose_tip" in r.output and "snap   0.050 mm" in r.output
            back = read_landmarks(out, n_vertices=donor.n_vertices if kind == "donor" else len(V))
            assert back.names == lm.names and back.groups == lm.groups
            np.testing.assert_array_equal(back.vertices, lm.vertices)
    # one point dragged 3 mm off: flagged against the default 2 mm, not against --max-snap-mm 5
    lm = truth["donor"]
    P = donor.shape_mean[lm.vertices].copy()
    P[lm.index("nose_tip")] += [0.0, 0.0, 3.0]
    pp = _write_pp(tmp_path / "far.pp", lm.names, P)
    r = run("landmarks", "import-pp", pp, donor_mat, tmp_path / "far.json")
    assert r.exit_code == 0 and "> 2 mm" in r.output and "warning: " in r.output and "nose_tip (3.00 mm)" in r.output
    r = run("landmarks", "import-pp", pp, donor_mat, tmp_path / "far.json", "--max-snap-mm", "5")
    assert r.exit_code == 0 and "> 5 mm" not in r.output and "more than" not in r.output


def test_export_mesh_and_import_pp_bad_input(built, tmp_path):
    bundle, _ = built
    r = run("export-mesh", bundle, tmp_path / "mean.obj")
    assert r.exit_code == 0 and "model mean face" in r.output, r.output
    _one_line_error(run("export-mesh", bundle, tmp_path / "mean.stl"), "mean.stl", ".ply or .obj")
    (tmp_path / "notes.txt").write_text("x")
    _one_line_error(run("export-mesh", tmp_path / "notes.txt", tmp_path / "m.ply"), "notes.txt", "expected a donor")
    pp = _write_pp(tmp_path / "a.pp", ["nose_tip"], np.zeros((1, 3)))
    _one_line_error(run("landmarks", "import-pp", pp, tmp_path / "notes.txt", tmp_path / "a.json"), "notes.txt")
    _one_line_error(run("landmarks", "import-pp", pp, tmp_path / "mean.obj", tmp_path / "a.txt"), "a.txt", ".json")
    (tmp_path / "bad.pp").write_text("<PickedPoints><point")
    _one_line_error(run("landmarks", "import-pp", tmp_path / "bad.pp", tmp_path / "mean.obj", tmp_path / "a.json"),
                    "bad.pp", "bad XML")
    assert not (tmp_path / "a.json").exists() and not (tmp_path / "m.ply").exists()
    # a bundle: its mean face (three of the paper's landmarks on three vertices of it: one point
    # alone is refused, the rigid fit needs three off one line)
    from femtools.landmarks_pp import paper_landmark_names
    from femtools.model import load_bundle

    m = load_bundle(bundle)
    V = m.synthesize(m.mu_alpha, m.mu_beta)
    picks = [int(np.argmin(V[:, 0])), int(np.argmax(V[:, 0])), int(np.argmax(V[:, 1]))]
    pp3 = _write_pp(tmp_path / "a3.pp", list(paper_landmark_names()[:3]), V[picks])
    r = run("landmarks", "import-pp", pp3, bundle, tmp_path / "a.json")
    assert r.exit_code == 0 and "model mean face" in r.output, r.output
    _one_line_error(run("landmarks", "import-pp", pp, bundle, tmp_path / "a1.json"), "a.pp", "at least 3")


def test_landmarks_detect_without_the_extra_exits_2_with_the_hint(tmp_path, no_dlib):

    from PIL import Image


    (tmp_path / "frames").mkdir()
    Image.fromarray(np.full((32, 32, 3), 128, np.uint8)).save(tmp_path / "frames" / "frame_0001.png")
    r = run("landmarks", "detect", tmp_path / "frames", tmp_path / "lm.csv")
    _one_line_error(r, "femtools[detect]", "dlib")
    assert not (tmp_path / "lm.csv").exists()
    _one_line_error(run("landmarks", "detect", tmp_path / "nowhere", tmp_path / "lm.csv"), "nowhere")


@pytest.mark.skipif(not all(__import__("importlib").util.find_spec(m) for m in ("dlib", "face_recognition_models")),
                    reason="needs the detect extra (pip install 'femtools[detect]')")
def test_landmarks_detect_with_the_extra(tmp_path):
    from PIL import Image

    (tmp_path / "frames").mkdir()
    Image.fromarray(np.full((64, 64, 3), 128, np.uint8)).save(tmp_path / "frames" / "frame_0001.png")
    _one_line_error(run("landmarks", "detect", tmp_path / "frames", tmp_path / "lm.csv", "--upsample", "0"),
                    "no face found in any of the 1 frames")


def test_build_takes_the_real_data_flags(small_synth):
    sem = small_synth / "semantics"
    r = run("build", "--facewarehouse", small_synth / "FaceWarehouse", "--donor",
            small_synth / "BFM" / "01_MorphableModel.mat", "--landmarks-model", sem / "landmarks26_model.json",
            "--landmarks-donor", sem / "landmarks26_donor.json", "--show-options")
    assert r.exit_code == 0, r.output
