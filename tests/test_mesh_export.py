"""Meshes for viewers: PLY vertex colours round-trip exactly at 8 bits; the OBJ/MTL/PNG triple is
consistent (femtools reads the OBJ, the MTL names the PNG, the PNG decodes to the texture) and,
when trimesh is installed, trimesh shows the colours and the texture the right way up."""

import importlib.util

import numpy as np
import pytest

from femtools.errors import InputError, MeshFormatError, MeshValidationError
from femtools.mesh import read_obj, read_ply
from femtools.mesh.export import textured_obj_files, write_colored_ply, write_textured_obj
from femtools.mesh.ply import read_ply_colors, write_ply

HAVE_TRIMESH = importlib.util.find_spec("trimesh") is not None


def _grid(nx=4, ny=3):
    """A flat ``(ny+1) x (nx+1)`` grid in [0, 1]^2 (z = 0) with per-vertex UVs = (x, y)."""
    xs, ys = np.meshgrid(np.linspace(0, 1, nx + 1), np.linspace(0, 1, ny + 1))
    V = np.stack([xs.ravel() * 80.0, ys.ravel() * 60.0, np.zeros(xs.size)], axis=1)
    idx = np.arange(V.shape[0]).reshape(ny + 1, nx + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([d, c, b], -1).reshape(-1, 3)])
    return V, F.astype(np.int64), np.stack([xs.ravel(), ys.ravel()], axis=1)


def _colors(n, seed=0):
    # multiples of 1/255: the 8-bit file holds them exactly
    return np.random.default_rng(seed).integers(0, 256, size=(n, 3)) / 255.0


@pytest.mark.parametrize("binary", [True, False])
def test_ply_colours_round_trip(tmp_path, binary):
    V, F, _ = _grid()
    C = _colors(len(V))
    p = write_ply(tmp_path / "c.ply", V, F, binary=binary, colors=C)
    header = p.read_bytes().split(b"end_header")[0].decode()
    assert "property uchar red\nproperty uchar green\nproperty uchar blue" in header
    assert ("binary_little_endian" in header) == binary
    mesh, back = read_ply_colors(p)
    np.testing.assert_array_equal(back, C)
    np.testing.assert_array_equal(mesh.V, V)
    np.testing.assert_array_equal(mesh.F, F)
    np.testing.assert_array_equal(read_ply(p).V, V)  # the plain reader skips the colours


def test_colored_ply_rounds_to_8_bits_and_plain_ply_has_none(tmp_path):
    V, F, _ = _grid()
    C = np.random.default_rng(1).random((len(V), 3))
    write_colored_ply(tmp_path / "c.ply", V, F, C)
    assert b"binary_little_endian" in (tmp_path / "c.ply").read_bytes()[:80]
    _, back = read_ply_colors(tmp_path / "c.ply")
    assert np.abs(back - C).max() <= 0.5 / 255 + 1e-12
    np.testing.assert_array_equal(back * 255, np.round(C * 255))
    write_ply(tmp_path / "plain.ply", V, F)
    assert read_ply_colors(tmp_path / "plain.ply")[1] is None


