"""Run inside Blender (``blender -b --factory-startup --python tests/blender_import.py -- IN.glb OUT.json``).

Imports a glTF file with Blender's own importer and writes what a Blender user gets: each mesh
object's evaluated vertices in world coordinates (metres, Blender's z-up axes), its shape keys
(names, values, slider ranges), its material's image and the animation's key frames. The test
(tests/test_blender_import.py) compares them with the file.
"""

import json
import sys

import numpy

if not hasattr(numpy, "bool"):  # Debian's Blender 3.4 importer still says np.bool, which numpy 1.24 removed
    numpy.bool = bool

import bpy  # noqa: E402

src, dst = sys.argv[sys.argv.index("--") + 1:][:2]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=src)
bpy.context.scene.frame_set(0)  # an animation's first key is at frame 0: the file's first sample
depsgraph = bpy.context.evaluated_depsgraph_get()
out = {"objects": {}, "fps": bpy.context.scene.render.fps}
for ob in bpy.data.objects:
    d = {"type": ob.type}
    if ob.type == "MESH":
        mesh = ob.evaluated_get(depsgraph).to_mesh()
        d["vertices_m"] = [list(ob.matrix_world @ v.co) for v in mesh.vertices]
        d["polygons"] = len(mesh.polygons)
        keys = ob.data.shape_keys
        blocks = list(keys.key_blocks)[1:] if keys else []
        d["shape_keys"] = [{"name": k.name, "value": k.value, "min": k.slider_min, "max": k.slider_max}
                           for k in blocks]
        action = keys.animation_data.action if keys and keys.animation_data else None
        d["shape_key_curves"] = len(action.fcurves) if action else 0
        d["key_frames"] = sorted({p.co[0] for c in action.fcurves for p in c.keyframe_points}) if action else []
        d["images"] = [n.image.size[:] for m in ob.data.materials if m and m.use_nodes
                       for n in m.node_tree.nodes if n.type == "TEX_IMAGE" and n.image]
        d["object_animated"] = bool(ob.animation_data and ob.animation_data.action)
    out["objects"][ob.name] = d
with open(dst, "w") as f:
    json.dump(out, f)
