"""fit.glb, track.glb and export-rig's file, imported by Blender's own glTF importer.

docs/gltf.md says the files import into Blender; this test holds it to that where Blender is
installed (Debian's ``blender`` package: ``apt-get install blender python3-numpy``; it is not part of
``scripts/setup.sh``, which would add about 300 MB). It runs ``tests/blender_import.py`` inside
``blender -b`` and compares what Blender made with the file read by the independent reader of
tests/test_gltf.py: every vertex in place, one shape key per morph target with the file's weights
as values, the texture, and the track's animation on the shape keys and the object.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from test_gltf import Glb

HERE = Path(__file__).resolve().parent
BLENDER = shutil.which("blender")
pytestmark = pytest.mark.skipif(BLENDER is None, reason="Blender is not installed (apt-get install blender python3-numpy)")
#: glTF's y-up axes to Blender's z-up ones, as Blender's importer turns them: (x, y, z) -> (x, -z, y).
GLTF_TO_BLENDER = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])


def _import(glb: Path, tmp_path: Path) -> dict:
    out = tmp_path / (glb.stem + "_blender.json")
    r = subprocess.run([BLENDER, "-b", "--factory-startup", "--python-exit-code", "1", "--python",
                        str(HERE / "blender_import.py"), "--", str(glb), str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and out.is_file(), r.stdout[-2000:] + r.stderr[-2000:]
    return json.loads(out.read_text())


def _check_mesh(glb: Path, got: dict, name: str) -> dict:
    g = Glb(glb)
    ob = got["objects"][name]
    R, t = g.node_transform()
    want_m = (g.vertices_mm() @ R.T + t * 1000.0) / 1000.0 @ GLTF_TO_BLENDER.T
    V = np.asarray(ob["vertices_m"])
    assert V.shape == want_m.shape
    assert np.abs(V - want_m).max() < 1e-6  # metres: the file's float32, nothing else
    assert ob["polygons"] == len(g.faces())
    names = g.g.meshes[0].extras["targetNames"]
    assert [k["name"] for k in ob["shape_keys"]] == names
    w = np.asarray(g.g.meshes[0].weights, dtype=np.float64)
    values = np.array([k["value"] for k in ob["shape_keys"]])
    assert np.allclose(values, w, atol=1e-6)  # not clamped to the slider's 0..1 on import
    assert all(k["min"] <= v <= k["max"] for k, v in zip(ob["shape_keys"], values))
    assert ob["images"] and tuple(ob["images"][0]) == tuple(g.g.images and _png_size(g, 0))
    return ob


def _png_size(g: Glb, i: int) -> tuple[int, int]:
    view = g.g.bufferViews[g.g.images[i].bufferView]
    head = g.blob[view.byteOffset or 0:(view.byteOffset or 0) + 24]
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def test_fit_glb_in_blender(small_build, small_frames, tmp_path):
    from femtools.fitting.fit_stage import fit_stage

    res = fit_stage(small_build, small_frames / "seq_000", tmp_path / "fit")
    got = _import(Path(res.paths["glb"]), tmp_path)
    assert {"CAMERA", "MESH"} <= {o["type"] for o in got["objects"].values()}
    ob = _check_mesh(Path(res.paths["glb"]), got, "face")
    assert not ob["object_animated"] and ob["shape_key_curves"] == 0


def test_track_glb_in_blender(small_build, small_frames, tmp_path):
    from femtools.tracking.stage import track_stage

    res = track_stage(small_build, small_frames / "seq_000", tmp_path / "track")
    glb = Path(res.paths["glb"])
    got = _import(glb, tmp_path)
    ob = _check_mesh(glb, got, "face")
    g = Glb(glb)
    anim = g.g.animations[0]
    by_path = {c.target.path: anim.samplers[c.sampler] for c in anim.channels}
    times = np.asarray(g.acc(by_path["weights"].input), dtype=np.float64)
    assert ob["object_animated"] and ob["shape_key_curves"] == len(g.g.meshes[0].weights)
    assert np.allclose(ob["key_frames"], times * got["fps"], atol=1e-3)  # seconds to Blender's frames


def test_export_rig_in_blender(small_build, tmp_path):
    from femtools.fitting.rig_export import export_rig

    export_rig(small_build, tmp_path / "model.glb")
    got = _import(tmp_path / "model.glb", tmp_path)
    _check_mesh(tmp_path / "model.glb", got, "model")