def test_ply_colour_readers_other_types(tmp_path):
    V = np.eye(3)
    body = "".join(f"{x} {y} {z} {r} {g} {b}\n" for (x, y, z), (r, g, b) in zip(V, [(0, 65535, 0)] * 3))
    head = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            "property ushort red\nproperty ushort green\nproperty ushort blue\nelement face 1\n"
            "property list uchar int vertex_indices\nend_header\n")
    (tmp_path / "u16.ply").write_text(head + body + "3 0 1 2\n")
    np.testing.assert_array_equal(read_ply_colors(tmp_path / "u16.ply")[1], [[0, 1, 0]] * 3)
    (tmp_path / "f.ply").write_text(head.replace("ushort", "float") + body.replace("65535", "0.25") + "3 0 1 2\n")
    np.testing.assert_array_equal(read_ply_colors(tmp_path / "f.ply")[1], [[0, 0.25, 0]] * 3)
    (tmp_path / "f2.ply").write_text(head.replace("ushort", "float") + body + "3 0 1 2\n")
    with pytest.raises(MeshFormatError, match=r"f2.ply: float vertex colours must be finite and in \[0, 1\]"):
        read_ply_colors(tmp_path / "f2.ply")
    two = head.replace("property ushort blue\n", "")
    (tmp_path / "rg.ply").write_text(two + "".join(f"{x} {y} {z} 1 2\n" for x, y, z in V) + "3 0 1 2\n")
    with pytest.raises(MeshFormatError, match="rg.ply: vertex colours need red, green and blue"):
        read_ply_colors(tmp_path / "rg.ply")


def test_bad_colours_write_nothing(tmp_path):
    V, F, _ = _grid()
    C = _colors(len(V))
    bad = {"shape": C[:-1], "nan": np.where(np.arange(len(V))[:, None] == 2, np.nan, C), "range": C * 1.5}
    for what, colors in bad.items():
        with pytest.raises(MeshValidationError, match="x.ply: vertex colours"):
            write_colored_ply(tmp_path / "x.ply", V, F, colors)
        assert not (tmp_path / "x.ply").exists(), what


def _texture(h=16, w=24, seed=2):
    return np.random.default_rng(seed).integers(0, 256, size=(h, w, 3)) / 255.0


def test_textured_obj_triple_is_consistent(tmp_path):
    from PIL import Image

    V, F, uv = _grid()
    tex = _texture()
    files = write_textured_obj(tmp_path / "face.obj", V, F, uv, F, tex)
    assert files == textured_obj_files(tmp_path / "face.obj")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face.mtl", "face.obj", "face.png"]
    text = files["obj"].read_text()
    assert text.startswith("mtllib face.mtl\nusemtl face\n")
    back = read_obj(files["obj"])
    np.testing.assert_allclose(back.V, V, atol=1e-6)
    np.testing.assert_array_equal(back.faces, F)
    np.testing.assert_allclose(back.uv, uv, atol=1e-9)
    np.testing.assert_array_equal(back.faces_uv, F)
    mtl = files["mtl"].read_text().splitlines()
    assert "newmtl face" in mtl and "Kd 1 1 1" in mtl
    maps = [ln.split()[1] for ln in mtl if ln.startswith("map_Kd")]
    assert maps == ["face.png"] and (tmp_path / maps[0]).is_file()
    with Image.open(tmp_path / maps[0]) as im:
        assert im.format == "PNG" and im.mode == "RGB"
        np.testing.assert_array_equal(np.asarray(im), np.round(tex * 255).astype(np.uint8))
    # a PNG file as the texture is copied byte for byte; a material name of one's own
    f2 = write_textured_obj(tmp_path / "sub" / "copy.obj", V, F, uv, F, files["png"], name="skin")
    assert f2["png"].read_bytes() == files["png"].read_bytes()
    assert f2["obj"].read_text().startswith("mtllib copy.mtl\nusemtl skin\n")
    assert "newmtl skin" in f2["mtl"].read_text()


