"""The ``semantics`` stage and CLI: sources, atomic output, segments, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from semantics_fixtures import synthetic, template

from femtools.errors import InputError, OptionsError
from femtools.semantics import read_semantics, write_semantics
from femtools.semantics.stage import SemanticsInputs, SemanticsOptions, semantics_stage

N_TEMPLATE = 1500
NO_QA = SemanticsOptions(render=False)


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """A tiny bundle built on the 1.5K synthetic template, and a synth directory naming it."""
    from femtools.model import BuildOptions, build_bilinear, save_bundle
    from femtools.synth import synthesize

    root = tmp_path_factory.mktemp("sem_stage")
    t = template(N_TEMPLATE)
    rng = np.random.default_rng(0)
    base = t.canonical[None, None]
    tensor = (base + rng.normal(0, 0.5, (3, 2, 1, 3)) + rng.normal(0, 0.2, (3, 2) + t.canonical.shape))
    model = build_bilinear(tensor.astype(np.float32), BuildOptions(), faces=t.triangles(), template_faces=t.quads)
    save_bundle(root / "bundle", model)
    synthesize(root / "synth", _tiny_synth(N_TEMPLATE))
    return root, model


def _tiny_synth(n_template):
    from femtools.synth import SynthOptions

    return SynthOptions(template_vertices=n_template, n_identities=2, n_expressions=1, donor_vertices=2000,
                        n_albedo_components=20, n_shape_components=2)


def _write_transfer(tr, n, *, labels=None, names=(), cmap=None):
    """A transfer output through the transfer stage's own writer (flat grey albedo)."""
    from femtools.atomic import write_json
    from femtools.transfer.albedo import AlbedoModel
    from femtools.transfer.artifacts import TRANSFER_JSON, write_vertex_arrays
    from femtools.transfer.correspondence import save_map

    tr.mkdir(parents=True, exist_ok=True)
    albedo = AlbedoModel(mean=np.full((n, 3), 0.5), basis=np.zeros((3 * n, 1), np.float32), std=np.ones(1))
    write_vertex_arrays(tr, albedo=albedo, segment_labels=labels,
                        segment_weights=None if labels is None else np.eye(len(names))[labels],
                        segments_meta=None if labels is None else {"names": list(names)})
    if cmap is not None:
        save_map(tr / "correspondence.npz", cmap)
    write_json(tr / TRANSFER_JSON, {"n_vertices": n})
    return tr


def _inputs(**kw):
    if "import_path" in kw:
        kw["import_paths"] = (kw.pop("import_path"),)
    return SemanticsInputs(**kw)


def _no_temp_left(d):
    return not [p for p in d.parent.iterdir() if "femtools-tmp" in p.name]


def test_synthetic_source(case, tmp_path):
    root, model = case
    r = semantics_stage(root / "bundle", tmp_path / "sem", NO_QA, _inputs(synth_dir=root / "synth"))
    assert r.source == "synthetic" and r.summary()["landmarks"] == 49 and r.counts["landmarks"] == 49
    sem = read_semantics(r.paths["semantics"], n_vertices=model.n_vertices, faces=model.faces)
    np.testing.assert_array_equal(sem.landmarks, synthetic(N_TEMPLATE).landmarks)
    opts = json.loads((tmp_path / "sem" / "options.json").read_text())
    assert opts["stage"] == "semantics" and "bundle" in opts["inputs"]


def test_failure_keeps_earlier_output(case, tmp_path):
    root, _ = case
    out = tmp_path / "sem"
    semantics_stage(root / "bundle", out, NO_QA, _inputs(synth_dir=root / "synth"))
    before = (out / "semantics.json").read_bytes()
    bad = tmp_path / "bad.csv"
    bad.write_text("nose_tip, 99999999\n")
    with pytest.raises(InputError, match="bad.csv"):
        semantics_stage(root / "bundle", out, NO_QA, _inputs(import_path=bad))
    assert (out / "semantics.json").read_bytes() == before and _no_temp_left(out)
    # a foreign non-empty directory is never replaced
    foreign = tmp_path / "data"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("x")
    with pytest.raises(InputError, match="not a semantics output"):
        semantics_stage(root / "bundle", foreign, NO_QA, _inputs(synth_dir=root / "synth"))
    assert (foreign / "keep.txt").is_file()


