"""Ray-cast renderer of a posed triangle mesh: per pixel the visible triangle, its barycentrics,
the depth and the normal; SH-shaded colour; per-vertex visibility.

Fitting (paper III-A) needs to know which model triangle each pixel of a frame sees, and the
QA overlays use the same renderer so that figures and fits agree on what is visible. The work
is done by Open3D's ``RaycastingScene`` (an Embree BVH); this module sets it up once and keeps
the per-pose cost low.

How the cost is kept low
------------------------
- :class:`Renderer` is built once per camera and face array (pixel-ray terms, the sparse
  vertex-face incidence for normals).
- The scene is built from the *model-frame* vertices and kept until they change. A new pose
  moves the rays into the model frame (``o = R^T (o_cam - t)``, ``d = R^T d_cam``), which
  leaves the ray parameter unchanged; so tracking's rigid steps, a render and a visibility
  query at the same shape pay for one BVH build (the largest cost of a new shape: BENCHMARKS.md,
  "render"). Camera-frame
  vertices with ``pose=None`` work too (the scene is then rebuilt per posed mesh).
- The scene does not depend on the camera, so renderers of the same faces share it: the last
  few scenes are kept per process, keyed on the faces and the vertices (:class:`_Scenes`). The
  fit builds renderers for the depth and the colour camera in several stages, its checks and its
  report, all of which cast the same shapes.
- Only the pixels inside the bounding box of the projected vertices are cast (exact when every
  vertex is in front of the camera: a triangle projects inside the hull of its corners); the
  whole image is cast otherwise, or with ``crop=False``.
- Results are per-hit lists; the ``(h, w)`` images are assembled only when asked for.
- No BLAS in the per-ray path (see :func:`_mul`).

Conventions
-----------
- Camera axes are OpenCV (+x right, +y down, +z forward), mm; see :mod:`.camera`.
- The ray of pixel ``(row i, column j)`` passes through the pixel centre ``(u, v) = (j, i)``
  with direction ``((u - cx)/fx, (v - cy)/fy, 1)``. Its ``z`` component is 1, so Open3D's
  ``t_hit`` (measured in units of the direction's length) *is* the depth ``z`` in mm.
- Barycentrics: Open3D's ``primitive_uvs = (u, v)`` of triangle ``F[f] = (a, b, c)`` mean the
  hit point ``(1 - u - v) V[a] + u V[b] + v V[c]``; :attr:`RenderResult.hit_bary` stores the
  three weights ``(1 - u - v, u, v)`` in the order of ``F[f]`` (tested to reproduce the hit
  point to 1e-6 of its distance; rays start just in front of the mesh for float32 precision).
- Normals are unit vectors in camera axes; ``normal`` interpolates the area-weighted vertex
  normals of the posed mesh with the barycentrics (then renormalised), ``face_normal`` is the
  triangle's own normal (outward for CCW faces, so a surface facing the camera has ``n_z < 0``).
- Images outside the mask hold NaN depth, face ``-1`` and zeros elsewhere.
- Shading is per vertex (:mod:`.sh`, 1st or 2nd order, RGB): ``albedo * E(n)`` at the vertices,
  interpolated over each triangle with the barycentrics (Gouraud), as the fitter's colour term
  compares per-vertex model colours with the image.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..arrays import readonly_copy, readonly_view
from ..errors import InputError
from .camera import Camera, Pose

__all__ = ["RenderResult", "Renderer", "render"]


@dataclass(frozen=True, eq=False)
class RenderResult:
    """What a :class:`Renderer` sees in one image: a list of hit pixels, and images from it.

    The per-hit arrays are what fitting uses (one row per pixel that sees the mesh, in
    row-major pixel order); the ``(h, w)`` images are assembled from them on first access, so a
    fitter that never looks at them does not pay for them.

    Attributes
    ----------
    camera : Camera
    pixels : (k,) int64
        Flat (row-major) index ``row * w + col`` of each hit pixel.
    hit_face : (k,) int64
        Visible triangle of each hit pixel.
    hit_bary : (k, 3) float64
        Weights of the corners ``F[hit_face]`` (sum 1, each >= -1e-6 up to float32 rounding).
    hit_depth : (k,) float64, mm
        Camera ``z`` of the hit.
    hit_normal : (k, 3) float64
        Interpolated unit vertex normal at the hit, camera axes.
    hit_face_normal : (k, 3) float64
        Unit normal of the hit triangle, camera axes.
    vertex_normals : (n, 3) float64
        Unit area-weighted vertex normals of the posed mesh, camera axes.
    hit_color : (k, 3) float64 or None
        Shaded colour (not clipped); None without lighting.
    vertex_colors : (n, 3) float64 or None
        ``albedo * E(vertex_normals)``, the per-vertex shading ``hit_color`` interpolates.
    background : (3,) float64
        Colour of the pixels without a hit in :attr:`color`.
    timings : dict
        ``build_ms`` (0 when the cached scene was reused), ``cast_ms`` (rays, Open3D cast, hit
        lists), ``shade_ms``, ``n_rays``.
    """

    camera: Camera
    pixels: np.ndarray
    hit_face: np.ndarray
    hit_bary: np.ndarray
    hit_depth: np.ndarray
    hit_normal: np.ndarray
    hit_face_normal: np.ndarray
    vertex_normals: np.ndarray
    hit_color: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    background: np.ndarray = field(default_factory=lambda: np.zeros(3))
    timings: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("pixels", "hit_face", "hit_bary", "hit_depth", "hit_normal",
                     "hit_face_normal", "vertex_normals", "hit_color", "vertex_colors",
                     "background"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, readonly_view(value))

    def _image(self, values: np.ndarray, fill, dtype=np.float64) -> np.ndarray:
        h, w = self.camera.shape
        if np.all(np.asarray(fill) == 0):
            # calloc'd: only the pages the hits touch are written
            img = np.zeros((h * w,) + values.shape[1:], dtype=dtype)
        else:
            img = np.empty((h * w,) + values.shape[1:], dtype=dtype)
            img[...] = fill
        img[self.pixels] = values
        img = img.reshape((h, w) + values.shape[1:])
        img.setflags(write=False)
        return img

    @cached_property
    def mask(self) -> np.ndarray:
        """(h, w) bool: pixels whose ray hits the mesh."""
        return self._image(np.ones(len(self.pixels), bool), False, bool)

    @cached_property
    def face(self) -> np.ndarray:
        """(h, w) int64: visible triangle per pixel, ``-1`` where the ray misses."""
        return self._image(self.hit_face, -1, np.int64)

    @cached_property
    def bary(self) -> np.ndarray:
        """(h, w, 3) float64: barycentric weights of ``F[face]``; zero where no hit."""
        return self._image(self.hit_bary, 0.0)

    @cached_property
    def depth(self) -> np.ndarray:
        """(h, w) float64, mm: camera ``z`` of the hit; NaN where no hit."""
        return self._image(self.hit_depth, np.nan)

    @cached_property
    def normal(self) -> np.ndarray:
        """(h, w, 3) float64: interpolated unit vertex normal, camera axes; zero where no hit."""
        return self._image(self.hit_normal, 0.0)

    @cached_property
    def face_normal(self) -> np.ndarray:
        """(h, w, 3) float64: unit triangle normal, camera axes; zero where no hit."""
        return self._image(self.hit_face_normal, 0.0)

    @cached_property
    def color(self) -> np.ndarray | None:
        """(h, w, 3) float64: shaded colour, :attr:`background` where no hit; None unlit."""
        return None if self.hit_color is None else self._image(self.hit_color, self.background)

    @property
    def hit_points(self) -> np.ndarray:
        """(k, 3) float64, mm: camera-frame hit points (``hit_depth`` times the pixel ray)."""
        h, w = self.camera.shape
        rows, cols = np.divmod(self.pixels, w)
        uv = np.column_stack([cols, rows]).astype(np.float64)
        return self.camera.backproject(uv, np.asarray(self.hit_depth))

    @property
    def points(self) -> np.ndarray:
        """(h, w, 3) float64, mm: camera-frame hit points; NaN where no hit."""
        return self.camera.backproject_depth(self.depth)


def _faces(F) -> np.ndarray:
    F = np.asarray(F)
    if F.ndim != 2 or F.shape[1] != 3 or F.shape[0] == 0:
        raise InputError("F", f"expected a non-empty (m, 3) face array, got shape {F.shape}")
    if not np.issubdtype(F.dtype, np.integer):
        raise InputError("F", f"face indices must be integers, got {F.dtype}")
    if F.min() < 0:
        raise InputError("F", f"negative vertex index {int(F.min())}")
    return np.ascontiguousarray(F, dtype=np.int64)


#: Rows up to which ``(k, 3) @ (3, 3)`` stays in OpenBLAS's single-threaded path.
_BLAS_ROWS = 65536


def _mul(X: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``X @ M`` for ``(k, 3)`` rows and a ``(3, 3)`` matrix, kept off threaded BLAS.

    OpenBLAS threads such a product above ~10^5 rows, and on a busy 2-core machine its threads
    contend with Open3D's and everyone else's: on the VM the rows of a whole 640x480 image were
    far slower through ``@`` than when idle, and slower than through einsum, while up to 10^5 rows
    ``@`` stays single-threaded and beats einsum (BENCHMARKS.md, "one-off measurements").
    """
    if X.shape[0] <= _BLAS_ROWS:
        return X @ M
    return np.einsum("kj,ji->ki", X, M)


