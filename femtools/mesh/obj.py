"""Wavefront OBJ reader and writer (what FaceWarehouse and ICT-FaceKit ship).

Supported: ``v`` (extra components such as w or vertex colours are ignored), ``vt`` (u, v),
``vn`` (parsed for validity, then ignored: normals are recomputed from geometry downstream),
``f`` with ``v``, ``v/vt``, ``v/vt/vn`` and ``v//vn`` corners, negative (relative) indices,
triangles, quads and n-gons, comments. Grouping, smoothing and material statements (``g o s
usemtl mtllib`` and the other non-geometry OBJ keywords) are ignored.

Vertices are returned in file order: nothing is merged, dropped or reordered.

Speed: a FaceWarehouse mesh (11,510 vertices, quads with vt) is parsed by a numpy fast path
(lines grouped by keyword, numbers converted in one call). Any irregularity sends the file to
a line-by-line parser, which is also what produces the error messages with line numbers, so
the fast path never has to be trusted with diagnostics.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from ..atomic import write_text
from ..errors import MeshFormatError, MeshValidationError
from .types import PolyMesh, polygon_sizes
from .validate import validate_vertices

__all__ = ["read_obj", "read_obj_vertices", "write_obj"]

_IGNORED = frozenset(
    "g o s usemtl mtllib vp l p mg lod shadow_obj trace_obj maplib usemap bevel c_interp d_interp "
    "cstype deg bmat step curv curv2 surf parm trim hole scrv sp end con".split()
)


_PLURAL = {"vertex": "vertices", "texture coordinate": "texture coordinates", "normal": "normals"}


class _Fallback(Exception):
    """The fast path met something irregular; the line parser decides (and explains)."""


def _read_lines(path: Path) -> list[str]:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise MeshFormatError(path, "file not found") from None
    except IsADirectoryError:
        raise MeshFormatError(path, "is a directory, not an OBJ file") from None
    # latin-1 never fails; OBJ numbers and keywords are ASCII, comments may be anything.
    return data.decode("latin-1").splitlines()


def _table(body: list[str], dtype) -> np.ndarray:
    """Parse lines of equally many numbers into ``(len(body), k)`` with numpy's C parser."""
    import io

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            arr = np.loadtxt(io.StringIO("\n".join(body)), dtype=dtype, ndmin=2, comments=None)
    except ValueError:  # ragged rows or a non-number: let the line parser explain
        raise _Fallback from None
    if arr.shape[0] != len(body):
        raise _Fallback
    return arr


def _bucket(lines: list[str]) -> dict[str, list[str]]:
    # One pass keyed on the first two characters ("v ", "vt", "f ", "# ", ...).
    buckets: dict[str, list[str]] = {}
    for ln in lines:
        key = ln[:2]
        if key in buckets:
            buckets[key].append(ln)
        else:
            buckets[key] = [ln]
    return buckets


def _fast_parse(lines: list[str]):
    b = _bucket(lines)
    v = b.pop("v ", [])
    vt = b.pop("vt", [])
    vn = b.pop("vn", [])
    f = b.pop("f ", [])
    for key, rest in b.items():
        for ln in rest:
            if ln and ln[0] != "#" and not ln.isspace() and ln.split(None, 1)[0] not in _IGNORED:
                raise _Fallback
    if not v or any(ln[2:3] not in (" ", "\t") for ln in vt + vn):
        raise _Fallback
    V = _table([ln[2:] for ln in v], np.float64)
    if V.shape[1] < 3:
        raise _Fallback
    V = np.ascontiguousarray(V[:, :3])
    uv = None
    if vt:
        uv = _table([ln[3:] for ln in vt], np.float64)
        if uv.shape[1] < 2:
            raise _Fallback
        uv = np.ascontiguousarray(uv[:, :2])
    if vn:
        _table([ln[3:] for ln in vn], np.float64)
    if not np.isfinite(V).all() or (uv is not None and not np.isfinite(uv).all()):
        raise _Fallback
    if not f:
        return V, np.zeros((0, 3), dtype=np.int64), None, None
    body = [ln[2:] for ln in f]
    first = body[0].split()
    k = len(first)
    slashes = first[0].count("/")
    no_vt = "//" in first[0]
    fields = 1 + slashes - (1 if no_vt else 0)
    joined = "\n".join(body)
    if slashes > 2 or k < 3:
        raise _Fallback
    try:
        flat = _table(joined.replace("//", " ").replace("/", " ").split("\n"), np.int64)
        if flat.shape[1] != k * fields:
            raise _Fallback
        corners = np.full(len(body), k, dtype=np.int64)
        idx = flat.reshape(-1, fields)
    except _Fallback:  # mixed polygon sizes: count corners per line
        corners = np.fromiter((len(x.split()) for x in body), dtype=np.int64, count=len(body))
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                idx = np.fromstring(joined.replace("//", " ").replace("/", " "), dtype=np.int64, sep=" ")
            except (DeprecationWarning, ValueError):
                raise _Fallback from None
        if idx.size != int(corners.sum()) * fields:
            raise _Fallback
        idx = idx.reshape(-1, fields)
    total = int(corners.sum())
    if joined.count("/") != total * slashes or joined.count("//") != (total if no_vt else 0):
        raise _Fallback
    vi = idx[:, 0]
    ti = idx[:, 1] if (slashes >= 1 and not no_vt) else None
    if vi.min() < 1 or vi.max() > len(V):
        raise _Fallback  # negative (relative) indices or out of range: the line parser handles both
    if ti is not None and (uv is None or ti.min() < 1 or ti.max() > len(uv)):
        raise _Fallback
    if (corners < 3).any():
        raise _Fallback
    faces = _split(vi - 1, corners)
    faces_uv = None if ti is None else _split(ti - 1, corners)
    return V, faces, (uv if faces_uv is not None else None), faces_uv


