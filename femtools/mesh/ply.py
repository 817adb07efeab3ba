"""Stanford PLY reader and writer (ascii, binary little- and big-endian).

A small numpy parser rather than open3d: open3d's ``read_triangle_mesh`` may post-process
(it can drop or merge vertices depending on flags and version), and vertex order is sacred
here; a structured-dtype parse is also exact and fast. Elements other than ``vertex`` and
``face`` are parsed and skipped. Polygon faces are triangulated with
:func:`femtools.mesh.triangulate` (shorter quad diagonal), keeping the vertices.

Vertex colours: :func:`write_ply` writes ``property uchar red/green/blue`` when given colours
(what MeshLab, Blender and trimesh show), :func:`read_ply_colors` reads them back as
``(n, 3) float64`` in [0, 1] (uchar / 255, ushort / 65535, float as stored).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..atomic import write_bytes
from ..errors import MeshFormatError, MeshValidationError
from .triangulate import triangulate
from .types import Mesh
from .validate import validate_mesh

__all__ = ["read_ply", "read_ply_colors", "write_ply", "colors_to_uint8"]

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _parse_header(data: bytes, path: Path):
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MeshFormatError(path, "not a PLY file (missing 'ply' magic or 'end_header')")
    nl = data.find(b"\n", end)
    body_start = len(data) if nl < 0 else nl + 1
    fmt, elements = None, []
    for lineno, line in enumerate(data[:end].decode("latin-1").splitlines()[1:], start=2):
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3:
            try:
                elements.append((tok[1], int(tok[2]), []))
            except ValueError:
                raise MeshFormatError(path, f"header line {lineno}: bad element count {tok[2]!r}") from None
        elif tok[0] == "property" and elements:
            if tok[1] == "list" and len(tok) == 5 and tok[2] in _TYPES and tok[3] in _TYPES:
                elements[-1][2].append((tok[4], _TYPES[tok[2]], _TYPES[tok[3]]))
            elif len(tok) == 3 and tok[1] in _TYPES:
                elements[-1][2].append((tok[2], _TYPES[tok[1]], None))
            else:
                raise MeshFormatError(path, f"header line {lineno}: unsupported property {line.strip()!r}")
        else:
            raise MeshFormatError(path, f"header line {lineno}: unexpected {line.strip()!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise MeshFormatError(path, f"unsupported PLY format {fmt!r}")
    return fmt, elements, body_start


def _read_binary_element(buf, pos, count, props, order, path, name):
    """Parse one binary element; returns (dict of arrays / lists, new position)."""
    if count == 0:
        return {p[0]: np.zeros(0, dtype=order + p[1]) if p[2] is None else [] for p in props}, pos
    if all(p[2] is None for p in props):
        dt = np.dtype([(p[0], order + p[1]) for p in props])
        need = dt.itemsize * count
        if pos + need > len(buf):
            raise MeshFormatError(path, f"truncated: element '{name}' needs {need} bytes, {len(buf) - pos} left")
        rec = np.frombuffer(buf, dtype=dt, count=count, offset=pos)
        return {p[0]: rec[p[0]] for p in props}, pos + need
    # Lists: guess every row has the first row's list lengths, verify, else walk row by row.
    lengths, probe = [], pos
    try:
        for p in props:
            if p[2] is None:
                probe += np.dtype(p[1]).itemsize
            else:
                n = int(np.frombuffer(buf, order + p[1], 1, probe)[0])
                lengths.append(n)
                probe += np.dtype(p[1]).itemsize + n * np.dtype(p[2]).itemsize
    except ValueError:
        raise MeshFormatError(path, f"truncated inside element '{name}'") from None
    fields, li = [], 0
    for p in props:
        if p[2] is None:
            fields.append((p[0], order + p[1]))
        else:
            fields.append((p[0] + "#n", order + p[1]))
            fields.append((p[0], order + p[2], (lengths[li],)))
            li += 1
    dt = np.dtype(fields)
    if count and pos + dt.itemsize * count <= len(buf):
        rec = np.frombuffer(buf, dtype=dt, count=count, offset=pos)
        li = 0
        ok = True
        for p in props:
            if p[2] is not None:
                ok &= bool((rec[p[0] + "#n"] == lengths[li]).all())
                li += 1
        if ok:
            return {p[0]: rec[p[0]] for p in props}, pos + dt.itemsize * count
    out = {p[0]: [] for p in props}
    try:
        for _ in range(count):
            for p in props:
                if p[2] is None:
                    out[p[0]].append(np.frombuffer(buf, order + p[1], 1, pos)[0])
                    pos += np.dtype(p[1]).itemsize
                else:
                    n = int(np.frombuffer(buf, order + p[1], 1, pos)[0])
                    pos += np.dtype(p[1]).itemsize
                    out[p[0]].append(np.frombuffer(buf, order + p[2], n, pos).copy())
                    pos += n * np.dtype(p[2]).itemsize
    except ValueError:
        raise MeshFormatError(path, f"truncated inside element '{name}'") from None
    return out, pos


def _read_ascii(text_lines, elements, path):
    out, li = {}, 0
    for name, count, props in elements:
        rows = text_lines[li : li + count]
        if len(rows) < count:
            raise MeshFormatError(path, f"truncated: element '{name}' has {len(rows)} of {count} rows")
        li += count
        cols = {p[0]: [] for p in props}
        for r, row in enumerate(rows):
            tok = row.split()
            k = 0
            try:
                for p in props:
                    if p[2] is None:
                        cols[p[0]].append(float(tok[k]))
                        k += 1
                    else:
                        n = int(tok[k])
                        cols[p[0]].append(np.array([float(t) for t in tok[k + 1 : k + 1 + n]]))
                        if len(cols[p[0]][-1]) != n:
                            raise IndexError
                        k += 1 + n
            except (IndexError, ValueError):
                raise MeshFormatError(path, f"element '{name}' row {r}: malformed {row.strip()[:60]!r}") from None
        out[name] = cols
    return out


def _read(path: Path) -> tuple[Mesh, dict, dict]:
    """The mesh, the parsed ``vertex`` element (property name -> values) and its declared
    property types (name -> numpy type code)."""
    try:
        data = path.read_bytes()
    except (FileNotFoundError, IsADirectoryError):
        raise MeshFormatError(path, "file not found") from None
    fmt, elements, start = _parse_header(data, path)
    if fmt == "ascii":
        lines = [ln for ln in data[start:].decode("latin-1").splitlines() if ln.strip()]
        parsed = _read_ascii(lines, elements, path)
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        parsed, pos = {}, start
        for name, count, props in elements:
            parsed[name], pos = _read_binary_element(data, pos, count, props, order, path, name)
    if "vertex" not in parsed or not all(c in parsed["vertex"] for c in "xyz"):
        raise MeshFormatError(path, "no 'vertex' element with x, y, z properties")
    vx = parsed["vertex"]
    V = np.stack([np.asarray(vx[c], dtype=np.float64) for c in "xyz"], axis=1)
    F = np.zeros((0, 3), dtype=np.int64)
    if "face" in parsed:
        fe = parsed["face"]
        key = next((k for k in ("vertex_indices", "vertex_index") if k in fe), None)
        if key is None:
            raise MeshFormatError(path, "'face' element has no vertex_indices list")
        faces = fe[key]
        if isinstance(faces, np.ndarray) and faces.ndim == 2:
            polys = faces.astype(np.int64)
        else:
            polys = [np.asarray(f, dtype=np.int64) for f in faces]
        if isinstance(polys, np.ndarray) and polys.shape[1] == 3:
            F = polys
        elif len(polys):
            bad = [i for i, f in enumerate(polys) if len(f) < 3]
            if bad:
                raise MeshFormatError(path, f"{len(bad)} faces have fewer than 3 corners; first: face {bad[0]}")
            for i, f in enumerate(polys):
                if f.min() < 0 or f.max() >= len(V):
                    raise MeshFormatError(path, f"face {i} references a vertex outside 0..{len(V) - 1}")
            F, _ = triangulate(polys, V)
    V, F = validate_mesh(V, F, name=str(path), allow_degenerate=True, allow_duplicate=True)
    declared = {p[0]: p[1] for name, _, props in elements if name == "vertex" for p in props}
    return Mesh(V, F, name=str(path)), vx, declared


def read_ply(path: str | os.PathLike) -> Mesh:
    """Read a PLY mesh (vertices in file order; polygons triangulated).

    Parameters
    ----------
    path : str or PathLike

    Returns
    -------
    Mesh
        ``V (n, 3) float64`` (file unit), ``F (m, 3) int64``.

    Raises
    ------
    MeshFormatError
        Missing file, bad header, truncated body, missing ``x y z`` or face indices.
    MeshValidationError
        NaN coordinates or face indices out of range.
    """
    return _read(Path(path))[0]


def read_ply_colors(path: str | os.PathLike) -> tuple[Mesh, np.ndarray | None]:
    """Read a PLY mesh and its per-vertex colours.

    Parameters
    ----------
    path : str or PathLike

    Returns
    -------
    mesh : Mesh
        As :func:`read_ply` returns it.
    colors : (n, 3) float64, RGB in [0, 1], or None
        ``red, green, blue`` vertex properties (None when the file has none): uchar divided
        by 255, ushort by 65535, float and double as stored.

    Raises
    ------
    MeshFormatError
        As :func:`read_ply`; also colours of another type, only some of the three channels,
        or float colours outside [0, 1].
    """
    path = Path(path)
    mesh, vx, declared = _read(path)
    present = [c for c in ("red", "green", "blue") if c in vx]
    if not present:
        return mesh, None
    if len(present) != 3:
        raise MeshFormatError(path, f"vertex colours need red, green and blue; the file has only {', '.join(present)}")
    types = {declared[c] for c in ("red", "green", "blue")}
    if len(types) != 1 or not types <= {"u1", "u2", "f4", "f8"}:
        raise MeshFormatError(path, "vertex colours must all be uchar, all ushort or all float")
    # ascii bodies are parsed as float whatever the type: scale by the declared one
    scale = {"u1": 255.0, "u2": 65535.0}.get(types.pop())
    C = np.stack([np.asarray(vx[c], dtype=np.float64) for c in ("red", "green", "blue")], axis=1)
    if scale is not None:
        C = C / scale
    elif len(C) and (not np.isfinite(C).all() or C.min() < 0.0 or C.max() > 1.0):
        raise MeshFormatError(path, "float vertex colours must be finite and in [0, 1]")
    return mesh, C


def colors_to_uint8(colors, n_vertices: int, *, name: str = "colors") -> np.ndarray:
    """``(n, 3)`` float RGB in [0, 1] -> ``(n, 3) uint8`` (rounded), checked.

    Raises
    ------
    MeshValidationError
        Naming ``name``: not ``(n_vertices, 3)``, non-finite, or outside [0, 1].
    """
    try:
        C = np.asarray(colors, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MeshValidationError(name, f"vertex colours are not numbers ({exc})") from None
    if C.shape != (n_vertices, 3):
        raise MeshValidationError(name, f"vertex colours must be ({n_vertices}, 3) RGB, got shape {C.shape}")
    if C.size and (not np.isfinite(C).all() or C.min() < 0.0 or C.max() > 1.0):
        raise MeshValidationError(name, f"vertex colours must be finite and in [0, 1] (got {np.nanmin(C):.4g} .. "
                                        f"{np.nanmax(C):.4g})")
    return np.round(C * 255.0).astype(np.uint8)


def write_ply(path: str | os.PathLike, V, F, *, binary: bool = True, colors=None) -> Path:
    """Write a triangle (or polygon) mesh as PLY atomically.

    Vertices are written as ``double`` so a round trip is exact; faces as
    ``list uchar int``; colours, when given, as ``uchar red, green, blue`` per vertex.

    Parameters
    ----------
    V : (n, 3) float, mm
    F : (m, k) int, 0-based
    binary : bool
        ``binary_little_endian`` (default) or ``ascii``.
    colors : (n, 3) float, RGB in [0, 1], optional
        Per-vertex colours, rounded to 8 bits (:func:`read_ply_colors` reads them back).
    """
    from .validate import validate_faces, validate_vertices

    Va = validate_vertices(V, name=str(path))
    Fa = validate_faces(F, len(Va), name=str(path), corners=None)
    C8 = None if colors is None else colors_to_uint8(colors, len(Va), name=str(path))
    k = Fa.shape[1]
    header = (
        "ply\n"
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0\n"
        "comment written by femtools\n"
        f"element vertex {len(Va)}\n"
        "property double x\nproperty double y\nproperty double z\n"
        + ("" if C8 is None else "property uchar red\nproperty uchar green\nproperty uchar blue\n")
        + f"element face {len(Fa)}\n"
        "property list uchar int vertex_indices\n"
        "end_header\n"
    ).encode("ascii")
    if binary:
        fields = [("xyz", "<f8", (3,))] + ([] if C8 is None else [("rgb", "u1", (3,))])
        vrec = np.empty(len(Va), dtype=np.dtype(fields))
        vrec["xyz"] = Va
        if C8 is not None:
            vrec["rgb"] = C8
        fdt = np.dtype([("n", "u1"), ("idx", "<i4", (k,))])
        frec = np.empty(len(Fa), dtype=fdt)
        frec["n"] = k
        frec["idx"] = Fa
        body = vrec.tobytes() + frec.tobytes()
    else:
        if C8 is None:
            vtxt = "".join(("%.17g %.17g %.17g\n" * len(Va)) % tuple(Va.ravel().tolist())) if len(Va) else ""
        else:
            rows = [f"{x:.17g} {y:.17g} {z:.17g} {r} {g} {b}\n"
                    for (x, y, z), (r, g, b) in zip(Va.tolist(), C8.tolist())]
            vtxt = "".join(rows)
        row = f"{k}" + " %d" * k + "\n"
        ftxt = (row * len(Fa)) % tuple(Fa.ravel().tolist()) if len(Fa) else ""
        body = (vtxt + ftxt).encode("ascii")
    return write_bytes(path, header + body)
