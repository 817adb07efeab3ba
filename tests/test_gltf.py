"""Binary glTF 2.0 rigs (femtools.mesh.gltf; fit.glb, track.glb, femtools export-rig).

Every file is read back with pygltflib's loader and decoded here from the raw accessors (nothing
of the writer is reused), and the vertices at given morph weights are compared with
``BilinearModel.synthesize`` to 1e-4 mm. Where node and the Khronos validator are installed
(``scripts/setup.sh`` puts it in tools/gltf-validator), each file must validate with zero errors.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from femtools.mesh.gltf import Animation, Pose, model_rig, split_uv_seams, write_glb
from femtools.model.bilinear import BilinearModel
from femtools_cli.main import main

ROOT = Path(__file__).resolve().parents[1]
VALIDATOR = ROOT / "tools" / "gltf-validator"
D = np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes to glTF's (and the model's)
TOL_MM = 1e-4


# -- an independent reader ---------------------------------------------------------------------
_DTYPES = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}
_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


class Glb:
    """A .glb read by pygltflib, accessors decoded with numpy."""

    def __init__(self, path):
        from pygltflib import GLTF2

        self.g = GLTF2().load(str(path))
        self.blob = self.g.binary_blob()

    def acc(self, i) -> np.ndarray:
        a = self.g.accessors[i]
        v = self.g.bufferViews[a.bufferView]
        k = _SIZES[a.type]
        dt = np.dtype(_DTYPES[a.componentType])
        assert v.byteStride in (None, 0, k * dt.itemsize)
        start = (v.byteOffset or 0) + (a.byteOffset or 0)
        out = np.frombuffer(self.blob, dtype=dt, count=a.count * k, offset=start)
        return out.reshape(a.count, k) if k > 1 else out

    @property
    def prim(self):
        return self.g.meshes[0].primitives[0]

    def attr(self, name) -> np.ndarray:
        return self.acc(getattr(self.prim.attributes, name))

    def vertices_mm(self, weights=None) -> np.ndarray:
        """Mesh-local vertices (mm) at ``weights`` (default: the mesh's own)."""
        w = self.g.meshes[0].weights if weights is None else weights
        V = self.attr("POSITION").astype(np.float64)
        for wj, t in zip(w, self.prim.targets or []):
            V = V + wj * self.acc(t["POSITION"]).astype(np.float64)
        return V * 1000.0

    def node_transform(self, node=0):
        n = self.g.nodes[node]
        from scipy.spatial.transform import Rotation

        R = Rotation.from_quat(n.rotation).as_matrix() if n.rotation else np.eye(3)
        return R, np.asarray(n.translation or [0, 0, 0], dtype=np.float64)

    def model_vertex(self) -> np.ndarray:
        return np.rint(self.attr("_MODEL_VERTEX")).astype(np.int64)

    def faces(self) -> np.ndarray:
        return self.acc(self.prim.indices).astype(np.int64).reshape(-1, 3)

    @property
    def femtools(self) -> dict:
        return self.g.asset.extras["femtools"]


def validate(*paths) -> list[dict]:
    """The Khronos validator's reports, or a skip with the reason."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the Khronos glTF validator cannot run")
    if not (VALIDATOR / "node_modules" / "gltf-validator").is_dir():
        pytest.skip("gltf-validator is not installed (scripts/setup.sh, or npm install in tools/gltf-validator)")
    r = subprocess.run([node, str(VALIDATOR / "validate.js"), *map(str, paths)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    reports = json.loads(r.stdout)
    for p, rep in zip(paths, reports):
        issues = rep["issues"]
        assert issues["numErrors"] == 0, (p, issues["messages"])
        assert issues["numWarnings"] == 0, (p, issues["messages"])  # none today: a new one is worth a look
    return reports


# -- a small model -------------------------------------------------------------------------------
def _model(n=40, seed=0):
    rng = np.random.default_rng(seed)
    core = (rng.normal(size=(4, 3, 3 * n)) * 60).astype(np.float32)
    U_id, U_exp = rng.normal(size=(5, 4)), rng.normal(size=(6, 3))
    F = np.array([[i, i + 1, i + 2] if i % 2 == 0 else [i + 1, i, i + 2] for i in range(n - 2)])
    return BilinearModel(core=core, U_id=U_id, U_exp=U_exp, sv_id=np.ones(5), sv_exp=np.ones(6),
                         mu_alpha=U_id.mean(0), sigma_alpha=U_id.std(0, ddof=1), mu_beta=U_exp.mean(0),
                         sigma_beta=U_exp.std(0, ddof=1), faces=F)


def _seamed_uv(F, n, rng):
    """UVs indexed per corner with two seams: vertices 5 and 9 carry a second UV in some faces."""
    uv = np.vstack([rng.random((n, 2)), [[0.9, 0.1], [0.2, 0.95]]])
    FT = F.copy()
    FT[4, np.flatnonzero(F[4] == 5)] = n
    FT[8, np.flatnonzero(F[8] == 9)] = n + 1
    return uv, FT


def test_seams_are_split_and_the_map_leads_back():
    m, rng = _model(), np.random.default_rng(1)
    uv, FT = _seamed_uv(m.faces, m.n_vertices, rng)
    s = split_uv_seams(m.faces, uv, FT, m.n_vertices)
    assert s.n_split == 2 and len(s.model_vertex) == m.n_vertices + 2
    assert np.array_equal(s.model_vertex[: m.n_vertices], np.arange(m.n_vertices))
    assert np.array_equal(s.model_vertex[s.faces], m.faces)      # same triangles on the model
    assert np.allclose(s.uv[s.faces], uv[FT])                    # every corner keeps its UV
    assert sorted(s.model_vertex[m.n_vertices:].tolist()) == [5, 9]
    per_vertex = split_uv_seams(m.faces, uv[: m.n_vertices], None, m.n_vertices)
    assert per_vertex.n_split == 0 and np.array_equal(per_vertex.faces, m.faces)


def test_rig_file_reproduces_the_model_at_any_weights(tmp_path):
    m, rng = _model(), np.random.default_rng(2)
    alpha, beta = m.U_id[1], m.U_exp[2]
    rig = model_rig(m, alpha, beta)
    uv, FT = _seamed_uv(m.faces, m.n_vertices, rng)
    texture = rng.random((16, 16, 3))
    from scipy.spatial.transform import Rotation

    R, t = Rotation.from_rotvec([0.1, -0.3, 0.05]).as_matrix(), np.array([12.0, -30.0, 640.0])
    p = write_glb(tmp_path / "r.glb", rig, uv=uv, faces_uv=FT, texture=texture, pose=Pose(R, t)).path
    g = Glb(p)
    mv = g.model_vertex()
    ref = np.asarray(g.femtools["beta_reference"])
    assert np.allclose(ref, m.mu_beta) and np.allclose(g.g.meshes[0].weights, beta - m.mu_beta)
    for w in (None, np.zeros(3), rng.normal(size=3)):  # the fitted beta, the mean expression, any
        want = m.synthesize(alpha, beta if w is None else ref + w)[mv]
        assert np.abs(g.vertices_mm(w) - want).max() < TOL_MM
    # UVs: glTF's v runs down the image
    st = g.attr("TEXCOORD_0")
    assert np.allclose(np.column_stack([st[:, 0], 1 - st[:, 1]])[g.faces()], uv[FT], atol=1e-6)
    assert np.array_equal(mv[g.faces()], m.faces)
    # the node's transform is the pose in glTF camera axes: world = D (R X + t), in metres
    Rn, tn = g.node_transform()
    world = g.vertices_mm() @ Rn.T + tn * 1000
    assert np.abs(world - (m.synthesize(alpha, beta)[mv] @ R.T + t) @ D.T).max() < 1e-3
    assert g.g.images[0].mimeType == "image/png" and g.g.meshes[0].extras["targetNames"] == ["beta_00", "beta_01",
                                                                                             "beta_02"]
    validate(p)


def test_animation_holds_the_weights_and_poses_at_the_times(tmp_path):
    from scipy.spatial.transform import Rotation

    m, rng = _model(), np.random.default_rng(3)
    rig = model_rig(m, m.mu_alpha)
    times = 1.3e9 + np.array([0.0, 0.033, 0.066, 0.2])  # epoch-like stamps: stored from the first
    W = rng.normal(size=(4, 3)) * 0.1
    R = Rotation.from_rotvec(rng.normal(size=(4, 3)) * 0.4).as_matrix()
    t = rng.normal(size=(4, 3)) * 20 + [0, 0, 700]

    class Cam:
        width, height, fy = 640, 480, 525.0

    p = write_glb(tmp_path / "a.glb", rig, animation=Animation(times, W, R, t), camera=Cam()).path
    g = Glb(p)
    a = g.g.animations[0]
    by_path = {c.target.path: a.samplers[c.sampler] for c in a.channels}
    assert set(by_path) == {"weights", "rotation", "translation"}
    T = g.acc(by_path["weights"].input)
    assert np.allclose(T + g.femtools["time_offset_s"], times, atol=1e-6)
    assert np.allclose(g.acc(by_path["weights"].output).reshape(4, 3), W, atol=1e-6)
    q = g.acc(by_path["rotation"].output)
    assert np.allclose(Rotation.from_quat(q).as_matrix(), D @ R, atol=1e-6)
    assert np.all(np.einsum("ij,ij->i", q[1:], q[:-1]) >= 0)
    assert np.allclose(g.acc(by_path["translation"].output) * 1000, t @ D.T, atol=1e-3)
    cam = g.g.cameras[0].perspective
    assert cam.yfov == pytest.approx(2 * np.arctan(240 / 525.0)) and cam.aspectRatio == pytest.approx(4 / 3)
    validate(p)


# -- the commands on a small build -------------------------------------------------------------
def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_export_rig_full_and_a_level(small_build, tmp_path):
    from femtools.pyramid.artifacts import read_pyramid

    out = tmp_path / "rig.glb"
    r = _run("export-rig", small_build, out)
    assert r.exit_code == 0, r.output
    level = min(read_pyramid(small_build / "pyramid").levels)
    r2 = _run("export-rig", small_build, tmp_path / "rig_l.glb", "--level", level)
    assert r2.exit_code == 0, r2.output
    from femtools.model import read_model

    rng = np.random.default_rng(4)
    for path, model in ((out, read_model(small_build / "model")),
                        (tmp_path / "rig_l.glb", read_pyramid(small_build / "pyramid").level(level).model())):
        g = Glb(path)
        mv = g.model_vertex()
        assert np.array_equal(np.unique(mv), np.arange(model.n_vertices))
        K = model.exp_dims
        assert len(g.prim.targets) == K and np.allclose(g.g.meshes[0].weights, 0)
        for w in (np.zeros(K), rng.normal(size=K) * model.sigma_beta, 3 * model.sigma_beta[1] * np.eye(K)[1]):
            want = model.synthesize(model.mu_alpha, model.mu_beta + w)[mv]
            assert np.abs(g.vertices_mm(w) - want).max() < TOL_MM
            # and against the exact contraction: what is left is the file's float32
            exact = np.einsum("a,e,aek->k", model.mu_alpha, model.mu_beta + w, np.asarray(model.core, np.float64))
            assert np.abs(g.vertices_mm(w) - exact.reshape(-1, 3)[mv]).max() < 5e-5
    reports = validate(out, tmp_path / "rig_l.glb")
    assert all(r["info"]["hasMorphTargets"] and r["info"]["hasTextures"] for r in reports)


def _partial_build(src: Path, dst: Path, keep) -> Path:
    dst.mkdir()
    for name in keep:
        (dst / name).symlink_to(src / name, target_is_directory=True)
    return dst


def _one_line_error(r, *needles):
    assert r.exit_code == 2, r.output
    lines = [line for line in r.output.splitlines() if line.startswith("femtools:")]
    assert len(lines) == 1, r.output
    for n in needles:
        assert n in lines[0], lines[0]


def test_export_rig_bad_input(small_build, tmp_path):
    no_uv = _partial_build(small_build, tmp_path / "no_uv", ["model", "pyramid"])
    _one_line_error(_run("export-rig", no_uv, tmp_path / "a.glb"), "uv/model_uv.npy", "femtools uv")
    no_pyr = _partial_build(small_build, tmp_path / "no_pyr", ["model", "uv"])
    _one_line_error(_run("export-rig", no_pyr, tmp_path / "b.glb", "--level", "500"), "pyramid",
                    "femtools decimate")
    _one_line_error(_run("export-rig", small_build, tmp_path / "c.gltf"), "c.gltf", ".glb")
    _one_line_error(_run("export-rig", tmp_path / "nothing", tmp_path / "d.glb"), "nothing", "femtools build")
    _one_line_error(_run("export-rig", small_build, tmp_path / "e.glb", "--level", "123"), "123")
    assert not any(tmp_path.glob("*.glb"))


def test_fit_glb_is_the_fitted_mesh(small_build, small_frames, tmp_path):
    from femtools.fitting.fit_stage import fit_stage
    from femtools.mesh import read_obj
    from femtools.model import read_model

    res = fit_stage(small_build, small_frames / "seq_000", tmp_path / "fit")
    r = res.fit
    g = Glb(res.paths["glb"])
    model = read_model(small_build / "model")
    mv = g.model_vertex()
    assert np.allclose(g.g.meshes[0].weights, r.beta - model.mu_beta)
    rng = np.random.default_rng(5)
    for w in (None, np.zeros(model.exp_dims), rng.normal(size=model.exp_dims) * model.sigma_beta):
        want = model.synthesize(r.alpha, r.beta if w is None else model.mu_beta + w)[mv]
        assert np.abs(g.vertices_mm(w) - want).max() < TOL_MM
    # placed as fit.obj is, in glTF camera axes (fit.obj: OpenCV axes, mm, 6 decimals)
    Rn, tn = g.node_transform()
    obj = read_obj(res.paths["mesh"]).V
    assert np.abs((g.vertices_mm() @ Rn.T + tn * 1000) @ D.T - obj[mv]).max() < 1e-3
    assert g.g.textures and g.g.cameras
    validate(res.paths["glb"])


def test_track_glb_animates_the_track(small_build, small_frames, tmp_path):
    from femtools.tracking.artifacts import read_track
    from femtools.tracking.stage import track_stage

    res = track_stage(small_build, small_frames / "seq_000", tmp_path / "track")
    tr = read_track(res.out_dir)
    g = Glb(res.paths["glb"])
    a = tr.arrays
    from femtools.tracking.tracker import STATUSES

    ok = np.isfinite(a["t"]).all(axis=1) & (a["status"] != STATUSES.index("lost"))  # lost frames left out
    assert g.femtools["frames"] == a["frame"][ok].tolist()
    anim = g.g.animations[0]
    by_path = {c.target.path: anim.samplers[c.sampler] for c in anim.channels}
    times = g.acc(by_path["weights"].input) + g.femtools["time_offset_s"]
    stamps = np.loadtxt(small_frames / "seq_000" / "timestamps.csv", delimiter=",", skiprows=1)
    seconds = dict(zip(stamps[:, 0].astype(int).tolist(), stamps[:, 1]))
    assert np.allclose(times, [seconds[f] for f in a["frame"][ok].tolist()], atol=1e-5)
    K = a["beta"].shape[1]
    Wf = g.acc(by_path["weights"].output).reshape(-1, K)
    ref = np.asarray(g.femtools["beta_reference"])
    assert np.allclose(Wf + ref, a["beta"][ok], atol=1e-5)
    from femtools.model import read_model

    model = read_model(small_build / "model")
    mv = g.model_vertex()
    for k in (0, -1):  # the rig at a frame's weights is the tracked face there
        want = model.synthesize(a["alpha"], a["beta"][ok][k])[mv]
        assert np.abs(g.vertices_mm(Wf[k]) - want).max() < TOL_MM
    from scipy.spatial.transform import Rotation

    q = g.acc(by_path["rotation"].output)
    assert np.allclose(Rotation.from_quat(q).as_matrix(), D @ a["R"][ok], atol=1e-5)
    assert np.allclose(g.acc(by_path["translation"].output) * 1000, a["t"][ok] @ D.T, atol=1e-2)
    validate(res.paths["glb"])


def test_write_glb_refuses_what_it_cannot_store(tmp_path):
    from femtools.errors import InputError

    m = _model()
    rig = model_rig(m, m.mu_alpha)
    with pytest.raises(InputError, match="texture coordinates"):
        write_glb(tmp_path / "a.glb", rig, texture=np.zeros((4, 4, 3)))
    with pytest.raises(InputError, match="strictly increasing"):
        write_glb(tmp_path / "b.glb", rig, animation=Animation(np.array([0.0, 0.0]), np.zeros((2, 3))))
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    with pytest.raises(InputError, match="bad.png"):
        write_glb(tmp_path / "c.glb", rig, uv=np.zeros((m.n_vertices, 2)), texture=bad)
    assert not any(tmp_path.glob("*.glb"))


def test_an_unused_vertex_gets_a_unit_normal(tmp_path):
    m = _model()
    F = m.faces[m.faces.max(axis=1) < m.n_vertices - 1]  # the last vertex in no triangle
    rig = model_rig(m, m.mu_alpha)
    from femtools.mesh.gltf import MorphRig

    rig = MorphRig(base=rig.base, targets=rig.targets, faces=F, weights=rig.weights)
    p = write_glb(tmp_path / "u.glb", rig).path
    N = Glb(p).attr("NORMAL")
    assert np.allclose(np.linalg.norm(N, axis=1), 1, atol=1e-6)
    validate(p)