def test_textured_obj_bad_input_writes_nothing(tmp_path):
    V, F, uv = _grid()
    tex = _texture()
    (tmp_path / "notpng.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    cases = [
        ((tmp_path / "o" / "a.ply", V, F, uv, F, tex), {}, r"a.ply: a textured mesh is written as .obj"),
        ((tmp_path / "o" / "a b.obj", V, F, uv, F, tex), {}, r"file name 'a b' must be letters"),
        ((tmp_path / "o" / "a.obj", V, F, uv, F, tex), {"name": "my skin"}, r"material name 'my skin'"),
        ((tmp_path / "o" / "a.obj", V, F, None, None, tex), {}, r"a.obj: a textured OBJ needs uv and faces_uv"),
        ((tmp_path / "o" / "a.obj", V, F, uv, F, tex[..., :2]), {}, r"a.png: texture must be an \(h, w, 3\)"),
        ((tmp_path / "o" / "a.obj", V, F, uv, F, tex * 2), {}, r"a.png: texture must be finite RGB in \[0, 1\]"),
        ((tmp_path / "o" / "a.obj", V, F, uv, F, tmp_path / "none.png"), {}, r"none.png: texture image not found"),
        ((tmp_path / "o" / "a.obj", V, F, uv, F, tmp_path / "notpng.png"), {}, r"notpng.png: not a readable PNG"),
    ]
    for args, kwargs, message in cases:
        with pytest.raises(InputError, match=message):
            write_textured_obj(*args, **kwargs)
    with pytest.raises(MeshValidationError, match="a.obj"):
        write_textured_obj(tmp_path / "o" / "a.obj", V, F + len(V), uv, F, tex)  # faces out of range
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").iterdir())


@pytest.mark.skipif(not HAVE_TRIMESH, reason="trimesh is not installed (pip install trimesh; in the bench extra)")
def test_trimesh_shows_texture_and_vertex_colours(tmp_path):
    import trimesh

    V, F, uv = _grid()
    tex = np.zeros((8, 8, 3))
    tex[:4] = [1.0, 0.0, 0.0]  # top half (row 0 = v 1) red, bottom half blue
    tex[4:] = [0.0, 0.0, 1.0]
    write_textured_obj(tmp_path / "t.obj", V, F, uv, F, tex)
    m = trimesh.load(tmp_path / "t.obj", process=False, maintain_order=True)
    assert isinstance(m.visual, trimesh.visual.TextureVisuals)
    np.testing.assert_allclose(m.vertices, V, atol=1e-6)
    np.testing.assert_allclose(m.visual.uv, uv, atol=1e-9)
    np.testing.assert_array_equal(np.asarray(m.visual.material.image.convert("RGB")),
                                  np.round(tex * 255).astype(np.uint8))
    rgb = np.asarray(m.visual.to_color().vertex_colors)[:, :3].astype(int)
    top, bottom = uv[:, 1] > 0.6, uv[:, 1] < 0.4
    assert (rgb[top] == [255, 0, 0]).all() and (rgb[bottom] == [0, 0, 255]).all()
    C = _colors(len(V), seed=5)
    write_colored_ply(tmp_path / "c.ply", V, F, C)
    p = trimesh.load(tmp_path / "c.ply", process=False)
    np.testing.assert_array_equal(np.asarray(p.visual.vertex_colors)[:, :3], np.round(C * 255).astype(np.uint8))
    np.testing.assert_array_equal(p.faces, F)


# -- femtools export-mesh: the meshes to mark landmarks on ------------------------------------

@pytest.fixture
def sources(tmp_path, donor, grid, fw_tensor):
    """A donor .mat, a FaceWarehouse root and a model bundle, all tiny, under ``tmp_path``."""
    from femtools.datasets.bfm2009 import write_bfm2009
    from femtools.datasets.facewarehouse import write_facewarehouse
    from femtools.mesh import triangulate
    from femtools.model import build_bilinear, save_bundle

    V, Q, uv, Quv = grid
    write_bfm2009(tmp_path / "donor.mat", donor)
    write_facewarehouse(tmp_path / "fw", fw_tensor, Q, uv, Quv)
    model = build_bilinear(fw_tensor, faces=triangulate(Q)[0], template_faces=Q, uv=uv, faces_uv=Quv)
    save_bundle(tmp_path / "bundle", model)
    return tmp_path, model