def _split(flat: np.ndarray, corners: np.ndarray):
    k = int(corners[0])
    if (corners == k).all():
        return flat.reshape(-1, k)
    return tuple(np.split(flat, np.cumsum(corners)[:-1]))


def _slow_parse(lines: list[str], path: Path, vertices_only: bool = False):
    """Line-by-line parser: exact semantics (relative indices) and line-numbered errors."""
    V, uv, faces, faces_uv = [], [], [], []
    n_vn = 0
    uv_mode = None  # True once a face with vt was seen, False once one without

    def err(lineno, msg):
        raise MeshFormatError(path, f"line {lineno}: {msg}")

    def floats(tokens, k, lineno, what):
        if len(tokens) < k:
            err(lineno, f"'{what}' needs {k} numbers, got {len(tokens)}")
        try:
            vals = [float(t) for t in tokens]
        except ValueError:
            err(lineno, f"'{what}' has a non-numeric value: {' '.join(tokens)!r}")
        if not all(np.isfinite(vals[:k])):
            err(lineno, f"'{what}' has a NaN or infinite coordinate: {' '.join(tokens)!r}")
        return vals[:k]

    def resolve(tok, count, lineno, what):
        try:
            i = int(tok)
        except ValueError:
            err(lineno, f"face has a non-integer {what} index {tok!r}")
        if i == 0:
            err(lineno, f"face has {what} index 0 (OBJ indices start at 1)")
        j = i - 1 if i > 0 else count + i
        if not 0 <= j < count:
            err(
                lineno,
                f"face references {what} {i} but only {count} {_PLURAL[what]} are defined before this line "
                "(truncated or corrupt file?)",
            )
        return j

    for lineno, raw in enumerate(lines, start=1):
        s = raw.strip()
        if not s or s[0] == "#":
            continue
        parts = s.split()
        key, args = parts[0], parts[1:]
        if key == "v":
            V.append(floats(args, 3, lineno, "v"))
        elif vertices_only:
            continue
        elif key == "vt":
            uv.append(floats(args, 2, lineno, "vt"))
        elif key == "vn":
            floats(args, 3, lineno, "vn")
            n_vn += 1
        elif key == "f":
            if len(args) < 3:
                err(lineno, f"face has {len(args)} corners; at least 3 are needed")
            fv, ft = [], []
            for tok in args:
                sub = tok.split("/")
                if len(sub) > 3 or sub[0] == "":
                    err(lineno, f"malformed face corner {tok!r}")
                fv.append(resolve(sub[0], len(V), lineno, "vertex"))
                has_vt = len(sub) >= 2 and sub[1] != ""
                if uv_mode is None:
                    uv_mode = has_vt
                elif uv_mode != has_vt:
                    err(lineno, "faces mix corners with and without texture indices")
                if has_vt:
                    ft.append(resolve(sub[1], len(uv), lineno, "texture coordinate"))
                if len(sub) == 3 and sub[2] != "":
                    resolve(sub[2], n_vn, lineno, "normal")
            faces.append(fv)
            if ft:
                faces_uv.append(ft)
        elif key in _IGNORED:
            continue
        else:
            err(lineno, f"unknown or malformed statement {s[:40]!r}")
    if not V:
        raise MeshFormatError(path, "no vertices ('v' lines) found")
    Va = np.asarray(V, dtype=np.float64)
    if vertices_only:
        return Va
    fac = _pack(faces)
    fuv = _pack(faces_uv) if uv_mode else None
    return Va, fac, (np.asarray(uv, dtype=np.float64) if uv_mode else None), fuv


def _pack(faces: list[list[int]]):
    if not faces:
        return np.zeros((0, 3), dtype=np.int64)
    if len({len(f) for f in faces}) == 1:
        return np.asarray(faces, dtype=np.int64)
    return tuple(np.asarray(f, dtype=np.int64) for f in faces)


def read_obj(path: str | os.PathLike) -> PolyMesh:
    """Read an OBJ file as a :class:`PolyMesh` (polygons kept, vertex order kept).

    Parameters
    ----------
    path : str or PathLike

    Returns
    -------
    PolyMesh
        ``V (n, 3) float64`` in the file's unit, ``faces`` 0-based (``(m, 4)`` for quads),
        ``uv (t, 2)`` and ``faces_uv`` when the faces carry texture indices.

    Raises
    ------
    MeshFormatError
        With the file name and line number for malformed lines, NaN coordinates, or faces
        referencing vertices that do not exist (a truncated file).
    """
    path = Path(path)
    lines = _read_lines(path)
    try:
        V, faces, uv, faces_uv = _fast_parse(lines)
    except _Fallback:
        V, faces, uv, faces_uv = _slow_parse(lines, path)
    return PolyMesh(V, faces, uv, faces_uv, name=str(path))


