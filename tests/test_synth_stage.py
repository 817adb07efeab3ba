"""The synth stage end to end (small preset) through the real writers and readers."""

import hashlib
import json

import numpy as np
import pytest

from femtools.errors import OptionsError
from femtools.synth import SynthOptions, preset_options, synthesize
from femtools.synth.stage import generate_tensor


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
    assert calls[-1][0] == calls[-1][1]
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
