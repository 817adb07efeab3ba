"""The synth stage end to end (small preset) through the real writers and readers."""

import hashlib
import json

import numpy as np
import pytest

from femtools.errors import InputError, OptionsError
from femtools.synth import SynthOptions, preset_options, read_synth, synthesize, synthetic_template
from femtools.synth.stage import STEPS, generate_tensor


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "data"
    calls = []
    res = synthesize(out, preset_options("small"), progress=lambda d, t, l: calls.append((d, t, l)))
    return out, res, calls


def test_small_end_to_end_through_readers(small):
    from femtools.datasets.bfm2009 import read_bfm2009
    from femtools.datasets.facewarehouse import read_facewarehouse
    from femtools.landmarks import read_landmarks

    out, res, calls = small
    assert calls[-1][0] == calls[-1][1] and [c[2] for c in calls] == list(STEPS)
    assert res.summary() == {"identities": 20, "expressions": 10, "template_vertices": res.n_template_vertices,
                             "donor_vertices": res.n_donor_vertices}
    fw = read_facewarehouse(out / "FaceWarehouse")
    assert fw.tensor.shape == (20, 10, res.n_template_vertices, 3)
    assert fw.template.n_vertices == res.n_template_vertices
    _t, _z, tensor = generate_tensor(preset_options("small"))
    np.testing.assert_allclose(fw.tensor, tensor, atol=1e-3)
    donor = read_bfm2009(out / "BFM" / "01_MorphableModel.mat")
    assert donor.shape_mean.shape == (res.n_donor_vertices, 3)
    assert donor.tex_basis.shape[1] == 20 and donor.segments is not None
    lm_m = read_landmarks(out / "semantics" / "landmarks26_model.json", n_vertices=fw.template.n_vertices)
    lm_d = read_landmarks(out / "semantics" / "landmarks26_donor.json", n_vertices=len(donor.shape_mean))
    assert len(lm_m) == len(lm_d) == 26 and lm_m.names == lm_d.names
    np.testing.assert_allclose(lm_d.positions, donor.shape_mean[lm_d.vertices], atol=1e-2)
    opts = json.loads((out / "options.json").read_text())
    assert opts["stage"] == "synth" and opts["options"]["n_identities"] == 20


def test_read_synth(small):
    out, res, _ = small
    syn = read_synth(out)
    assert (syn.facewarehouse, syn.donor) == (out / "FaceWarehouse", out / "BFM" / "01_MorphableModel.mat")
    assert syn.landmarks_model == out / "semantics" / "landmarks26_model.json"
    assert syn.landmarks_donor == out / "semantics" / "landmarks26_donor.json"
    assert syn.options == preset_options("small") and syn.n_template_vertices == res.n_template_vertices
    assert syn.record == out / "synth.json" and res.paths["synth"] == syn.record
    for key in ("facewarehouse", "donor", "landmarks_model", "landmarks_donor"):
        assert res.paths[key] == getattr(syn, key), key
    # the template regenerated from the options is the one the dataset was written on
    from femtools.datasets.facewarehouse import read_facewarehouse

    template = synthetic_template(out)
    fw = read_facewarehouse(syn.facewarehouse, testers=1, n_expressions=1)
    assert template.n_vertices == fw.template.n_vertices
    np.testing.assert_array_equal(template.quads, fw.template.faces)


def test_read_synth_bad_folders(small, tmp_path):
    import shutil

    out, _res, _ = small
    with pytest.raises(InputError, match="does not exist"):
        read_synth(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"empty: not a synth output \(no synth.json\)"):
        read_synth(tmp_path / "empty")
    copy = tmp_path / "copy"
    shutil.copytree(out / "semantics", copy / "semantics")
    shutil.copytree(out / "BFM", copy / "BFM")
    for name in ("synth.json", "options.json"):
        shutil.copy(out / name, copy / name)
    with pytest.raises(InputError, match="FaceWarehouse: missing"):
        read_synth(copy)
    (copy / "FaceWarehouse").mkdir()
    (copy / "BFM" / "01_MorphableModel.mat").unlink()
    with pytest.raises(InputError, match="01_MorphableModel.mat: missing"):
        read_synth(copy)
    shutil.copy(out / "BFM" / "01_MorphableModel.mat", copy / "BFM")
    meta = json.loads((out / "synth.json").read_text())
    (copy / "synth.json").write_text(json.dumps({**meta, "template": {"n_vertices": 12}}))
    with pytest.raises(InputError, match="synth.json: records a 12-vertex template"):
        read_synth(copy).template()
    opts = json.loads((out / "options.json").read_text())
    (copy / "options.json").write_text(json.dumps({**opts, "stage": "uv"}))
    with pytest.raises(InputError, match="options.json: not the options.json of a `femtools synth` run"):
        read_synth(copy)
    (copy / "options.json").write_text(json.dumps({**opts, "options": {**opts["options"], "n_expressions": 99}}))
    with pytest.raises(InputError, match="options.json: options do not regenerate the data"):
        read_synth(copy)
    # an output written before synth.json: the same layout, recognised by its options.json
    shutil.copy(out / "options.json", copy / "options.json")
    (copy / "synth.json").unlink()
    syn = read_synth(copy)
    assert syn.record == copy / "options.json" and syn.n_template_vertices is None
    assert syn.donor == copy / "BFM" / "01_MorphableModel.mat" and syn.options == preset_options("small")


def test_refuses_to_replace_unrelated_directory(tmp_path):
    other = tmp_path / "data"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match=r"not a synth output \(no synth.json\)"):
        synthesize(other, preset_options("small", n_identities=2, n_expressions=2))
    assert (other / "keep.txt").read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == ["data"]


def test_deterministic_bytes(small, tmp_path):
    out, _res, _ = small
    again = tmp_path / "again"
    synthesize(again, preset_options("small"))
    for rel in ("FaceWarehouse/Tester_1/Blendshape/shape.bs", "FaceWarehouse/Tester_20/Blendshape/shape_0.obj",
                "semantics/landmarks26_donor.json", "semantics/landmarks26_model.json", "options.json",
                "BFM/01_MorphableModel.mat"):
        assert _digest(out / rel) == _digest(again / rel), rel


def test_seed_changes_data():
    a = generate_tensor(preset_options("small", n_identities=3, n_expressions=3))[2]
    b = generate_tensor(preset_options("small", n_identities=3, n_expressions=3, seed=1))[2]
    assert a.shape == b.shape and not np.allclose(a, b)


def test_options_validated():
    with pytest.raises(OptionsError):
        SynthOptions(n_expressions=48)
    with pytest.raises(OptionsError):
        SynthOptions(n_albedo_components=10)
    with pytest.raises(OptionsError):
        preset_options("huge")
    import dataclasses

    for f in dataclasses.fields(SynthOptions):
        assert f.metadata.get("help"), f.name


def test_failed_run_leaves_previous_output(small, tmp_path, monkeypatch):
    out = tmp_path / "keep"
    synthesize(out, preset_options("small", n_identities=2, n_expressions=2))
    before = _digest(out / "options.json")
    import femtools.synth.stage as stage

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(stage, "build_donor", boom)
    with pytest.raises(RuntimeError):
        synthesize(out, preset_options("small", n_identities=3, n_expressions=2))
    assert _digest(out / "options.json") == before