def test_export_donor_mean_with_albedo(sources):
    from femtools.datasets.bfm import read_donor
    from femtools.datasets.export import export_mesh

    root, _ = sources
    d = read_donor(root / "donor.mat")
    r = export_mesh(root / "donor.mat", root / "donor.ply")
    assert (r.kind, r.n_vertices, r.n_faces, r.colors, r.uv) == ("donor", d.n_vertices, len(d.F), True, False)
    mesh, colors = read_ply_colors(root / "donor.ply")
    np.testing.assert_array_equal(mesh.V, d.shape_mean)  # doubles: the exact donor vertices, donor order
    np.testing.assert_array_equal(mesh.F, d.F)
    np.testing.assert_array_equal(colors, np.round(np.clip(d.tex_mean, 0, 1) * 255) / 255)
    r = export_mesh(root / "donor.mat", root / "donor.obj")
    assert not r.colors and any("not written to an OBJ" in n for n in r.notes)
    np.testing.assert_allclose(read_obj(root / "donor.obj").V, d.shape_mean, rtol=1e-8)


def test_export_facewarehouse_template_and_model_mean(sources, grid, fw_tensor):
    from femtools.datasets.export import export_mesh, read_source_mesh

    root, model = sources
    V, Q, uv, Quv = grid
    r = export_mesh(root / "fw", root / "fw.obj")
    assert (r.kind, r.n_vertices, r.n_faces, r.uv) == ("facewarehouse", len(V), len(Q), True)
    assert "Tester_1 neutral" in r.description
    back = read_obj(root / "fw.obj")
    np.testing.assert_allclose(back.V, fw_tensor[0, 0], atol=1e-5)  # the first tester's neutral, mm
    np.testing.assert_array_equal(back.faces, Q)  # quads kept
    np.testing.assert_allclose(back.uv, uv, atol=1e-8)
    r = export_mesh(root / "fw", root / "fw.ply")
    assert r.n_faces == len(Q) and not r.colors and any("texture coordinates" in n for n in r.notes)
    np.testing.assert_allclose(read_ply(root / "fw.ply").V, fw_tensor[0, 0], atol=1e-6)
    r = export_mesh(root / "bundle", root / "mean.obj")
    assert r.kind == "model" and r.uv
    mean = model.synthesize(model.mu_alpha, model.mu_beta)
    np.testing.assert_allclose(read_obj(root / "mean.obj").V, mean, atol=1e-5)
    np.testing.assert_array_equal(read_obj(root / "mean.obj").faces, Q)
    # the importer's view of a written mesh: the same vertices
    np.testing.assert_array_equal(read_source_mesh(root / "fw.ply", mesh_files=True).V, read_ply(root / "fw.ply").V)


def test_export_bad_input_names_the_file(sources):
    from femtools.datasets.export import export_mesh, read_source_mesh

    root, _ = sources
    (root / "notes.txt").write_text("x")
    (root / "empty").mkdir()
    cases = [
        ((root / "donor.mat", root / "d.stl"), r"d.stl: output must be a .ply or .obj file, got '.stl'"),
        ((root / "donor.mat", root / "empty"), r"empty: output must be a .ply or .obj"),
        ((root / "notes.txt", root / "d.ply"), r"notes.txt: unknown kind of file '.txt': expected a donor"),
        ((root / "empty", root / "d.ply"), r"empty: folder is neither a model bundle"),
        ((root / "nowhere", root / "d.ply"), r"nowhere: not found: expected a donor"),
        ((root / "fw.ply", root / "d.ply"), r"fw.ply: not found"),
    ]
    for args, message in cases:
        with pytest.raises(InputError, match=message):
            export_mesh(*args)
    assert not (root / "d.ply").exists() and not (root / "d.stl").exists()
    write_ply(root / "m.ply", np.eye(3), [[0, 1, 2]])
    with pytest.raises(InputError, match=r"unknown kind of file '.ply'"):  # a mesh is not a source to export
        read_source_mesh(root / "m.ply")
    assert read_source_mesh(root / "m.ply", mesh_files=True).kind == "mesh"  # but one to snap picks to
