"""Reading, writing, importing and exporting semantics files.

* ``.json`` in the ``femtools.semantics`` schema: :func:`read_semantics` / :func:`write_semantics`.
* Import of user-marked files for real data (:func:`import_semantics`), merged item by item:

  - a ``femtools.semantics`` JSON (every item);
  - a ``femtools.landmarks`` JSON (:mod:`femtools.landmarks`) holding the 49 inner landmarks,
    by their names or, when the file has exactly 49 landmarks under other names, in iBUG order;
  - a text/CSV item file: one item per line, its name then vertex indices separated by commas
    or white space (``upper_face, 1, 2, ...``; ``nose_tip, 812``; ``contour_01, 5, 6, 7``),
    ``#`` starting a comment. :func:`export_items` writes this format.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Sequence

import numpy as np

from ..atomic import json_default, write_text
from .schema import CONTOUR_NAMES, INNER49_NAMES, SCHEMA, Semantics, SemanticsError, from_document, to_document

__all__ = ["dumps", "read_semantics", "write_semantics", "import_semantics", "read_items", "export_items"]


def dumps(doc: dict) -> str:
    """JSON text of a semantics document: one top-level field, landmark, contour or segment row
    per line, index lists inline (``json.dumps(indent=2)`` would put each index on a line of
    its own and make an 11K-vertex file ten times longer)."""
    def one(v):
        return json.dumps(v, separators=(",", ":"), default=json_default)

    lines = []
    for k, v in doc.items():
        if k in ("landmarks_inner49", "contours17") and isinstance(v, list):
            body = ",\n".join("    " + one(x) for x in v)
            lines.append(f'  "{k}": [\n{body}\n  ]')
        elif k == "segments" and isinstance(v, dict):
            rows = []
            for sk, sv in v.items():
                if sk == "weights" and isinstance(sv, list):
                    rows.append('    "weights": [\n' + ",\n".join("      " + one(r) for r in sv) + "\n    ]")
                else:
                    rows.append(f"    {json.dumps(sk)}: {one(sv)}")
            lines.append('  "segments": {\n' + ",\n".join(rows) + "\n  }")
        else:
            lines.append(f"  {json.dumps(k)}: {one(v)}")
    return "{\n" + ",\n".join(lines) + "\n}\n"


def write_semantics(path: str | os.PathLike, sem: Semantics) -> Path:
    """Write ``sem`` as a version-1 JSON document (see :func:`dumps`), atomically."""
    return write_text(path, dumps(to_document(sem)))


def _load_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SemanticsError(path, "file not found") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SemanticsError(path, f"not a JSON file ({exc})") from None


def read_semantics(path: str | os.PathLike, *, n_vertices: int | None = None, faces=None) -> Semantics:
    """Read and validate a semantics file.

    Parameters
    ----------
    path : path-like
    n_vertices : int, optional
        Vertex count of the mesh it will be used with (must equal the file's).
    faces : (m, 3) int64, optional
        That mesh's triangles: indices must be on faces and contours follow edges.

    Raises
    ------
    SemanticsError
        Naming ``path`` (see :func:`~femtools.semantics.schema.from_document`).
    """
    from .paths import check_on_mesh

    path = Path(path)
    sem = from_document(_load_json(path), path)
    if n_vertices is not None and sem.n_vertices != n_vertices:
        raise SemanticsError(path, f"semantics are for a mesh of {sem.n_vertices} vertices, not {n_vertices}")
    if faces is not None:
        check_on_mesh(sem, faces, name=str(path))
    return sem


_SPLIT = re.compile(r"[,\s;]+")


def read_items(path: str | os.PathLike, n_vertices: int) -> dict[str, list[int]]:
    """Items of a text/CSV item file: ``{name: [vertex, ...]}`` in file order.

    Raises
    ------
    SemanticsError
        Naming the file and line: an unknown or repeated item, a non-integer or out-of-range
        index, an item without indices, a landmark with more than one index.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise SemanticsError(path, "file not found") from None
    except UnicodeDecodeError as exc:
        raise SemanticsError(path, f"not a text file ({exc})") from None
    known = {"upper_face", *INNER49_NAMES, *CONTOUR_NAMES}
    items: dict[str, list[int]] = {}
    for k, raw in enumerate(lines, 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = [p for p in _SPLIT.split(line) if p]
        name, rest = parts[0], parts[1:]
        if name not in known:
            raise SemanticsError(path, f"line {k}: unknown item {name!r} (upper_face, a landmark name or contour_NN)")
        if name in items:
            raise SemanticsError(path, f"line {k}: item {name!r} given twice")
        try:
            idx = [int(p) for p in rest]
        except ValueError:
            raise SemanticsError(path, f"line {k}: {name}: vertex indices must be integers") from None
        if not idx:
            raise SemanticsError(path, f"line {k}: {name} has no vertex index")
        bad = [i for i in idx if i < 0 or i >= n_vertices]
        if bad:
            raise SemanticsError(path, f"line {k}: {name}: vertex {bad[0]} out of range for {n_vertices} vertices")
        if name in INNER49_NAMES and len(idx) != 1:
            raise SemanticsError(path, f"line {k}: landmark {name} needs exactly one vertex, got {len(idx)}")
        items[name] = idx
    return items


def export_items(path: str | os.PathLike, sem: Semantics) -> Path:
    """Write ``sem`` (without segments) as a text item file that :func:`read_items` reads back."""
    out = [f"# femtools semantics items for {sem.mesh or 'a mesh'} with {sem.n_vertices} vertices",
           "# name, vertex indices (0-based)",
           "upper_face, " + ", ".join(str(int(v)) for v in sem.upper_face)]
    out += [f"{nm}, {int(v)}" for nm, v in zip(INNER49_NAMES, sem.landmarks)]
    out += [f"{nm}, " + ", ".join(str(int(v)) for v in c) for nm, c in zip(CONTOUR_NAMES, sem.contours)]
    return write_text(path, "\n".join(out) + "\n")


def _landmark_items(path: Path, n_vertices: int) -> dict[str, list[int]]:
    from ..landmarks import read_landmarks

    try:
        lm = read_landmarks(path, n_vertices=n_vertices)
    except ValueError as exc:  # Landmarks() rejects inconsistent content with ValueError
        if isinstance(exc, SemanticsError) or hasattr(exc, "path"):
            raise
        raise SemanticsError(path, str(exc)) from None
    if set(INNER49_NAMES) <= set(lm.names):
        return {nm: [int(lm.vertices[lm.index(nm)])] for nm in INNER49_NAMES}
    if len(lm) == len(INNER49_NAMES) and not set(lm.names) & set(INNER49_NAMES):
        return {nm: [int(v)] for nm, v in zip(INNER49_NAMES, lm.vertices)}
    missing = [nm for nm in INNER49_NAMES if nm not in lm.names]
    raise SemanticsError(path, f"holds {len(lm)} landmarks, not the 49 inner ones (missing {', '.join(missing[:4])}"
                               f"{', ...' if len(missing) > 4 else ''}); give them by name or exactly 49 in iBUG order")


def import_semantics(paths: str | os.PathLike | Sequence[str | os.PathLike], *, n_vertices: int,
                     faces=None, mesh: str = "") -> Semantics:
    """Semantics from user-marked files, merged item by item.

    Parameters
    ----------
    paths : path-like or sequence of path-like
        Semantics JSON, landmark JSON or text/CSV item files (see the module docstring); an
        item may be given by one file only.
    n_vertices : int
        Vertex count of the model mesh.
    faces : (m, 3) int64, optional
        Model triangles; contours are then checked to follow mesh edges.
    mesh : str

    Raises
    ------
    SemanticsError
        Naming the file: any error of the readers, an item given twice, or (naming all files)
        the items still missing after merging.
    """
    from .paths import check_on_mesh

    plist = [Path(paths)] if isinstance(paths, (str, os.PathLike)) else [Path(p) for p in paths]
    if not plist:
        raise SemanticsError(None, "no semantics files to import")
    items: dict[str, list[int]] = {}
    origin: dict[str, Path] = {}
    segments: dict = {}
    for p in plist:
        if p.suffix.lower() == ".json":
            doc = _load_json(p)
            kind = doc.get("schema") if isinstance(doc, dict) else None
            if kind == SCHEMA:
                sem = from_document(doc, p)
                if sem.n_vertices != n_vertices:
                    raise SemanticsError(p, f"semantics are for {sem.n_vertices} vertices, the model has {n_vertices}")
                new = {"upper_face": sem.upper_face.tolist(),
                       **{nm: [int(v)] for nm, v in zip(INNER49_NAMES, sem.landmarks)},
                       **{nm: c.tolist() for nm, c in zip(CONTOUR_NAMES, sem.contours)}}
                if sem.has_segments:
                    segments = dict(segment_names=sem.segment_names, segment_labels=sem.segment_labels,
                                    segment_weights=sem.segment_weights)
            elif kind == "femtools.landmarks":
                new = _landmark_items(p, n_vertices)
            else:
                raise SemanticsError(p, 'a JSON import must be a "femtools.semantics" or "femtools.landmarks" file')
        else:
            new = read_items(p, n_vertices)
        for k, v in new.items():
            if k in items:
                raise SemanticsError(p, f"item {k!r} is already given by {origin[k]}")
            items[k], origin[k] = v, p
    need = ["upper_face", *INNER49_NAMES, *CONTOUR_NAMES]
    missing = [k for k in need if k not in items]
    if missing:
        raise SemanticsError(", ".join(map(str, plist)),
                             f"{len(missing)} items missing after import: {', '.join(missing[:6])}"
                             f"{', ...' if len(missing) > 6 else ''}")
    try:
        sem = Semantics(n_vertices=n_vertices, upper_face=np.array(items["upper_face"], dtype=np.int64),
                        landmarks=np.array([items[k][0] for k in INNER49_NAMES], dtype=np.int64),
                        contours=tuple(np.array(items[k], dtype=np.int64) for k in CONTOUR_NAMES),
                        source="imported", mesh=mesh,
                        provenance={"files": [str(p) for p in plist]}, **segments)
    except SemanticsError as exc:
        item = exc.path
        raise SemanticsError(origin.get(item, plist[0]), f"{item}: {exc.problem}") from None
    if faces is not None:
        check_on_mesh(sem, faces, name=", ".join(map(str, plist)))
    return sem
