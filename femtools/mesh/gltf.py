"""Binary glTF 2.0 (``.glb``) of a face rig: a textured triangle mesh with linear morph targets.

glTF is what Blender, three.js, Unity and most viewers import. A femtools rig is the bilinear model
contracted with one identity ``alpha``: ``S(beta) = C_r x2 alpha x3 beta`` is *linear* in the
expression ``beta``, so it is exactly a base mesh plus one morph target per expression dimension:

- the base mesh is the face at a reference expression ``beta_ref`` (the model's mean
  expression ``mu_beta``: a base at ``beta = 0`` would be every vertex at the origin, since the
  model has no mean shape);
- target ``j`` is ``S(beta_ref + e_j) - S(beta_ref)``, the ``j``-th column of
  ``BilinearModel.expression_basis(alpha)``;
- morph weight ``j`` is therefore ``beta_j - beta_ref_j``, and the mesh at weights ``w`` is
  ``S(beta_ref + w)`` with no approximation (float32 storage: ~1e-5 mm on a head).

Units and axes: glTF is in **metres**; femtools' millimetres are divided by 1000 on write. Model
axes (+y up, +z towards the viewer) are glTF's own, so model-space vertices are written as they
are. A pose (model to OpenCV colour camera, ``X_cam = R X + t``) becomes the mesh node's
rotation and translation in glTF's camera axes (+y up, looking down -z): ``D R`` and ``D t`` with
``D = diag(1, -1, -1)``; a glTF camera node at the origin then sees the face as the colour camera did.

UVs: glTF's texture origin is the image's top-left corner, femtools' (and OBJ's) the bottom-left,
so ``TEXCOORD_0 = (u, 1 - v)``. glTF has one index per vertex for every attribute, so a model
vertex whose corners carry different UVs (a seam) is split into copies (:func:`split_uv_seams`);
copies come after the model's own vertices, so glTF vertex ``i < n`` is model vertex ``i``, and the
map back (``GlbRig.model_vertex``) is written as the custom attribute ``_MODEL_VERTEX``.

The file's ``asset.extras["femtools"]`` records ``beta_reference``, the target names, the units
and, for an animation, the time offset subtracted from the frames' timestamps.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import write_bytes
from ..conventions import OPENCV_TO_MODEL, face_normals
from ..errors import InputError

__all__ = ["MorphRig", "SeamSplit", "Pose", "Animation", "GlbInfo", "model_rig", "split_uv_seams",
           "write_glb", "MM_TO_M", "MODEL_VERTEX_ATTRIBUTE"]

#: metres per millimetre: glTF's unit is the metre
MM_TO_M = 1e-3
#: the custom vertex attribute holding each glTF vertex's model vertex (glTF: custom names start with "_")
MODEL_VERTEX_ATTRIBUTE = "_MODEL_VERTEX"

# glTF enums (the spec's numbers)
_FLOAT, _UINT, _USHORT = 5126, 5125, 5123
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_LINEAR, _LINEAR_MIPMAP_LINEAR, _CLAMP = 9729, 9987, 33071


@dataclass(frozen=True, eq=False)
class MorphRig:
    """A triangle mesh with linear morph targets: ``V(w) = base + sum_j w_j targets[j]``.

    Attributes
    ----------
    base : (n, 3) float64, mm
        The mesh at zero weights.
    targets : (K, n, 3) float64, mm
        Displacement of each vertex per unit weight.
    faces : (m, 3) int64
        Triangles, counter-clockwise from outside.
    weights : (K,) float64
        The default weights (the file's ``mesh.weights``).
    names : tuple of str
        One name per target (glTF ``extras.targetNames``: Blender's shape key names).
    beta_reference : (K,) float64
        The expression of the base mesh: weight ``w`` is expression ``beta_reference + w``.
    """

    base: np.ndarray
    targets: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    names: tuple = ()
    beta_reference: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        base = np.asarray(self.base, dtype=np.float64)
        T = np.asarray(self.targets, dtype=np.float64)
        if base.ndim != 2 or base.shape[1] != 3 or T.ndim != 3 or T.shape[1:] != base.shape:
            raise InputError("rig", f"base (n, 3) and targets (K, n, 3) expected, got {base.shape} and {T.shape}")
        K = T.shape[0]
        w = np.zeros(K) if np.size(self.weights) == 0 else np.asarray(self.weights, dtype=np.float64).ravel()
        ref = np.zeros(K) if np.size(self.beta_reference) == 0 else np.asarray(self.beta_reference, np.float64).ravel()
        if w.shape != (K,) or ref.shape != (K,):
            raise InputError("rig", f"{K} targets but {w.size} weights and {ref.size} reference values")
        F = np.asarray(self.faces, dtype=np.int64)
        if F.ndim != 2 or F.shape[1] != 3 or (F.size and (F.min() < 0 or F.max() >= len(base))):
            raise InputError("faces", f"expected (m, 3) indices into {len(base)} vertices")
        names = tuple(self.names) or tuple(f"beta_{j:02d}" for j in range(K))
        if len(names) != K:
            raise InputError("rig", f"{K} targets but {len(names)} names")
        for k, v in (("base", base), ("targets", T), ("faces", F), ("weights", w), ("names", names),
                     ("beta_reference", ref)):
            object.__setattr__(self, k, v)

    @property
    def n_targets(self) -> int:
        return int(self.targets.shape[0])

    def vertices(self, weights=None) -> np.ndarray:
        """The mesh ``(n, 3)`` mm at ``weights (K,)`` (default: the rig's own)."""
        w = self.weights if weights is None else np.asarray(weights, dtype=np.float64).reshape(self.n_targets)
        return self.base + np.tensordot(w, self.targets, axes=1)


def model_rig(model, alpha, beta=None, *, beta_reference=None) -> MorphRig:
    """The rig of a bilinear model at identity ``alpha``: exact morph targets (module docstring).

    Parameters
    ----------
    model : BilinearModel
        Any level (its ``core``, contracted in float64).
    alpha : (K_id,) float
    beta : (K_exp,) float or None
        The default expression (a fit's ``beta``); None: the reference (zero weights).
    beta_reference : (K_exp,) float or None
        The base mesh's expression; None: the model's mean ``mu_beta``.

    Returns
    -------
    MorphRig
        Default weights ``beta - beta_reference``.
    """
    ref = np.asarray(model.mu_beta if beta_reference is None else beta_reference, dtype=np.float64)
    a = np.asarray(alpha, dtype=np.float64).reshape(model.id_dims)
    n, K = model.n_vertices, model.exp_dims
    # C_r x2 alpha, one contraction of the whole core in float64 (einsum casts the float32 core in its
    # small iteration buffers: no float64 copy of the core, no per-target pass): synthesize's float32
    # contraction rounds to ~1e-4 mm on a head, which the file would then carry
    core = np.asarray(model.core).reshape(model.id_dims, K, 3 * n)
    targets = np.einsum("i,ijk->jk", a, core, dtype=np.float64, casting="same_kind").reshape(K, n, 3)
    base = np.tensordot(ref, targets, axes=1)
    w = np.zeros_like(ref) if beta is None else np.asarray(beta, dtype=np.float64) - ref
    return MorphRig(base=base, targets=targets, faces=model.faces, weights=w, beta_reference=ref)


@dataclass(frozen=True, eq=False)
class SeamSplit:
    """Vertices split where their corners' UVs differ (glTF: one index per vertex).

    Attributes
    ----------
    model_vertex : (p,) int64
        Model vertex of each output vertex; ``model_vertex[:n] == arange(n)``, copies after
        (in the file: the float32 attribute ``_MODEL_VERTEX``, exact below 2**24 vertices).
    uv : (p, 2) float64
        UV of each output vertex (femtools' convention, v up).
    faces : (m, 3) int64
        The triangles on the output vertices.
    n_model : int
        Model vertex count ``n``.
    """

    model_vertex: np.ndarray
    uv: np.ndarray
    faces: np.ndarray
    n_model: int

    @property
    def n_split(self) -> int:
        """Copies added at seams."""
        return int(len(self.model_vertex) - self.n_model)


def split_uv_seams(faces, uv, faces_uv=None, n_vertices: int | None = None) -> SeamSplit:
    """Split the vertices whose corners carry different UVs.

    Parameters
    ----------
    faces : (m, 3) int
    uv : (n, 2) per-vertex UVs (``faces_uv`` None), or (t, 2) UVs indexed by ``faces_uv``
    faces_uv : (m, 3) int or None
        UV index of each corner (an OBJ's ``vt`` indices).
    n_vertices : int or None
        Model vertex count (default ``faces.max() + 1``, or ``len(uv)`` for per-vertex UVs).

    Returns
    -------
    SeamSplit
        Each model vertex keeps the UV of its first corner (in face order) at its own index;
        every other distinct UV of its corners gets a copy.
    """
    F = np.asarray(faces, dtype=np.int64)
    T = np.asarray(uv, dtype=np.float64)
    if faces_uv is None:
        n = len(T) if n_vertices is None else int(n_vertices)
        if len(T) != n:
            raise InputError("uv", f"{len(T)} per-vertex UVs for {n} vertices")
        return SeamSplit(np.arange(n), T.copy(), F.copy(), n)
    FT = np.asarray(faces_uv, dtype=np.int64)
    if FT.shape != F.shape:
        raise InputError("faces_uv", f"shape {FT.shape} differs from the faces' {F.shape}")
    n = int(F.max()) + 1 if n_vertices is None else int(n_vertices)
    # distinct (vertex, uv index) pairs, in first-corner order
    pairs = np.stack([F.ravel(), FT.ravel()], axis=1)
    uniq, first, inverse = np.unique(pairs, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    uniq, rank = uniq[order], np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    inverse = rank[inverse.ravel()]
    own = np.zeros(len(uniq), bool)
    _, first_of_vertex = np.unique(uniq[:, 0], return_index=True)
    own[first_of_vertex] = True
    index = np.empty(len(uniq), np.int64)
    index[own] = uniq[own, 0]
    index[~own] = n + np.arange(int((~own).sum()))
    out_uv = np.zeros((n + int((~own).sum()), 2))
    out_uv[index] = T[uniq[:, 1]]
    model_vertex = np.concatenate([np.arange(n), uniq[~own, 0]])
    return SeamSplit(model_vertex, out_uv, index[inverse].reshape(F.shape), n)


@dataclass(frozen=True)
class Pose:
    """A rigid pose, model to OpenCV colour camera: ``X_cam = R X + t``; ``R (3, 3)``, ``t (3,)`` mm."""

    R: np.ndarray
    t: np.ndarray


@dataclass(frozen=True, eq=False)
class Animation:
    """Per-frame morph weights and head poses (a glTF animation, linear interpolation).

    Attributes
    ----------
    times : (T,) float64, s
        Strictly increasing; the first is subtracted in the file (recorded as ``time_offset_s``).
    weights : (T, K) float64
        Morph weights (``beta - beta_reference``).
    R : (T, 3, 3) float64 or None
        Model-to-camera rotations (None: weights only).
    t : (T, 3) float64, mm, or None
    name : str
    """

    times: np.ndarray
    weights: np.ndarray
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    name: str = "track"


@dataclass(frozen=True)
class GlbInfo:
    """What :func:`write_glb` wrote: the file, the counts, the map back to model vertices."""

    path: Path
    n_vertices: int
    n_faces: int
    n_targets: int
    n_split: int
    n_frames: int
    model_vertex: np.ndarray
    bytes: int


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals ``(n, 3)``; numpy here, as the mesh layer loads no igl.
    A vertex no face touches gets +z: glTF requires every normal to be of unit length."""
    N = np.zeros_like(V)
    fn = face_normals(V, F)
    for k in range(3):
        np.add.at(N, F[:, k], fn)
    norm = np.linalg.norm(N, axis=1, keepdims=True)
    out = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    return np.divide(N, norm, out=out, where=norm > 0)


def _png_bytes(texture) -> bytes:
    """A PNG's bytes from a file, bytes, or an ``(h, w, 3)`` image in [0, 1] (row 0 = v 1) or uint8."""
    from PIL import Image, UnidentifiedImageError

    if isinstance(texture, (str, os.PathLike)):
        try:
            data = Path(texture).read_bytes()
        except (FileNotFoundError, IsADirectoryError):
            raise InputError(texture, "texture image not found") from None
    elif isinstance(texture, (bytes, bytearray)):
        data = bytes(texture)
    else:
        a = np.asarray(texture)
        if a.ndim != 3 or a.shape[2] != 3:
            raise InputError("texture", f"expected an (h, w, 3) RGB image, got shape {a.shape}")
        u8 = a if a.dtype == np.uint8 else np.round(np.clip(np.nan_to_num(a), 0, 1) * 255).astype(np.uint8)
        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(u8)).save(buf, format="PNG")
        return buf.getvalue()
    try:
        with Image.open(io.BytesIO(data)) as im:
            fmt = im.format
            im.load()
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise InputError(texture if isinstance(texture, (str, os.PathLike)) else "texture",
                         f"not a readable PNG image ({exc})") from None
    if fmt != "PNG":
        raise InputError(texture if isinstance(texture, (str, os.PathLike)) else "texture",
                         f"texture must be a PNG image, got {fmt}")
    return data


class _Builder:
    """One binary buffer of bufferViews and accessors (each view 4-byte aligned, as glTF requires)."""

    def __init__(self, g):
        self.g, self.blob = g, bytearray()

    def view(self, data: bytes, target: int | None = None) -> int:
        from pygltflib import BufferView

        self.blob.extend(b"\0" * (-len(self.blob) % 4))
        self.g.bufferViews.append(BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(data), target=target))
        self.blob.extend(data)
        return len(self.g.bufferViews) - 1

    def accessor(self, a: np.ndarray, kind: str, *, target: int | None = _ARRAY_BUFFER, bounds: bool = False) -> int:
        from pygltflib import Accessor

        a = np.ascontiguousarray(a)
        ctype = {np.dtype(np.float32): _FLOAT, np.dtype(np.uint32): _UINT, np.dtype(np.uint16): _USHORT}[a.dtype]
        count = a.shape[0] if a.ndim > 1 or kind == "SCALAR" else a.size
        flat = a.reshape(count, -1)
        acc = Accessor(bufferView=self.view(a.tobytes(), target), componentType=ctype, count=int(count), type=kind)
        if bounds:
            acc.min = [float(v) if ctype == _FLOAT else int(v) for v in flat.min(axis=0)]
            acc.max = [float(v) if ctype == _FLOAT else int(v) for v in flat.max(axis=0)]
        self.g.accessors.append(acc)
        return len(self.g.accessors) - 1


def _node_pose(pose: Pose) -> tuple[list, list]:
    """glTF node ``(rotation xyzw, translation m)`` of a model-to-OpenCV-camera pose (module docstring)."""
    from ..geometry.rotations import matrix_rotvec

    D = OPENCV_TO_MODEL
    # through the rotation vector (femtools' Shepperd, as scipy's): importing scipy.spatial for one
    # rotation would cost a fit's mesh step more than everything else in this file
    phi = matrix_rotvec(D @ np.asarray(pose.R, dtype=np.float64))
    th = float(np.linalg.norm(phi))
    s = 0.5 - th * th / 48.0 if th < 1e-6 else np.sin(0.5 * th) / th  # sin(th / 2) / th
    q = [*(s * phi), np.cos(0.5 * th)]  # x, y, z, w (w >= 0: the angle is in [0, pi])
    return [float(v) for v in q], [float(v) for v in D @ np.asarray(pose.t, dtype=np.float64) * MM_TO_M]


def _primitive(b: _Builder, rig: MorphRig, split: SeamSplit | None, material: int | None, colors) -> dict:
    """The mesh primitive's attributes, targets and indices (vertices split at UV seams)."""
    from pygltflib import Attributes, Primitive

    mv = split.model_vertex if split is not None else np.arange(len(rig.base))
    F = split.faces if split is not None else rig.faces
    V = rig.vertices()  # the normals of the default pose: what a viewer shows first
    N = vertex_normals(V, rig.faces)[mv]
    attrs = Attributes(POSITION=b.accessor((rig.base[mv] * MM_TO_M).astype(np.float32), "VEC3", bounds=True),
                       NORMAL=b.accessor(N.astype(np.float32), "VEC3"))
    if split is not None:
        st = np.column_stack([split.uv[:, 0], 1.0 - split.uv[:, 1]])  # glTF's v runs down the image
        attrs.TEXCOORD_0 = b.accessor(st.astype(np.float32), "VEC2")
    if colors is not None:
        attrs.COLOR_0 = b.accessor(np.clip(np.asarray(colors, np.float64)[mv], 0, 1).astype(np.float32), "VEC3")
    big = len(mv) > 65535
    if len(mv) >= 1 << 24:
        raise InputError("rig", f"{len(mv)} vertices: more than the 2**24 a float32 vertex map holds exactly")
    # float32: glTF vertex attributes may not be UNSIGNED_INT, and 16-bit ones need 4-byte strides;
    # float32 holds every integer below 2**24 exactly
    setattr(attrs, MODEL_VERTEX_ATTRIBUTE, b.accessor(mv.astype(np.float32), "SCALAR"))
    targets = [{"POSITION": b.accessor((T[mv] * MM_TO_M).astype(np.float32), "VEC3", bounds=True)}
               for T in rig.targets]
    idx = b.accessor(F.astype(np.uint32 if big else np.uint16).ravel(), "SCALAR", target=_ELEMENT_ARRAY_BUFFER,
                     bounds=False)
    return Primitive(attributes=attrs, indices=idx, material=material, targets=targets or None, mode=4)


def _material(b: _Builder, texture) -> int:
    """The PBR material: the texture as base colour (sRGB PNG, embedded), not metallic, rough skin."""
    from pygltflib import Image, Material, PbrMetallicRoughness, Sampler, Texture, TextureInfo

    g = b.g
    pbr = PbrMetallicRoughness(metallicFactor=0.0, roughnessFactor=0.8)
    if texture is not None:
        g.images.append(Image(bufferView=b.view(_png_bytes(texture)), mimeType="image/png"))
        g.samplers.append(Sampler(magFilter=_LINEAR, minFilter=_LINEAR_MIPMAP_LINEAR, wrapS=_CLAMP, wrapT=_CLAMP))
        g.textures.append(Texture(sampler=0, source=0))
        pbr.baseColorTexture = TextureInfo(index=0)
    g.materials.append(Material(name="face", pbrMetallicRoughness=pbr, doubleSided=False))
    return 0


def _animate(b: _Builder, anim: Animation, node: int, K: int) -> float:
    """Add the animation: morph weights (and the head pose) of ``node`` at the frames' times.
    Returns the time offset subtracted (the first time)."""
    from pygltflib import Animation as GAnimation
    from pygltflib import AnimationChannel, AnimationChannelTarget, AnimationSampler

    times = np.asarray(anim.times, dtype=np.float64).ravel()
    if times.size == 0 or np.any(np.diff(times) <= 0) or not np.isfinite(times).all():
        raise InputError("animation", "times must be finite and strictly increasing, at least one")
    W = np.asarray(anim.weights, dtype=np.float64).reshape(len(times), K)
    t0 = float(times[0])
    # float32 seconds from the first frame: epoch timestamps (TUM's 1.3e9 s) would lose whole seconds
    inp = b.accessor((times - t0).astype(np.float32), "SCALAR", target=None, bounds=True)
    samplers = [AnimationSampler(input=inp, output=b.accessor(W.astype(np.float32).ravel(), "SCALAR", target=None),
                                 interpolation="LINEAR")]
    channels = [AnimationChannel(sampler=0, target=AnimationChannelTarget(node=node, path="weights"))]
    if anim.R is not None and anim.t is not None:
        poses = [_node_pose(Pose(R, t)) for R, t in zip(anim.R, anim.t)]
        q = np.array([p[0] for p in poses])
        # consecutive quaternions on one hemisphere: interpolation then takes the short way round
        flip = np.cumprod(np.where(np.einsum("ij,ij->i", q[1:], q[:-1]) < 0, -1.0, 1.0))
        q[1:] *= flip[:, None]
        for path, out, kind in (("rotation", q, "VEC4"), ("translation", np.array([p[1] for p in poses]), "VEC3")):
            samplers.append(AnimationSampler(input=inp, output=b.accessor(out.astype(np.float32), kind, target=None),
                                             interpolation="LINEAR"))
            channels.append(AnimationChannel(sampler=len(samplers) - 1,
                                             target=AnimationChannelTarget(node=node, path=path)))
    b.g.animations.append(GAnimation(name=anim.name, samplers=samplers, channels=channels))
    return t0


def write_glb(path: str | os.PathLike, rig: MorphRig, *, uv=None, faces_uv=None, texture=None, colors=None,
              pose: Pose | None = None, camera=None, animation: Animation | None = None,
              extras: dict | None = None, name: str = "face") -> GlbInfo:
    """Write ``rig`` as a binary glTF 2.0 file, atomically (module docstring: units, axes, UVs).

    Parameters
    ----------
    path : path-like
        The ``.glb`` file.
    rig : MorphRig
        Vertices in mm, model axes.
    uv : (n, 2) or (t, 2) float64, optional
        Per-vertex UVs, or UVs indexed by ``faces_uv`` (split at seams: :func:`split_uv_seams`).
    faces_uv : (m, 3) int, optional
    texture : path-like, bytes or (h, w, 3) image, optional
        The base colour (PNG, embedded); needs ``uv``.
    colors : (n, 3) float, RGB in [0, 1], optional
        Per-vertex colour (``COLOR_0``), for a mesh without a texture (glTF multiplies the two).
    pose : Pose, optional
        The mesh node's transform (model to colour camera); None: the identity.
    camera : Camera, optional
        A glTF perspective camera at the origin with its vertical field of view and aspect.
    animation : Animation, optional
        Per-frame weights (and poses) of the mesh node.
    extras : dict, optional
        Added to ``asset.extras["femtools"]``.
    name : str
        The mesh and node name.

    Returns
    -------
    GlbInfo

    Raises
    ------
    InputError
        A texture without UVs, a bad image, UVs or times of the wrong shape.
    """
    from pygltflib import GLTF2, Asset, Buffer, Camera, Mesh, Node, Perspective, Scene

    if texture is not None and uv is None:
        raise InputError(path, "a texture needs texture coordinates (uv)")
    g = GLTF2(asset=Asset(version="2.0", generator="femtools"))
    b = _Builder(g)
    split = None if uv is None else split_uv_seams(rig.faces, uv, faces_uv, len(rig.base))
    material = _material(b, texture) if (texture is not None or colors is not None or uv is not None) else None
    prim = _primitive(b, rig, split, material, colors)
    g.meshes.append(Mesh(name=name, primitives=[prim], weights=[float(w) for w in rig.weights] or None,
                         extras={"targetNames": list(rig.names)}))
    node = Node(name=name, mesh=0)
    if pose is not None:
        node.rotation, node.translation = _node_pose(pose)
    g.nodes.append(node)
    roots = [0]
    if camera is not None:
        yfov = 2.0 * float(np.arctan(0.5 * camera.height / camera.fy))
        g.cameras.append(Camera(type="perspective", name="colour camera",
                                perspective=Perspective(yfov=yfov, aspectRatio=camera.width / camera.height,
                                                        znear=0.01)))
        g.nodes.append(Node(name="colour camera", camera=0))
        roots.append(1)
    info = {"units": "m", "source_units": "mm", "beta_reference": rig.beta_reference.tolist(),
            "weights": "beta - beta_reference", "default_weights": rig.weights.tolist(),
            "target_names": list(rig.names),
            "model_vertex_attribute": MODEL_VERTEX_ATTRIBUTE, **(extras or {})}
    if animation is not None:
        info["time_offset_s"] = _animate(b, animation, 0, rig.n_targets)
    g.scenes.append(Scene(name=name, nodes=roots))
    g.scene = 0
    g.asset.extras = {"femtools": info}
    b.blob.extend(b"\0" * (-len(b.blob) % 4))
    g.buffers.append(Buffer(byteLength=len(b.blob)))
    g.set_binary_blob(bytes(b.blob))
    data = b"".join(g.save_to_bytes())
    p = write_bytes(path, data)
    mv = split.model_vertex if split is not None else np.arange(len(rig.base))
    return GlbInfo(path=Path(p), n_vertices=len(mv), n_faces=len(rig.faces), n_targets=rig.n_targets,
                   n_split=0 if split is None else split.n_split,
                   n_frames=0 if animation is None else len(np.ravel(animation.times)), model_vertex=mv,
                   bytes=len(data))