def _unit(N: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; zero rows stay zero."""
    length = np.sqrt(np.einsum("ij,ij->i", N, N))[:, None]
    return np.divide(N, length, out=np.zeros_like(N), where=length > 0)


def _ray_start(z: np.ndarray) -> float:
    """Camera ``z`` where rays may start: just before the nearest vertex (``z`` is linear on a
    triangle, so its minimum over the mesh is at a vertex); 0 (the centre) if any is behind."""
    z_min = float(z.min())
    return z_min - min(1.0, 0.5 * z_min) if z_min > 0 else 0.0


class _Scenes:
    """The last few scenes built in this process, shared by every :class:`Renderer` of the same faces.

    An entry is ``(V, scene, Nf, Nv)``: the model-frame vertices it was built from (read-only),
    Open3D's scene and the unit face and vertex normals; it is found by the faces' key and equal
    vertices, so a renderer that would build the same scene again (the same shape cast in another
    camera, or by another stage) takes the one built. A lock makes look-up and insertion safe
    from threads; the scenes themselves are only queried once built.
    """

    def __init__(self, size: int = 4):
        self.size = size
        self._entries: OrderedDict = OrderedDict()  # (faces key, serial) -> entry, oldest first
        self._serial = 0
        self._lock = threading.Lock()

    def find(self, key, V: np.ndarray):
        with self._lock:
            for k, entry in reversed(self._entries.items()):
                if k[0] == key and entry[0].shape == V.shape and np.array_equal(entry[0], V):
                    self._entries.move_to_end(k)
                    return entry
        return None

    def add(self, key, entry) -> None:
        with self._lock:
            self._serial += 1
            self._entries[(key, self._serial)] = entry
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()


_SCENES = _Scenes()


class Renderer:
    """Ray-cast renderer for one camera and one face array (solver object: set up once).

    Parameters
    ----------
    camera : Camera
        Intrinsics and image size; rays through every pixel centre are precomputed.
    F : (m, 3) int64
        Triangles (CCW seen from outside), fixed for the renderer's life; vertices change per
        call.
    nthreads : int, optional
        Threads for Open3D's cast; 0 uses every core.
    crop : bool, optional
        Cast only the bounding box of the projected vertices (exact; see the module docstring).

    Examples
    --------
    >>> r = Renderer(Camera.kinect_v1(), F)                          # doctest: +SKIP
    >>> out = r.render(V, Pose.facing_camera(1000.0), albedo=A,
    ...                coeffs=sh.ambient_directional(0.3, (0, 0, -1), 0.7, 1))  # doctest: +SKIP
    >>> out.color.shape, out.depth.shape                             # doctest: +SKIP
    ((480, 640, 3), (480, 640))
    """

    def __init__(self, camera: Camera, F: np.ndarray, *, nthreads: int = 0, crop: bool = True):
        if not isinstance(camera, Camera):
            raise InputError("camera", f"expected a femtools Camera, got {type(camera).__name__}")
        self.camera = camera
        self.F = readonly_copy(_faces(F))  # a copy: the caller's array keeps its flags
        self._key = (self.F.shape, hashlib.blake2b(self.F.tobytes(), digest_size=16).digest(), int(nthreads))
        self._max_index = int(self.F.max())
        self.nthreads = int(nthreads)
        self.crop = bool(crop)
        # the camera-frame ray of pixel (i, j) is (x[j], y[i], 1): separable, so a rotated
        # grid of rays is one broadcast sum of a row term and a column term
        self._x = (np.arange(camera.width) - camera.cx) / camera.fx
        self._y = (np.arange(camera.height) - camera.cy) / camera.fy
        self._F32 = None
        self._inc = None
        self._V = None  # model-frame vertices of the cached scene
        self._scene = None
        self._Nv = None  # model-frame unit vertex normals
        self._Nf = None  # model-frame unit face normals
        self.last_build_ms = 0.0

    # ----------------------------------------------------------------- scene
    def _incidence(self, n: int):
        """(n, m) sparse vertex-face incidence, built once per vertex count.

        The area-weighted vertex normals are ``incidence @ C`` with ``C`` the unnormalised face
        normals: the same normals as :func:`femtools.geometry.surface.vertex_normals` (libigl;
        tested equal), at a small part of its cost per pose, as the faces never change
        (BENCHMARKS.md, "one-off measurements").
        """
        if self._inc is None or self._inc.shape[0] != n:
            from scipy.sparse import csr_matrix

            m = self.F.shape[0]
            self._inc = csr_matrix((np.ones(3 * m), (self.F.ravel(), np.repeat(np.arange(m), 3))),
                                   shape=(n, m))
        return self._inc

    def _vertices(self, V, name="V") -> np.ndarray:
        V = np.asarray(V, dtype=np.float64)
        if V.ndim != 2 or V.shape[1] != 3:
            raise InputError(name, f"expected (n, 3) vertices, got shape {V.shape}")
        if self._max_index >= V.shape[0]:
            raise InputError(name, f"{V.shape[0]} vertices but the faces index {self._max_index}")
        return V

    def set_mesh(self, V: np.ndarray) -> float:
        """Build the scene for vertices ``V`` (model frame) unless it is already built for them.

        Parameters
        ----------
        V : (n, 3) float64, mm

        Returns
        -------
        float
            Milliseconds spent building (0.0 when the cached scene was reused, this renderer's
            or one another renderer of the same faces built, see :class:`_Scenes`).
        """
        t0 = time.perf_counter()
        V = self._vertices(V)
        if self._V is not None and self._V.shape == V.shape and np.array_equal(self._V, V):
            return 0.0
        shared = _SCENES.find(self._key, V)
        if shared is not None:
            self._V, self._scene, self._Nf, self._Nv = shared
            return 0.0
        if not np.isfinite(V).all():
            raise InputError("V", "vertices contain NaN or infinite values")
        import open3d as o3d

        from ..conventions import face_normals

        if self._F32 is None:
            self._F32 = o3d.core.Tensor(self.F.astype(np.uint32))
        scene = o3d.t.geometry.RaycastingScene(nthreads=self.nthreads)
        scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), self._F32)
        # Open3D builds the BVH lazily on the first query: force it here so that the build is
        # paid (and timed) once, not inside the first cast
        scene.cast_rays(o3d.core.Tensor(np.array([[0, 0, 0, 0, 0, 1]], np.float32)),
                        nthreads=self.nthreads)
        C = face_normals(V, self.F)  # |C| = 2 area, so summing C weights by area
        self._Nf = readonly_view(_unit(C))
        self._Nv = readonly_view(_unit(self._incidence(V.shape[0]) @ C))
        self._scene = scene
        self._V = readonly_copy(V)
        _SCENES.add(self._key, (self._V, scene, self._Nf, self._Nv))
        self.last_build_ms = (time.perf_counter() - t0) * 1e3
        return self.last_build_ms

    @staticmethod
    def _pose(pose) -> tuple[np.ndarray, np.ndarray]:
        if pose is None:
            return np.eye(3), np.zeros(3)
        if not isinstance(pose, Pose):
            raise InputError("pose", f"expected a femtools Pose or None, got {type(pose).__name__}")
        return pose.R, pose.t

    def _window(self, P) -> tuple[int, int, int, int, float]:
        """Rows, columns of the pixels to cast, and the ``z`` the rays start at."""
        h, w = self.camera.shape
        z_start = _ray_start(P[:, 2])
        if z_start == 0.0:
            return 0, h, 0, w, 0.0
        if not self.crop:
            return 0, h, 0, w, z_start
        uv = self.camera.project(P)
        u, v = uv[:, 0], uv[:, 1]  # per-column reductions: 10x faster than axis=0 on (k, 2)
        r0, r1 = int(np.floor(v.min())), int(np.ceil(v.max())) + 1
        c0, c1 = int(np.floor(u.min())), int(np.ceil(u.max())) + 1
        return max(r0, 0), min(r1, h), max(c0, 0), min(c1, w), z_start

    def _pixel_rays(self, r0, r1, c0, c1, R, t, z_start: float) -> np.ndarray:
        """Model-frame rays ``(k, 6) float32`` of the pixels ``[r0:r1, c0:c1]``, row-major.

        Rays start on the plane ``z = z_start`` just in front of the mesh rather than at the
        camera centre: Embree intersects in float32 relative to the ray origin, so a nearby
        origin keeps hits and barycentrics ~10x more precise at 700 mm. The ray parameter only
        shifts by ``z_start``, as the camera-frame directions have ``z = 1``. Each term is
        formed in float64 and rounded once (``R^T (z_start d - t)`` cancels ~1000 mm down to
        ~100 mm).
        """
        # R^T d = x R^T e_x + y R^T e_y + R^T e_z, and the rows of R are R^T e_x, R^T e_y, R^T e_z;
        # (origin, direction) of every pixel is one broadcast sum of a row and a column term
        col = self._x[c0:c1, None] * R[0]
        row = self._y[r0:r1, None] * R[1] + R[2]
        col6 = np.concatenate([z_start * col, col], axis=1)
        row6 = np.concatenate([z_start * row - R.T @ t, row], axis=1)
        rays = np.empty((r1 - r0, c1 - c0, 6), np.float32)
        np.add(row6[:, None, :], col6[None, :, :], out=rays, casting="same_kind")
        return rays.reshape(-1, 6)

    def _point_rays(self, P: np.ndarray, R, t, z_start: float) -> np.ndarray:
        """Model-frame rays ``(k, 6) float32`` from the plane ``z = z_start`` through the
        camera-frame points ``P`` (``z > 0``)."""
        d = _mul(P / P[:, 2:3], R)  # rows (R^T d)^T
        rays = np.empty((P.shape[0], 6), np.float32)
        rays[:, 3:] = d
        rays[:, :3] = z_start * d - R.T @ t
        return rays

    def _cast(self, rays: np.ndarray) -> dict:
        """Open3D's ``t_hit`` (float32, from the ray origins), ``primitive_ids``, ``_uvs``."""
        import open3d as o3d

        out = self._scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.nthreads)
        return {key: out[key].numpy() for key in ("t_hit", "primitive_ids", "primitive_uvs")}

    # ----------------------------------------------------------------- queries
    def cast(self, V: np.ndarray, pose: Pose | None = None) -> RenderResult:
        """Visible triangle, barycentrics, depth and normals per pixel (no shading).

        Parameters
        ----------
        V : (n, 3) float64, mm
            Model-frame vertices when ``pose`` is given, camera-frame vertices when it is None.
        pose : Pose or None
            Model-to-camera transform ``X_cam = R X + t``.

        Returns
        -------
        RenderResult
            With ``color`` and ``vertex_colors`` None.
        """
        build_ms = self.set_mesh(V)
        R, t = self._pose(pose)
        t0 = time.perf_counter()
        h, w = self.camera.shape
        r0, r1, c0, c1, z_start = self._window(_mul(self._V, R.T) + t)
        n_rays = max(r1 - r0, 0) * max(c1 - c0, 0)
        if n_rays:
            hit = self._cast(self._pixel_rays(r0, r1, c0, c1, R, t, z_start))
            ok = np.flatnonzero(np.isfinite(hit["t_hit"]))
            rows, cols = np.divmod(ok, c1 - c0)
            pixels = (rows + r0) * w + cols + c0
            f = hit["primitive_ids"][ok].astype(np.int64)
            uv = hit["primitive_uvs"][ok].astype(np.float64)
            b = np.column_stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]])
            depth = hit["t_hit"][ok].astype(np.float64) + z_start
            face_normal = _mul(self._Nf[f], R.T)
            n = _mul(np.einsum("kj,kjd->kd", b, self._Nv[self.F[f]]), R.T)
            normal = _unit(n)
        else:
            pixels, f, depth = np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
            b = normal = face_normal = np.zeros((0, 3))
        cast_ms = (time.perf_counter() - t0) * 1e3
        return RenderResult(camera=self.camera, pixels=pixels, hit_face=f, hit_bary=b,
                            hit_depth=depth, hit_normal=normal, hit_face_normal=face_normal,
                            vertex_normals=_mul(self._Nv, R.T),
                            timings={"build_ms": build_ms, "cast_ms": cast_ms, "shade_ms": 0.0,
                                     "n_rays": n_rays})

    def render(self, V: np.ndarray, pose: Pose | None = None, *, albedo: np.ndarray,
               coeffs: np.ndarray, background=0.0) -> RenderResult:
        """Cast and shade: colour, depth, mask and normal map.

        Parameters
        ----------
        V : (n, 3) float64, mm
            Model-frame vertices with ``pose``, camera-frame vertices without.
        pose : Pose or None
        albedo : (n, 3) float64, [0, 1]
            Per-vertex RGB albedo.
        coeffs : (4, 3) or (9, 3) float64
            SH lighting in camera axes, 1st or 2nd order (:mod:`.sh` conventions).
        background : float or (3,) float
            Colour of pixels without a hit.

        Returns
        -------
        RenderResult
            With ``color`` (h, w, 3) and ``vertex_colors`` (n, 3).
        """
        from . import sh

        out = self.cast(V, pose)
        t0 = time.perf_counter()
        A = np.asarray(albedo, dtype=np.float64)
        if A.shape != self._V.shape:
            raise InputError("albedo", f"expected ({self._V.shape[0]}, 3), got {A.shape}")
        bg = np.asarray(background, dtype=np.float64).reshape(-1)
        if bg.size not in (1, 3) or not np.isfinite(bg).all():
            raise InputError("background", f"expected a finite scalar or RGB triple, got {background!r}")
        vc = sh.shade(A, out.vertex_normals, coeffs)
        color = np.einsum("kj,kjd->kd", out.hit_bary, vc[self.F[out.hit_face]])
        timings = dict(out.timings, shade_ms=(time.perf_counter() - t0) * 1e3)
        return RenderResult(camera=self.camera, pixels=out.pixels, hit_face=out.hit_face,
                            hit_bary=out.hit_bary, hit_depth=out.hit_depth,
                            hit_normal=out.hit_normal, hit_face_normal=out.hit_face_normal,
                            vertex_normals=out.vertex_normals, hit_color=color,
                            vertex_colors=vc, background=np.broadcast_to(bg, (3,)).copy(),
                            timings=timings)

    def visible_vertices(self, V: np.ndarray, pose: Pose | None = None, *, eps_mm: float = 0.5,
                         front_facing: bool = False) -> np.ndarray:
        """Which vertices the camera sees (one ray per vertex, cheap).

        A vertex is visible when it projects onto the image, lies in front of the camera, and
        the ray from the camera centre to it first hits one of its own triangles or hits
        nothing more than ``eps_mm`` in front of it. Rays through a silhouette vertex that
        graze past the mesh count as visible.

        Parameters
        ----------
        V : (n, 3) float64, mm
            Model-frame vertices with ``pose``, camera-frame vertices without.
        pose : Pose or None
        eps_mm : float
            Depth tolerance for occlusion (float32 BVH precision is ~1e-4 mm at 1 m).
        front_facing : bool
            Also require the vertex normal to face the camera (``n . X < 0``), which excludes
            the inside of an open mesh seen from behind.

        Returns
        -------
        (n,) bool
        """
        self.set_mesh(V)
        R, t = self._pose(pose)
        P = _mul(self._V, R.T) + t
        z = P[:, 2]
        visible = (z > 0) & self.camera.inside(self.camera.project(P))
        idx = np.flatnonzero(visible)
        if idx.size:
            z_start = _ray_start(z)  # all vertices: an off-image triangle may still occlude
            hit = self._cast(self._point_rays(P[idx], R, t, z_start))
            f = hit["primitive_ids"].astype(np.int64)
            t_hit = hit["t_hit"].astype(np.float64) + z_start
            miss = ~np.isfinite(t_hit)
            own = ~miss & (self.F[np.where(miss, 0, f)] == idx[:, None]).any(axis=1)
            visible[idx] = miss | own | (t_hit >= z[idx] - eps_mm)
        if front_facing:
            visible &= np.einsum("ij,ij->i", _mul(self._Nv, R.T), P) < 0
        return visible


def render(camera: Camera, V: np.ndarray, F: np.ndarray, pose: Pose | None = None, *,
           albedo: np.ndarray | None = None, coeffs: np.ndarray | None = None,
           background=0.0) -> RenderResult:
    """One-shot :class:`Renderer` call: cast, and shade when ``albedo`` and ``coeffs`` are given.

    Parameters
    ----------
    camera : Camera
    V : (n, 3) float64, mm
        Model-frame vertices with ``pose``, camera-frame vertices without.
    F : (m, 3) int64
    pose : Pose or None
    albedo : (n, 3) float64 or None
    coeffs : (4, 3) or (9, 3) float64 or None
    background : float or (3,) float

    Returns
    -------
    RenderResult
    """
    r = Renderer(camera, F)
    if albedo is None and coeffs is None:
        return r.cast(V, pose)
    if albedo is None or coeffs is None:
        raise InputError("albedo" if albedo is None else "coeffs",
                         "shading needs both albedo and coeffs")
    return r.render(V, pose, albedo=albedo, coeffs=coeffs, background=background)