def read_obj_vertices(path: str | os.PathLike) -> np.ndarray:
    """Read only the ``v`` lines of an OBJ: ``(n, 3) float64`` in file order.

    Used to load thousands of FaceWarehouse expression meshes that share one topology.
    """
    path = Path(path)
    lines = _read_lines(path)
    b = _bucket(lines)
    v = b.pop("v ", [])
    try:
        # A 'v' statement spelled with a tab or leading blanks lands in another bucket.
        if not v or any(k not in ("vt", "vn", "vp") and k.lstrip().startswith("v") for k in b):
            raise _Fallback
        arr = _table([ln[2:] for ln in v], np.float64)
        if arr.shape[1] < 3 or not np.isfinite(arr[:, :3]).all():
            raise _Fallback
        return np.ascontiguousarray(arr[:, :3])
    except _Fallback:
        return _slow_parse(lines, path, vertices_only=True)


def _format_rows(prefix: str, arr: np.ndarray, fmt: str) -> str:
    if len(arr) == 0:
        return ""
    row = prefix + " " + " ".join([fmt] * arr.shape[1]) + "\n"
    return (row * len(arr)) % tuple(arr.ravel().tolist())


class ObjWriter:
    """Writes OBJ files that share one topology: faces and texture coordinates are formatted
    once, then each :meth:`write` formats only the vertices (a FaceWarehouse dataset has one
    such file per tester and expression; this makes each about three times cheaper).

    Parameters
    ----------
    faces : (m, k) int or sequence of int arrays, 0-based polygons
    uv : (t, 2) float, optional
    faces_uv : same layout as ``faces``, optional
        Written as ``f v/vt ...`` corners.
    n_vertices : int
        Vertex count every written mesh must have (faces are validated against it once).
    precision : int
        Significant digits (9 round-trips float32 exactly and float64 to ~1e-9 relative).
    """

    def __init__(self, faces, uv=None, faces_uv=None, *, n_vertices: int, precision: int = 9, name: str = "obj"):
        mesh = PolyMesh(np.zeros((int(n_vertices), 3)), faces, uv, faces_uv, name=name)
        self.n_vertices = int(n_vertices)
        self._fmt = f"%.{int(precision)}g"
        parts = []
        if mesh.uv is not None:
            parts.append(_format_rows("vt", mesh.uv, self._fmt))
        if mesh.is_uniform:
            Fv = mesh.faces + 1
            if mesh.faces_uv is not None:
                both = np.stack([Fv, mesh.faces_uv + 1], axis=2).reshape(len(Fv), -1)
                row = "f " + " ".join(["%d/%d"] * Fv.shape[1]) + "\n"
                parts.append((row * len(both)) % tuple(both.ravel().tolist()) if len(both) else "")
            else:
                parts.append(_format_rows("f", Fv, "%d"))
        else:
            sizes = polygon_sizes(mesh.faces)
            for i in range(len(sizes)):
                fv = mesh.faces[i] + 1
                if mesh.faces_uv is not None:
                    ft = mesh.faces_uv[i] + 1
                    parts.append("f " + " ".join(f"{a}/{b}" for a, b in zip(fv.tolist(), ft.tolist())) + "\n")
                else:
                    parts.append("f " + " ".join(map(str, fv.tolist())) + "\n")
        self._topology = "".join(parts)

    def write(self, path: str | os.PathLike, V) -> Path:
        """Write ``V (n, 3)`` (mm, in the given order) with the shared topology, atomically."""
        V = validate_vertices(V, name=str(path))
        if len(V) != self.n_vertices:
            raise MeshValidationError(str(path), f"has {len(V)} vertices, the topology needs {self.n_vertices}")
        return write_text(path, "# written by femtools\n" + _format_rows("v", V, self._fmt) + self._topology)


def write_obj(
    path: str | os.PathLike,
    V,
    faces,
    uv=None,
    faces_uv=None,
    *,
    precision: int = 9,
) -> Path:
    """Write an OBJ file atomically (vertices in the given order, 1-based indices).

    Parameters
    ----------
    path : str or PathLike
    V : (n, 3) float, mm
    faces : (m, k) int or sequence of int arrays, 0-based polygons
    uv : (t, 2) float, optional
    faces_uv : same layout as ``faces``, optional
        Written as ``f v/vt ...`` corners.
    precision : int
        Significant digits (9 round-trips float32 exactly and float64 to ~1e-9 relative).
    """
    V = np.asarray(V)
    n = len(V) if V.ndim == 2 else -1
    if n < 0:
        V = validate_vertices(V, name=str(path))  # raises with the shape problem
    return ObjWriter(faces, uv, faces_uv, n_vertices=n, precision=precision, name=str(path)).write(path, V)
