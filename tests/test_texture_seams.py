"""The fit's texture, OBJ and glb in the model atlas per face corner (issue 21): on a model that runs past
its donor's rim (several charts, seams), the texels beside a seam map back to their own 3-D points on
both sides of it, and fit.obj / fit.glb carry the atlas's corner UVs. The per-vertex UVs would not."""

from types import SimpleNamespace

import numpy as np
import pytest

from femtools.fitting.texture import texture_atlas
from femtools.uv.artifacts import read_model_uv
from tests.test_gltf import Glb
from tests.test_uv_atlas import head  # noqa: F401  (the fixture: the uv stage on a model past the donor)

SIZE = 256


@pytest.fixture(scope="module")
def seams(head):  # noqa: F811
    from femtools.model.bundle import load_bundle

    root, out, _, F = head
    atlas = read_model_uv(out, atlas=True)
    model = load_bundle(root / "bundle")
    V = model.synthesize(model.mu_alpha, model.mu_beta)
    assert len(atlas.seams) > 10 and atlas.n_charts >= 2  # the case this file is for
    on_seam = np.isin(F, atlas.split_vertices).any(axis=1)
    return SimpleNamespace(root=root, uv_dir=out, atlas=atlas, F=F, V=V, model=model, on_seam=on_seam)


def _centroid_miss(tex_atlas, s, uv, faces_uv) -> np.ndarray:
    """Per face beside a seam: the 3-D distance (mm) from its centroid to the point the texel at its
    UV centroid holds (NaN where no texel is there)."""
    img = tex_atlas.image(tex_atlas.points(s.V), np.nan)
    f = np.flatnonzero(s.on_seam)
    c_uv = uv[faces_uv[f]].mean(axis=1)
    row = np.clip(((1.0 - c_uv[:, 1]) * SIZE).astype(int), 0, SIZE - 1)
    col = np.clip((c_uv[:, 0] * SIZE).astype(int), 0, SIZE - 1)
    return np.linalg.norm(img[row, col] - s.V[s.F[f]].mean(axis=1), axis=1)


def test_texels_beside_a_seam_map_back_to_their_points(seams):
    s = seams
    a = texture_atlas(s.atlas.uv, s.F, (SIZE, SIZE), faces_uv=s.atlas.faces_uv)
    edge = np.linalg.norm(s.V[s.F[:, 1]] - s.V[s.F[:, 0]], axis=1).mean()
    miss = _centroid_miss(a, s, s.atlas.uv, s.atlas.faces_uv)
    seen = np.isfinite(miss)
    assert seen.mean() > 0.9  # the atlas's triangles have area: their centroids' texels are theirs
    # a texel's point is within a texel of the centroid: far below a triangle's size, on both sides
    assert np.nanmax(miss) < 0.5 * edge
    both = np.unique(s.atlas.chart[np.flatnonzero(s.on_seam)[seen]])
    assert len(both) >= 2, "faces on both sides of the seams are checked"
    # the corners are model vertices whatever UV row laid them out
    assert a.corners.max() < len(s.V)
    # the per-vertex UVs put the split vertices' triangles across the charts: their texels are elsewhere
    pv = texture_atlas(s.atlas.uv[:len(s.V)], s.F, (SIZE, SIZE))
    off = _centroid_miss(pv, s, s.atlas.uv, s.atlas.faces_uv)
    assert np.mean(~(off < 0.5 * edge)) > 0.2


def test_fit_obj_and_glb_carry_the_atlas_corners(seams, tmp_path):
    from dataclasses import replace

    from femtools.fitting.fit import FitOptions
    from femtools.fitting.fit_stage import _write_glb, _write_mesh
    from femtools.fitting.texture import TextureOptions
    from femtools.mesh.obj import read_obj

    s = seams
    n = len(s.V)
    full = SimpleNamespace(model=s.model, faces=s.F, uv=s.atlas.uv[:n], atlas=s.atlas, albedo=None)
    b = SimpleNamespace(full=full, texture_dir=s.uv_dir)
    r = SimpleNamespace(vertices=lambda m: s.V, albedo_coeffs=np.zeros(3), sh=None, alpha=s.model.mu_alpha,
                        beta=s.model.mu_beta, R=np.eye(3), t=np.array([0.0, 0.0, 600.0]), camera=None,
                        status="converged", albedo=lambda m: None)
    o = replace(FitOptions(), texture=TextureOptions(enabled=False))  # the PCA albedo's fit.obj / fit.png
    paths = _write_mesh(tmp_path, b, r, None, o)
    obj = read_obj(tmp_path / paths["mesh"])
    corners_uv = np.asarray(obj.uv)[np.asarray(obj.faces_uv)]
    np.testing.assert_allclose(corners_uv, s.atlas.uv[s.atlas.faces_uv], atol=1e-6)  # as written, 6+ digits
    np.testing.assert_array_equal(np.asarray(obj.faces), s.F)
    _write_glb(tmp_path, b, r, tmp_path / paths["texture"])
    g = Glb(tmp_path / "fit.glb")
    gf, mv = g.faces(), g.model_vertex()
    np.testing.assert_array_equal(mv[gf], s.F)  # the model's triangles, split at the seams
    st = g.attr("TEXCOORD_0").astype(np.float64)
    np.testing.assert_allclose(np.column_stack([st[:, 0], 1.0 - st[:, 1]])[gf], s.atlas.uv[s.atlas.faces_uv],
                               atol=1e-6)
    assert len(mv) == len(s.atlas.uv)  # one glTF vertex per atlas row: the seams' copies
