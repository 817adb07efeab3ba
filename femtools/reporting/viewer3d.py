"""Interactive 3-D views in femtools reports: a :class:`Scene` of arrays, drawn in the browser.

A scene holds triangle meshes, point clouds, line sets, one pinhole camera and one animation, all
in millimetres in one coordinate frame of the caller's choice (model axes, or OpenCV camera axes
with ``up=(0, -1, 0), front=(0, 0, -1)``). :meth:`femtools.reporting.report.Report.add_viewer`
puts it in a report; the report folder then holds::

    index.html                      <div data-femtools-scene="NAME"> + classic <script> tags
    viewer/three.min.js             three.js r147 and its OrbitControls.js, LICENSE (vendored by
    viewer/OrbitControls.js         scripts/vendor_three.py, sha256-pinned)
    viewer/femtools_viewer.js       the generic viewer (its header documents the JavaScript API)
    viewer/scene_NAME.js            window.FEMTOOLS_SCENES[NAME] = {...} (arrays base64-encoded)
    viewer/<extra scripts>          report-specific UIs (the model explorer) using the viewer

Classic scripts only (no ES modules, no fetch): the page works from ``file://`` with no network.

Contract for checks: once the view has drawn, the container gets ``data-femtools-viewer="ready"``
and ``data-triangles="N"`` (faces of all meshes); ``window.femtoolsViewers[NAME]`` then offers
``positions(mesh)`` (flat, mm), ``setPositions``, ``setColors``, ``setLayer``, ``setVisible``,
``setTime``, ``play``/``pause``, ``viewFromCamera(bool)``, ``render()`` and ``arrays[key]``.

Python API (all of it)::

    scene = Scene(up=(0, 1, 0), front=(0, 0, 1), background="#ffffff", height_px=520)
    scene.add_mesh(name, vertices (n,3) mm, faces (m,3), colors=None (n,3), uv=None (n,2),
                   texture=None (h,w,3) uint8 | PNG/JPEG bytes, layers=None {name: (n,3)},
                   lit=True, color=None, precision="float32")
    scene.add_points(name, points (k,3) mm, colors=None (k,3), color=..., size_px=2.0, precision=...)
    scene.add_lines(name, points (k,3) mm, segments (s,2) int, color=..., precision=...)
    scene.set_camera(K (3,3) px, width, height, R=None (3,3), t=None (3,) mm, image=None, frustum_mm=100)
    scene.set_animation(mesh, times (T,) s, targets (k,n,3) mm, weights (T,k), mean=None (n,3),
                        R=None (T,3,3), t=None (T,3) mm, precision="float32")
    scene.add_array(key, array, dtype="float32")     # extra data for report scripts
    scene.summary() -> dict;  scene.to_js(name) -> str;  split_uv_seams(V, F, UV, F_uv)

Colours are ``uint8`` 0..255 or floats in [0, 1] (stored as uint8). Float arrays are stored as
float32 (below 1e-4 mm at 1 m); ``precision="float16"`` halves their size at a relative error of
about 5e-4 (0.5 mm at 1 m): for displacement targets near zero and UVs, not for camera-frame positions.
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import InputError

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_DTYPES = {"float32": ("f4", "<f4"), "float16": ("f2", "<f2"), "uint8": ("u1", "u1"), "uint32": ("u4", "<u4")}
_COLOR_RE = re.compile(r"^#[0-9a-fA-F]{6}$")


def encode_array(array: np.ndarray, dtype: str = "float32") -> dict:
    """``{"dtype", "shape", "b64"}``: the little-endian bytes of ``array`` as ``dtype``, base64.

    Parameters
    ----------
    array : ndarray
        Any shape.
    dtype : {"float32", "float16", "uint8", "uint32"}
        Stored type; the viewer decodes float16 to Float32Array.
    """
    if dtype not in _DTYPES:
        raise InputError("array", f"dtype must be one of {sorted(_DTYPES)}, got {dtype!r}")
    code, np_dtype = _DTYPES[dtype]
    a = np.ascontiguousarray(np.asarray(array).astype(np_dtype, copy=False))
    return {"dtype": code, "shape": list(a.shape), "b64": base64.b64encode(a.tobytes()).decode("ascii")}


def _check_name(name: str, what: str) -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise InputError(repr(name), f"invalid {what} name: letters, digits, '_', '-', '.' (at most 64)")
    return name


def _points(a: Any, what: str, cols: int = 3) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != cols:
        raise InputError(what, f"expected an (n, {cols}) array, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(what, "holds NaN or infinite values")
    return a


def _indices(a: Any, what: str, cols: int, n: int) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 2 or a.shape[1] != cols or (a.size and not np.issubdtype(a.dtype, np.integer)):
        raise InputError(what, f"expected an (m, {cols}) integer array, got {a.dtype} of shape {a.shape}")
    if a.size and (a.min() < 0 or a.max() >= n):
        raise InputError(what, f"indices must be in 0..{n - 1}")
    return a.astype(np.int64)


def _colors(a: Any, what: str, n: int) -> np.ndarray:
    a = np.asarray(a)
    if a.shape != (n, 3):
        raise InputError(what, f"expected ({n}, 3) colours, got shape {a.shape}")
    if a.dtype == np.uint8:
        return a
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)) or a.min() < 0 or a.max() > 1:
        raise InputError(what, "float colours must be finite and in [0, 1] (or pass uint8 0..255)")
    return np.round(a * 255.0).astype(np.uint8)


def _hex(color: str, what: str) -> str:
    if not isinstance(color, str) or not _COLOR_RE.match(color):
        raise InputError(what, f"colour must be '#rrggbb', got {color!r}")
    return color


def image_data_uri(image: Any, what: str, fmt: str = "png") -> str:
    """A ``data:`` URI of an image: ``(h, w, 3)`` uint8 array (encoded as ``fmt``) or PNG/JPEG bytes.

    Data URIs rather than files: WebGL refuses images from ``file://`` paths (cross-origin to the
    page), never inline ones.
    """
    if isinstance(image, (bytes, bytearray)):
        data = bytes(image)
        if data.startswith(b"\x89PNG\r\n\x1a\n"):
            return "data:image/png;base64," + base64.b64encode(data).decode("ascii")
        if data.startswith(b"\xff\xd8"):
            return "data:image/jpeg;base64," + base64.b64encode(data).decode("ascii")
        raise InputError(what, "image bytes are neither PNG nor JPEG")
    from PIL import Image

    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8 or a.shape[0] < 1 or a.shape[1] < 1:
        raise InputError(what, f"expected an (h, w, 3) uint8 image, got {a.dtype} of shape {a.shape}")
    buf = io.BytesIO()
    if fmt == "jpeg":
        Image.fromarray(a).save(buf, format="JPEG", quality=90)
    else:
        Image.fromarray(a).save(buf, format="PNG", optimize=False, compress_level=6)
    return f"data:image/{fmt};base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def split_uv_seams(V: np.ndarray, F: np.ndarray, UV: np.ndarray, F_uv: np.ndarray):
    """One vertex per distinct (position, uv) pair, as WebGL needs per-vertex UVs.

    The split of the glTF writer (:func:`femtools.mesh.gltf.split_uv_seams`): vertex ``i < n``
    stays vertex ``i``, each further UV of a vertex's corners gets a copy after them.

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64, position indices of each face corner.
    UV : (p, 2) float64, texture coordinates (v up, OBJ convention).
    F_uv : (m, 3) int64, uv indices of each face corner.

    Returns
    -------
    V2 : (n2, 3) float64, mm
    F2 : (m, 3) int64
    uv2 : (n2, 2) float64
    source : (n2,) int64, the row of ``V`` each new vertex copies (``V2 == V[source]``).
    """
    from ..mesh.gltf import split_uv_seams as split  # the glTF writer's split: one rule for both

    s = split(F, UV, F_uv, len(V))
    return np.asarray(V, dtype=np.float64)[s.model_vertex], s.faces, s.uv, s.model_vertex


class Scene:
    """What one report viewer shows, as arrays (see the module docstring for the whole API).

    Parameters
    ----------
    up : (3,) float
        The scene direction drawn upwards in the orbit view (model axes: +y; camera axes: -y).
    front : (3,) float
        Direction from the scene's centre to the first orbit viewpoint (model: +z; camera: -z).
    background : str
        ``#rrggbb`` of the canvas.
    height_px : int
        Canvas height in CSS pixels in the orbit view (the width follows the page).
    """

    def __init__(self, *, up: Sequence[float] = (0.0, 1.0, 0.0), front: Sequence[float] = (0.0, 0.0, 1.0),
                 background: str = "#ffffff", height_px: int = 520):
        self._spec: dict[str, Any] = {
            "up": [float(x) for x in _points([up], "up")[0]],
            "front": [float(x) for x in _points([front], "front")[0]],
            "background": _hex(background, "background"), "height_px": int(height_px),
            "meshes": [], "points": [], "lines": [], "camera": None, "animation": None, "arrays": {},
        }
        self._names: set[str] = set()
        self._summary: dict[str, Any] = {"meshes": {}, "points": {}, "lines": {}}

    def _new(self, name: str, what: str) -> str:
        _check_name(name, what)
        if name in self._names or name == "camera":
            raise InputError(repr(name), f"{what} name already used in this scene ('camera' is the frustum's)")
        return name

    def add_mesh(self, name: str, vertices: np.ndarray, faces: np.ndarray, *, colors: np.ndarray | None = None,
                 uv: np.ndarray | None = None, texture: Any = None, layers: Mapping[str, np.ndarray] | None = None,
                 lit: bool = True, color: str | None = None, precision: str = "float32") -> None:
        """Add a triangle mesh.

        Parameters
        ----------
        name : str
            Unique in the scene (the JavaScript ``positions(name)`` key).
        vertices : (n, 3) float, mm
        faces : (m, 3) int, vertex indices.
        colors : (n, 3) uint8 or float in [0, 1], optional
            Per-vertex colours (otherwise ``color``, or the texture).
        uv : (n, 2) float, optional
            Per-vertex texture coordinates, v up (split seams first: :func:`split_uv_seams`).
        texture : (h, w, 3) uint8 or PNG/JPEG bytes, optional
            Needs ``uv``; shown unless a layer is chosen.
        layers : dict of str to (n, 3) colours, optional
            Named vertex-colour layers the page can switch to (segments, heat maps).
        lit : bool
            Shade with a headlight (True) or show colours as they are (False).
        color : str, optional
            ``#rrggbb`` of an uncoloured mesh.
        precision : {"float32", "float16"}
            Stored type of the positions and UVs.
        """
        self._new(name, "mesh")
        V = _points(vertices, f"{name}.vertices")
        F = _indices(faces, f"{name}.faces", 3, V.shape[0])
        spec: dict[str, Any] = {"name": name, "vertices": encode_array(V, precision),
                                "faces": encode_array(F, "uint32"), "lit": bool(lit),
                                "color": _hex(color, f"{name}.color") if color else None, "layers": {}}
        if colors is not None:
            spec["colors"] = encode_array(_colors(colors, f"{name}.colors", V.shape[0]), "uint8")
        if uv is not None:
            U = _points(uv, f"{name}.uv", cols=2)
            if U.shape[0] != V.shape[0]:
                raise InputError(f"{name}.uv", f"{U.shape[0]} uv rows for {V.shape[0]} vertices (per-vertex uv)")
            spec["uv"] = encode_array(U, precision)
        if texture is not None:
            if uv is None:
                raise InputError(f"{name}.texture", "a texture needs per-vertex uv")
            spec["texture"] = image_data_uri(texture, f"{name}.texture")
        for key, c in (layers or {}).items():
            spec["layers"][_check_name(key, "layer")] = encode_array(_colors(c, f"{name}.layers.{key}", V.shape[0]), "uint8")
        self._names.add(name)
        self._spec["meshes"].append(spec)
        self._summary["meshes"][name] = {"vertices": int(V.shape[0]), "faces": int(F.shape[0]),
                                         "colors": colors is not None, "textured": texture is not None,
                                         "layers": sorted(spec["layers"])}

    def add_points(self, name: str, points: np.ndarray, *, colors: np.ndarray | None = None,
                   color: str = "#2a5db0", size_px: float = 2.0, precision: str = "float32") -> None:
        """Add a point cloud: ``points (k, 3) mm``, ``colors (k, 3)`` optional, drawn ``size_px`` wide."""
        self._new(name, "point cloud")
        P = _points(points, f"{name}.points")
        spec = {"name": name, "points": encode_array(P, precision), "color": _hex(color, f"{name}.color"),
                "size_px": float(size_px)}
        if colors is not None:
            spec["colors"] = encode_array(_colors(colors, f"{name}.colors", P.shape[0]), "uint8")
        self._names.add(name)
        self._spec["points"].append(spec)
        self._summary["points"][name] = {"points": int(P.shape[0])}

    def add_lines(self, name: str, points: np.ndarray, segments: np.ndarray, *, color: str = "#c0392b",
                  precision: str = "float32") -> None:
        """Add a line set: ``points (k, 3) mm`` joined by ``segments (s, 2)`` index pairs.

        A polyline ``p0, p1, ..., pk`` is ``segments = [[0, 1], [1, 2], ...]``; landmarks as small
        crosses are three segments each.
        """
        self._new(name, "line set")
        P = _points(points, f"{name}.points")
        S = _indices(segments, f"{name}.segments", 2, P.shape[0])
        self._names.add(name)
        self._spec["lines"].append({"name": name, "points": encode_array(P, precision),
                                    "segments": encode_array(S, "uint32"), "color": _hex(color, f"{name}.color")})
        self._summary["lines"][name] = {"points": int(P.shape[0]), "segments": int(S.shape[0])}

    def set_camera(self, K: np.ndarray, width: int, height: int, R: np.ndarray | None = None,
                   t: np.ndarray | None = None, *, image: Any = None, frustum_mm: float = 100.0) -> None:
        """Set the scene's pinhole camera (OpenCV axes: +x right, +y down, +z forward).

        Parameters
        ----------
        K : (3, 3) float, pixels
            Intrinsics; pixel (0, 0)'s centre at (0, 0) as in :class:`femtools.geometry.camera.Camera`.
        width, height : int
            Image size in pixels.
        R : (3, 3) float, optional
            Scene-to-camera rotation (``x_cam = R x + t``); identity when the scene is in camera axes.
        t : (3,) float, mm, optional
        image : (height, width, 3) uint8 or PNG/JPEG bytes, optional
            The photo shown behind the mesh in "view from camera" (JPEG-encoded when an array).
        frustum_mm : float
            Depth at which the drawn frustum ends.
        """
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise InputError("camera.K", f"expected a finite (3, 3) intrinsic matrix with fx, fy > 0, got {K.shape}")
        R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
        t = np.zeros(3) if t is None else np.asarray(t, dtype=np.float64).reshape(-1)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise InputError("camera.R", "expected a (3, 3) rotation matrix")
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise InputError("camera.t", "expected a finite (3,) translation in mm")
        if int(width) <= 0 or int(height) <= 0:
            raise InputError("camera", f"image size must be positive, got {width} x {height}")
        if image is not None and not isinstance(image, (bytes, bytearray)) and np.asarray(image).shape[:2] != (height, width):
            raise InputError("camera.image", f"shape {np.asarray(image).shape} is not ({height}, {width}, 3)")
        self._spec["camera"] = {"K": K.ravel().tolist(), "width": int(width), "height": int(height),
                                "R": R.ravel().tolist(), "t": t.tolist(), "frustum_mm": float(frustum_mm),
                                "image": None if image is None else image_data_uri(image, "camera.image", "jpeg")}
        self._summary["camera"] = {"width": int(width), "height": int(height), "image": image is not None}

    def set_animation(self, mesh: str, times: np.ndarray, targets: np.ndarray, weights: np.ndarray, *,
                      mean: np.ndarray | None = None, R: np.ndarray | None = None, t: np.ndarray | None = None,
                      precision: str = "float32") -> None:
        """Animate a mesh: frame ``f`` shows ``mean + sum_j weights[f, j] * targets[j]``, posed ``R[f] x + t[f]``.

        Parameters
        ----------
        mesh : str
            A mesh already added (``mean`` defaults to its vertices).
        times : (T,) float, seconds, increasing
            Frame ``f`` is shown from ``times[f]`` until ``times[f + 1]``.
        targets : (k, n, 3) float, mm
            Linear basis (e.g. the rig's expression displacements).
        weights : (T, k) float
        mean : (n, 3) float, mm, optional
        R : (T, 3, 3) float, optional
            Per-frame rotation of the mesh into the scene; with ``t (T, 3) mm``.
        precision : {"float32", "float16"}
            Stored type of ``mean`` and ``targets``.
        """
        spec = next((m for m in self._spec["meshes"] if m["name"] == mesh), None)
        if spec is None:
            raise InputError(repr(mesh), "animation of a mesh not in the scene (add_mesh first)")
        n = spec["vertices"]["shape"][0]
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        if times.size < 1 or not np.all(np.isfinite(times)) or np.any(np.diff(times) < 0):
            raise InputError("animation.times", "expected finite, non-decreasing times in seconds")
        T = times.size
        targets = np.asarray(targets, dtype=np.float64)
        if targets.ndim != 3 or targets.shape[1:] != (n, 3):
            raise InputError("animation.targets", f"expected (k, {n}, 3), got {targets.shape}")
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (T, targets.shape[0]) or not np.all(np.isfinite(weights)):
            raise InputError("animation.weights", f"expected finite ({T}, {targets.shape[0]}), got {weights.shape}")
        base = _decode(spec["vertices"]) if mean is None else _points(mean, "animation.mean")
        if base.shape != (n, 3):
            raise InputError("animation.mean", f"expected ({n}, 3), got {base.shape}")
        anim: dict[str, Any] = {"mesh": mesh, "times": times.tolist(), "mean": encode_array(base, precision),
                                "targets": encode_array(targets, precision), "weights": encode_array(weights, "float32")}
        if R is not None or t is not None:
            R = np.broadcast_to(np.eye(3), (T, 3, 3)) if R is None else np.asarray(R, dtype=np.float64)
            t = np.zeros((T, 3)) if t is None else np.asarray(t, dtype=np.float64)
            if R.shape != (T, 3, 3) or t.shape != (T, 3):
                raise InputError("animation.pose", f"expected R ({T}, 3, 3) and t ({T}, 3), got {R.shape}, {t.shape}")
            anim["R"], anim["t"] = R.reshape(-1).tolist(), t.reshape(-1).tolist()
        self._spec["animation"] = anim
        self._summary["animation"] = {"mesh": mesh, "frames": T, "targets": int(targets.shape[0]),
                                      "seconds": float(times[-1] - times[0])}

    def add_array(self, key: str, array: np.ndarray, *, dtype: str = "float32") -> None:
        """Ship an extra array to the page (``viewer.arrays[key] = {data, shape}``) for report scripts."""
        _check_name(key, "array")
        self._spec["arrays"][key] = encode_array(array, dtype)
        self._summary.setdefault("arrays", {})[key] = list(np.shape(array))

    def summary(self) -> dict:
        """What the scene holds (counts, no arrays): the report.json record of a viewer block."""
        return json.loads(json.dumps(self._summary))

    def to_js(self, name: str) -> str:
        """The classic script ``viewer/scene_<name>.js`` defining ``window.FEMTOOLS_SCENES[name]``."""
        spec = dict(self._spec, name=_check_name(name, "viewer"))
        body = json.dumps(spec, separators=(",", ":"))
        return ("window.FEMTOOLS_SCENES = window.FEMTOOLS_SCENES || {};\n"
                f"window.FEMTOOLS_SCENES[{json.dumps(name)}] = {body};\n")


def _decode(desc: dict) -> np.ndarray:
    np_dtype = next(v[1] for v in _DTYPES.values() if v[0] == desc["dtype"])
    return np.frombuffer(base64.b64decode(desc["b64"]), dtype=np_dtype).reshape(desc["shape"]).astype(np.float64)


# ---------------------------------------------------------------------------- the report's side
#: The viewer's own files, in load order, copied from the package into each report's ``viewer/``.
VIEWER_DIR = Path(__file__).resolve().parent / "viewer"
ASSETS = ("vendor/three.min.js", "vendor/OrbitControls.js", "vendor/LICENSE", "femtools_viewer.js")

VIEWER_CSS = (".femtools-viewer{width:100%;border:1px solid #e3e6ea;background:#fff}"
              ".femtools-viewer canvas{display:block}"
              ".femtools-viewer-toolbar{font-size:.85em;padding:4px 6px;display:flex;flex-wrap:wrap;gap:10px;"
              "align-items:center;background:#f0f3f7}")


def check_scripts(scripts: Sequence[Any]) -> tuple[Path, ...]:
    """The report-specific scripts of a viewer, checked: existing ``.js`` files not named like the assets."""
    out = []
    taken = {Path(a).name for a in ASSETS}
    for s in scripts:
        p = Path(s)
        if p.suffix != ".js" or not p.is_file():
            raise InputError(str(p), "a viewer script must be an existing .js file")
        if p.name in taken or p.name.startswith("scene_"):
            raise InputError(str(p), "a viewer script's name clashes with the viewer's own files")
        out.append(p)
    return tuple(out)


def viewer_html(name: str, caption: str | None) -> str:
    """The container of viewer ``name`` (femtools_viewer.js finds it by ``data-femtools-scene``)."""
    e = html.escape
    return (f'<figure class="femtools-viewer-figure" style="display:block">'
            f'<div class="femtools-viewer" id="viewer-{e(name, quote=True)}" data-femtools-scene="{e(name, quote=True)}">'
            "<noscript>The 3-D view needs JavaScript.</noscript></div>"
            + (f"<figcaption>{e(caption)}</figcaption>" if caption else "") + "</figure>")


def scripts_html(names: Sequence[str], scripts: Sequence[Path]) -> str:
    """The classic ``<script>`` tags of a page's viewers: three, the viewer, the scenes, then ``scripts``."""
    e = html.escape
    srcs = [f"viewer/{Path(a).name}" for a in ASSETS if a.endswith(".js")]
    srcs += [f"viewer/scene_{n}.js" for n in names] + [f"viewer/{p.name}" for p in scripts]
    return "".join(f'<script src="{e(s, quote=True)}"></script>' for s in srcs)


def write_viewer_files(directory: Path, scenes: Mapping[str, Scene], scripts: Sequence[Path]) -> None:
    """Write ``directory/viewer/``: the assets, one ``scene_<name>.js`` per scene and ``scripts``."""
    from ..atomic import write_bytes, write_text

    folder = Path(directory) / "viewer"
    folder.mkdir(parents=True, exist_ok=True)
    for a in ASSETS:
        write_bytes(folder / Path(a).name, (VIEWER_DIR / a).read_bytes())
    for name, scene in scenes.items():
        write_text(folder / f"scene_{name}.js", scene.to_js(name))
    for p in scripts:
        write_bytes(folder / p.name, p.read_bytes())