def test_import_source_and_segment_attachment(case, tmp_path):
    root, model = case
    n = model.n_vertices
    src = write_semantics(tmp_path / "marked.json", synthetic(N_TEMPLATE).replace(source="imported"))
    labels = (np.arange(n) % 3).astype(np.int8)
    tr = _write_transfer(tmp_path / "transfer", n, labels=labels, names=("a", "b", "c"))
    r = semantics_stage(root / "bundle", tmp_path / "sem", NO_QA, _inputs(import_path=src, transfer_dir=tr))
    assert r.source == "import" and r.semantics.segment_names == ("a", "b", "c")
    np.testing.assert_array_equal(read_semantics(r.paths["semantics"]).segment_labels, labels)
    np.save(tr / "segments_labels.npy", labels[:-1])
    with pytest.raises(InputError, match="segments_labels.npy"):
        semantics_stage(root / "bundle", tmp_path / "sem2", NO_QA, _inputs(import_path=src, transfer_dir=tr))


def test_transfer_source_from_reference_mesh(case, tmp_path):
    from femtools.mesh import write_ply
    from femtools.transfer.correspondence import correspondence_map

    root, model = case
    V = np.asarray(model.synthesize(model.mu_alpha, model.mu_beta), dtype=np.float64)
    F = np.asarray(model.faces)
    write_ply(tmp_path / "ref.ply", V, F)
    ref = write_semantics(tmp_path / "ref.json", synthetic(N_TEMPLATE))
    _write_transfer(tmp_path / "tr", len(V), cmap=correspondence_map(V, V, F))
    opts = SemanticsOptions(render=False, source="transfer", segments="skip")
    r = semantics_stage(root / "bundle", tmp_path / "sem", opts,
                        _inputs(reference=ref, reference_mesh=tmp_path / "ref.ply", transfer_dir=tmp_path / "tr"))
    assert r.semantics.source == "transferred" and not r.semantics.has_segments
    np.testing.assert_array_equal(r.semantics.landmarks, synthetic(N_TEMPLATE).landmarks)
    with pytest.raises(OptionsError, match="needs reference_mesh"):
        semantics_stage(root / "bundle", tmp_path / "x", SemanticsOptions(source="transfer"),
                        _inputs(reference=ref, transfer_dir=tmp_path / "tr"))


def test_bad_inputs(case, tmp_path):
    root, _ = case
    with pytest.raises(OptionsError, match="nothing to make semantics from"):
        semantics_stage(root / "bundle", tmp_path / "a", NO_QA)
    with pytest.raises(InputError, match="not a synth output"):
        semantics_stage(root / "bundle", tmp_path / "b", NO_QA, _inputs(synth_dir=tmp_path))
    other = tmp_path / "synth2"
    from femtools.synth import synthesize

    synthesize(other, _tiny_synth(3000))
    with pytest.raises(InputError, match="not built from this synth output"):
        semantics_stage(root / "bundle", tmp_path / "c", NO_QA, _inputs(synth_dir=other))
    assert not (tmp_path / "c").exists()


def test_cli_with_report(case, tmp_path):
    from click.testing import CliRunner

    from femtools.reporting.render import rendering_available
    from femtools_cli.main import main

    root, _ = case
    ok, why = rendering_available()
    args = ["semantics", str(root / "bundle"), str(tmp_path / "sem"), "--synth-dir", str(root / "synth"),
            "--image-size", "160,160"]
    if not ok:
        args.append("--no-render")
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "semantics: landmarks: 49" in res.output and "semantics: contours: 17" in res.output
    if ok:
        html = (tmp_path / "sem" / "qa" / "index.html").read_text()
        assert "semantics.png" in html and (tmp_path / "sem" / "qa" / "figures" / "segments.png").is_file()
    res = CliRunner().invoke(main, ["semantics", str(root / "bundle"), str(tmp_path / "x")])
    assert res.exit_code != 0 and "nothing to make semantics from" in res.output
