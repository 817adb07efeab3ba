"""The decimate stage and CLI: artifacts, carried arrays, level bundles, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from femtools.errors import InputError, MeshValidationError, OptionsError
from femtools.pyramid import DecimateOptions, decimate_stage, load_level_map

LEVELS = (2000, 1000)


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    from femtools.model import BuildOptions, build_bilinear, save_bundle
    from femtools.synth import preset_options
    from femtools.synth.stage import generate_tensor

    template, _, tensor = generate_tensor(preset_options("small"))
    model = build_bilinear(tensor, BuildOptions(id_dims=8, exp_dims=5), faces=template.triangles())
    return save_bundle(tmp_path_factory.mktemp("pyr") / "model", model), model


@pytest.fixture(scope="module")
def transfer_dir(bundle, tmp_path_factory):
    _, model = bundle
    rng = np.random.default_rng(1)
    n = model.n_vertices
    d = tmp_path_factory.mktemp("transfer")
    np.save(d / "albedo_mean.npy", rng.random((n, 3)))
    np.save(d / "albedo_basis.npy", rng.standard_normal((3 * n, 4)).astype(np.float32))
    np.save(d / "albedo_std.npy", np.array([0.3, 0.2, 0.1, 0.05]))
    np.save(d / "segments_labels.npy", rng.integers(-1, 4, n).astype(np.int8))
    (d / "segments.json").write_text(json.dumps({"names": ["a", "b", "c", "d"]}))
    (d / "transfer.json").write_text("{}")
    np.save(d / "model_uv.npy", rng.random((n, 2)))
    return d


@pytest.fixture(scope="module")
def run(bundle, transfer_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "pyramid"
    r = decimate_stage(bundle[0], out, DecimateOptions(levels=LEVELS, quality_pairs=2, render=False),
                       transfer_dir=transfer_dir, uv_dir=transfer_dir)
    return r, out


def test_stage_writes_levels_maps_and_carried_arrays(bundle, transfer_dir, run):
    from femtools.model import load_bundle

    r, out = run
    _, model = bundle
    meta = json.loads((out / "pyramid.json").read_text())
    assert (out / "options.json").is_file() and (out / "maps_between.npz").is_file()
    assert meta["n_full_vertices"] == model.n_vertices and not meta["warnings"]
    for k in LEVELS:
        ldir = out / f"level_{k}"
        lm = load_bundle(ldir, verify=True)
        lmap = load_level_map(ldir / "maps.npz")
        idx = lmap.level_to_full
        assert abs(lm.n_vertices - k) <= 0.02 * k and len(idx) == lm.n_vertices
        a, b = model.U_id[3], model.U_exp[2]
        # float32 products of fewer rows: rounding only, within the bound for any kernel
        from tolerances import synthesis_atol

        np.testing.assert_allclose(lm.synthesize(a, b), model.synthesize(a, b)[idx], atol=synthesis_atol(model, a, b))
        np.testing.assert_array_equal(lm.mu_alpha, model.mu_alpha)
        np.testing.assert_array_equal(np.load(ldir / "albedo_mean.npy"), np.load(transfer_dir / "albedo_mean.npy")[idx])
        basis = np.load(transfer_dir / "albedo_basis.npy")
        np.testing.assert_array_equal(np.load(ldir / "albedo_basis.npy").reshape(-1, 3, 4),
                                      basis.reshape(-1, 3, 4)[idx])
        np.testing.assert_array_equal(np.load(ldir / "segments_labels.npy"),
                                      np.load(transfer_dir / "segments_labels.npy")[idx])
        np.testing.assert_array_equal(np.load(ldir / "model_uv.npy"), np.load(transfer_dir / "model_uv.npy")[idx])
        assert (ldir / "segments.json").is_file()
        q = meta["levels"][str(k)]["quality"]
        assert q["boundary_loops_kept"] and q["topology"]["n_nonmanifold_edges"] == 0
        assert q["n_flipped_faces"] == 0 and len(q["per_shape"]) == 3
        assert 0 < q["hausdorff_mm"]["max"] < 10
    assert r.seconds["decimate"] > 0


def test_level_above_full_count_is_a_clear_error(bundle, tmp_path):
    with pytest.raises(OptionsError, match="above the model's"):
        decimate_stage(bundle[0], tmp_path / "o", DecimateOptions(levels=(99999, 1000), render=False))
    assert not (tmp_path / "o").exists()
    with pytest.raises(OptionsError, match="decreasing"):
        DecimateOptions(levels=(1000, 2000))


def test_non_manifold_model_is_a_clear_error(bundle, tmp_path):
    from femtools.model import save_bundle
    from femtools.model.bilinear import BilinearModel

    _, model = bundle
    F = np.asarray(model.faces)
    from femtools.geometry.topology import mesh_stats

    st = mesh_stats(np.zeros((model.n_vertices, 3)) + np.arange(model.n_vertices)[:, None], F)
    rim = {v for loop in st.boundary_loops for v in loop}
    f = next(f for f in F if not set(f.tolist()) & rim)  # an interior face: its edges have two faces
    a, b = f[0], f[1]
    c = next(v for v in range(model.n_vertices) if v not in f)
    bad = BilinearModel(**{k: getattr(model, k) for k in ("core", "U_id", "U_exp", "sv_id", "sv_exp", "mu_alpha",
                                                            "sigma_alpha", "mu_beta", "sigma_beta")},
                        faces=np.vstack([F, [[a, b, c]]]))  # a third face on edge (a, b)
    p = save_bundle(tmp_path / "bad", bad)
    with pytest.raises(MeshValidationError, match="cannot be decimated.*non-manifold"):
        decimate_stage(p, tmp_path / "o", DecimateOptions(levels=(1000,), render=False))


def test_bad_carry_inputs_and_destination(bundle, tmp_path):
    (tmp_path / "t").mkdir()
    opts = DecimateOptions(levels=(1000,), quality_pairs=0, render=False)
    with pytest.raises(InputError, match="not a transfer output"):
        decimate_stage(bundle[0], tmp_path / "o", opts, transfer_dir=tmp_path / "t")
    (tmp_path / "t" / "transfer.json").write_text("{}")
    np.save(tmp_path / "t" / "albedo_mean.npy", np.zeros((5, 3)))
    with pytest.raises(InputError, match="albedo_basis.npy: missing albedo file"):
        decimate_stage(bundle[0], tmp_path / "o", opts, transfer_dir=tmp_path / "t")
    assert not (tmp_path / "o").exists()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "data.txt").write_text("x")
    with pytest.raises(InputError, match="not a decimate output"):
        decimate_stage(bundle[0], tmp_path / "mine", DecimateOptions(levels=(1000,), render=False))
    assert (tmp_path / "mine" / "data.txt").is_file()


def test_cli_decimate(bundle, tmp_path):
    from click.testing import CliRunner

    from femtools_cli.main import main

    r = CliRunner().invoke(main, ["decimate", str(bundle[0]), str(tmp_path / "o"), "--levels", "1500",
                                  "--quality-pairs", "1", "--no-render"])
    assert r.exit_code == 0, r.output
    assert "levels 1500: vertices 1500" in r.output and (tmp_path / "o" / "level_1500" / "maps.npz").is_file()
    r = CliRunner().invoke(main, ["decimate", str(bundle[0]), str(tmp_path / "o2"), "--levels", "90000"])
    assert r.exit_code != 0 and "above" in r.output
