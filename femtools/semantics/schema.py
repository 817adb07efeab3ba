"""The semantics data model and its versioned JSON document (schema ``femtools.semantics`` v1).

One document per model mesh (paper II-C): the upper-face region for rigid head-pose tracking,
the 49 inner landmarks (the 68-point iBUG markup without its 17 jaw-contour points), the 17
face-contour lines (one vertex polyline per jaw-contour point, along which the silhouette point
is picked during fitting) and the transferred segments. The layout is documented in
``docs/semantics.md``; ``femtools/data/semantics/femtools.semantics.v1.schema.json`` is the same
structure as a JSON Schema (draft 2020-12) for other tools. :func:`from_document` is the one
validator femtools uses: hand-written because it must also check index ranges against
``n_vertices``, the fixed name sets and path properties a JSON Schema cannot express, and say
which item is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..arrays import readonly_copy
from ..errors import InputError

__all__ = [
    "SCHEMA", "VERSION", "SOURCES", "INNER49", "INNER49_NAMES", "INNER49_GROUPS", "CONTOUR_NAMES",
    "CONTOUR_IBUG", "Semantics", "SemanticsError", "to_document", "from_document",
]

SCHEMA = "femtools.semantics"
VERSION = 1
SOURCES = ("synthetic", "transferred", "imported")

#: The 49 inner landmarks in iBUG order: (name, group, 1-based iBUG-68 index). The iBUG points
#: 61 and 65 (inner mouth corners) are not part of the usual 49-point set.
INNER49: tuple[tuple[str, str, int], ...] = (
    ("right_brow_outer", "brows", 18), ("right_brow_outer_mid", "brows", 19), ("right_brow_mid", "brows", 20),
    ("right_brow_inner_mid", "brows", 21), ("right_brow_inner", "brows", 22),
    ("left_brow_inner", "brows", 23), ("left_brow_inner_mid", "brows", 24), ("left_brow_mid", "brows", 25),
    ("left_brow_outer_mid", "brows", 26), ("left_brow_outer", "brows", 27),
    ("nose_bridge_top", "nose", 28), ("nose_bridge_upper", "nose", 29), ("nose_bridge_lower", "nose", 30),
    ("nose_tip", "nose", 31), ("nose_base_right_outer", "nose", 32), ("nose_base_right", "nose", 33),
    ("subnasale", "nose", 34), ("nose_base_left", "nose", 35), ("nose_base_left_outer", "nose", 36),
    ("right_eye_outer", "eyes", 37), ("right_eye_upper_outer", "eyes", 38), ("right_eye_upper_inner", "eyes", 39),
    ("right_eye_inner", "eyes", 40), ("right_eye_lower_inner", "eyes", 41), ("right_eye_lower_outer", "eyes", 42),
    ("left_eye_inner", "eyes", 43), ("left_eye_upper_inner", "eyes", 44), ("left_eye_upper_outer", "eyes", 45),
    ("left_eye_outer", "eyes", 46), ("left_eye_lower_outer", "eyes", 47), ("left_eye_lower_inner", "eyes", 48),
    ("mouth_right_corner", "mouth", 49), ("upper_lip_right_outer", "mouth", 50),
    ("upper_lip_right_peak", "mouth", 51), ("upper_lip_top", "mouth", 52), ("upper_lip_left_peak", "mouth", 53),
    ("upper_lip_left_outer", "mouth", 54), ("mouth_left_corner", "mouth", 55),
    ("lower_lip_left_outer", "mouth", 56), ("lower_lip_left", "mouth", 57), ("lower_lip_bottom", "mouth", 58),
    ("lower_lip_right", "mouth", 59), ("lower_lip_right_outer", "mouth", 60),
    ("upper_lip_inner_right", "mouth", 62), ("upper_lip_inner", "mouth", 63), ("upper_lip_inner_left", "mouth", 64),
    ("lower_lip_inner_left", "mouth", 66), ("lower_lip_inner", "mouth", 67), ("lower_lip_inner_right", "mouth", 68),
)
INNER49_NAMES = tuple(n for n, _, _ in INNER49)
INNER49_GROUPS = tuple(g for _, g, _ in INNER49)
#: Contour k (0-based) belongs to iBUG jaw point k + 1: 1 at the subject's right ear, 9 the chin.
CONTOUR_IBUG = tuple(range(1, 18))
CONTOUR_NAMES = tuple(f"contour_{i:02d}" for i in CONTOUR_IBUG)


class SemanticsError(InputError):
    """A semantics document or file is invalid (the message names the file and the item)."""


def _index_array(a, n: int, what: str) -> np.ndarray:
    arr = np.asarray(a)
    if arr.ndim != 1 or not (arr.size == 0 or np.issubdtype(arr.dtype, np.integer)):
        raise SemanticsError(what, f"expected a 1-d integer index array, got shape {arr.shape} dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    if arr.size and (arr.min() < 0 or arr.max() >= n):
        bad = int(arr[(arr < 0) | (arr >= n)][0])
        raise SemanticsError(what, f"vertex {bad} out of range for {n} vertices")
    return readonly_copy(arr)


@dataclass(frozen=True, eq=False)
class Semantics:
    """Facial semantics of one mesh, as vertex indices (arrays read-only).

    Attributes
    ----------
    n_vertices : int
        Vertex count of the mesh the indices refer to.
    upper_face : (k,) int64
        Sorted unique vertices of the upper face (no mouth, no jaw).
    landmarks : (49,) int64
        Vertex of each of :data:`INNER49`, in that order (distinct landmarks may share a vertex
        only on coarse meshes, see :func:`~femtools.semantics.carry.carry_semantics`).
    contours : tuple of 17 (k_i,) int64
        Face-contour polylines, ordered from the face front towards the back (ear or neck),
        ``k_i >= 2``, without repeated vertices; :data:`CONTOUR_NAMES` names them.
    segment_names : tuple of str
        Segment names (empty when there are no segments).
    segment_labels : (n,) int8 or None
        Segment of each vertex, -1 for none.
    segment_weights : (n, S) float64 or None
        Soft segment weights, rows summing to 1.
    source : {"synthetic", "transferred", "imported"}
    mesh : str
        What mesh the indices refer to.
    provenance : dict
        How the semantics were made (JSON-ready).
    """

    n_vertices: int
    upper_face: np.ndarray
    landmarks: np.ndarray
    contours: tuple
    segment_names: tuple = ()
    segment_labels: np.ndarray | None = None
    segment_weights: np.ndarray | None = None
    source: str = "imported"
    mesh: str = ""
    provenance: dict = field(default_factory=dict)

    def __post_init__(self):
        n = self.n_vertices
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
            raise SemanticsError("n_vertices", f"must be a positive integer, got {n!r}")
        n = int(n)
        object.__setattr__(self, "n_vertices", n)
        if self.source not in SOURCES:
            raise SemanticsError("source", f"must be one of {', '.join(SOURCES)}, got {self.source!r}")
        up = _index_array(self.upper_face, n, "upper_face")
        if up.size == 0:
            raise SemanticsError("upper_face", "is empty")
        if up.size > 1 and np.any(np.diff(up) <= 0):
            up = readonly_copy(np.unique(up))
        object.__setattr__(self, "upper_face", up)
        lm = _index_array(self.landmarks, n, "landmarks_inner49")
        if lm.size != len(INNER49):
            raise SemanticsError("landmarks_inner49", f"expected {len(INNER49)} landmarks, got {lm.size}")
        object.__setattr__(self, "landmarks", lm)
        contours = tuple(self.contours)
        if len(contours) != len(CONTOUR_NAMES):
            raise SemanticsError("contours17", f"expected {len(CONTOUR_NAMES)} contours, got {len(contours)}")
        checked = []
        for name, c in zip(CONTOUR_NAMES, contours):
            c = _index_array(c, n, name)
            if c.size < 2:
                raise SemanticsError(name, f"a contour needs at least 2 vertices, got {c.size}")
            if len(np.unique(c)) != c.size:
                raise SemanticsError(name, "repeats a vertex (a contour is a simple ordered path)")
            checked.append(c)
        object.__setattr__(self, "contours", tuple(checked))
        names = tuple(str(s) for s in self.segment_names)
        if len(set(names)) != len(names):
            raise SemanticsError("segments.names", "segment names must be unique")
        object.__setattr__(self, "segment_names", names)
        lab, w = self.segment_labels, self.segment_weights
        if (lab is not None or w is not None) and not names:
            raise SemanticsError("segments", "labels or weights given without segment names")
        if lab is not None:
            a = np.asarray(lab)
            if a.shape != (n,) or not np.issubdtype(a.dtype, np.integer):
                raise SemanticsError("segments.labels", f"expected ({n},) integers, got shape {a.shape}")
            if a.size and (a.min() < -1 or a.max() >= len(names)):
                raise SemanticsError("segments.labels", f"labels must be in -1..{len(names) - 1}")
            object.__setattr__(self, "segment_labels", readonly_copy(a, np.int8))
        if w is not None:
            a = np.asarray(w, dtype=np.float64)
            if a.shape != (n, len(names)):
                raise SemanticsError("segments.weights", f"expected ({n}, {len(names)}), got {a.shape}")
            if not np.isfinite(a).all() or a.min(initial=0.0) < -1e-9:
                raise SemanticsError("segments.weights", "weights must be finite and non-negative")
            if np.abs(a.sum(axis=1) - 1.0).max(initial=0.0) > 1e-4:
                raise SemanticsError("segments.weights", "each vertex's weights must sum to 1")
            object.__setattr__(self, "segment_weights", readonly_copy(a))
        object.__setattr__(self, "provenance", dict(self.provenance))

    @property
    def has_segments(self) -> bool:
        return bool(self.segment_names)

    def landmark(self, name: str) -> int:
        """Vertex of the inner landmark ``name``."""
        try:
            return int(self.landmarks[INNER49_NAMES.index(name)])
        except ValueError:
            raise KeyError(f"no inner landmark named {name!r}") from None

    def upper_face_mask(self) -> np.ndarray:
        """``(n,) bool``: whether each vertex is in the upper face."""
        m = np.zeros(self.n_vertices, dtype=bool)
        m[self.upper_face] = True
        return m

    def replace(self, **changes) -> "Semantics":
        """A copy with ``changes`` applied (validated again)."""
        import dataclasses

        return dataclasses.replace(self, **changes)


def to_document(sem: Semantics) -> dict:
    """The JSON-ready version-1 document of ``sem`` (see ``docs/semantics.md``)."""
    segments = None
    if sem.has_segments:
        segments = {
            "names": list(sem.segment_names),
            "labels": None if sem.segment_labels is None else sem.segment_labels.astype(int).tolist(),
            # 6 decimals keep the file a third the size and the rows summing to 1 within 1e-5
            "weights": None if sem.segment_weights is None else np.round(sem.segment_weights, 6).tolist(),
        }
    return {
        "schema": SCHEMA,
        "version": VERSION,
        "mesh": sem.mesh,
        "n_vertices": sem.n_vertices,
        "units": "mm",
        "provenance": {"source": sem.source, **{k: v for k, v in sem.provenance.items() if k != "source"}},
        "upper_face": sem.upper_face.tolist(),
        "landmarks_inner49": [{"name": nm, "group": g, "ibug": ib, "vertex": int(v)}
                              for (nm, g, ib), v in zip(INNER49, sem.landmarks)],
        "contours17": [{"name": nm, "ibug": ib, "vertices": c.tolist()}
                       for nm, ib, c in zip(CONTOUR_NAMES, CONTOUR_IBUG, sem.contours)],
        "segments": segments,
    }


# ----------------------------------------------------------------------------- validation
def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _int_list(path, value, what: str, n: int) -> list:
    if not isinstance(value, list):
        raise SemanticsError(path, f"{what} must be a list of vertex indices")
    if not all(_is_int(v) for v in value):
        bad = next(v for v in value if not _is_int(v))
        raise SemanticsError(path, f"{what}: {bad!r} is not an integer vertex index")
    out_of_range = [v for v in value if v < 0 or v >= n]
    if out_of_range:
        raise SemanticsError(path, f"{what}: vertex {out_of_range[0]} out of range for n_vertices {n}")
    return value


def from_document(doc: Any, path: Any = "semantics") -> Semantics:
    """Validate a version-1 document and return its :class:`Semantics`.

    Parameters
    ----------
    doc : dict
        Parsed JSON.
    path : str or PathLike
        Named in every error message (the file the document came from).

    Raises
    ------
    SemanticsError
        Naming ``path`` and the item: wrong schema or version, units other than mm, a missing
        field, an index out of range, a missing, unknown or duplicate name, a wrong count, a
        contour shorter than 2 vertices or repeating one, bad segment labels or weights (shape,
        range, non-finite, rows not summing to 1).
    """
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise SemanticsError(path, f'not a semantics file: "schema" must be "{SCHEMA}"')
    if doc.get("version") != VERSION:
        raise SemanticsError(path, f"unsupported semantics schema version {doc.get('version')!r}; "
                                   f"this femtools reads version {VERSION}")
    for key in ("n_vertices", "units", "provenance", "upper_face", "landmarks_inner49", "contours17"):
        if key not in doc:
            raise SemanticsError(path, f'missing field "{key}"')
    n = doc["n_vertices"]
    if not _is_int(n) or n <= 0:
        raise SemanticsError(path, f"n_vertices must be a positive integer, got {n!r}")
    if doc["units"] != "mm":
        raise SemanticsError(path, f'units must be "mm", got {doc["units"]!r}')
    prov = doc["provenance"]
    if not isinstance(prov, dict) or prov.get("source") not in SOURCES:
        raise SemanticsError(path, f"provenance.source must be one of {', '.join(SOURCES)}")
    mesh = doc.get("mesh", "")
    if not isinstance(mesh, str):
        raise SemanticsError(path, "mesh must be a string")

    upper = _int_list(path, doc["upper_face"], "upper_face", n)
    if not upper:
        raise SemanticsError(path, "upper_face is empty")
    if len(set(upper)) != len(upper):
        raise SemanticsError(path, "upper_face repeats a vertex")

    items = doc["landmarks_inner49"]
    if not isinstance(items, list):
        raise SemanticsError(path, "landmarks_inner49 must be a list")
    by_name: dict = {}
    for i, it in enumerate(items):
        if not isinstance(it, dict) or not isinstance(it.get("name"), str):
            raise SemanticsError(path, f"landmarks_inner49[{i}] must be an object with a name")
        name = it["name"]
        if name in by_name:
            raise SemanticsError(path, f"duplicate landmark name {name!r}")
        if name not in INNER49_NAMES:
            raise SemanticsError(path, f"unknown landmark name {name!r} (see docs/semantics.md for the 49 names)")
        v = it.get("vertex")
        if not _is_int(v) or not 0 <= v < n:
            raise SemanticsError(path, f"landmark {name!r}: vertex {v!r} is not an index in 0..{n - 1}")
        by_name[name] = v
    if len(items) != len(INNER49):
        raise SemanticsError(path, f"landmarks_inner49 must hold {len(INNER49)} landmarks, got {len(items)}")

    cs = doc["contours17"]
    if not isinstance(cs, list):
        raise SemanticsError(path, "contours17 must be a list")
    if len(cs) != len(CONTOUR_NAMES):
        raise SemanticsError(path, f"contours17 must hold {len(CONTOUR_NAMES)} contours, got {len(cs)}")
    contours: dict = {}
    for i, it in enumerate(cs):
        if not isinstance(it, dict) or not isinstance(it.get("name"), str):
            raise SemanticsError(path, f"contours17[{i}] must be an object with a name")
        name = it["name"]
        if name in contours:
            raise SemanticsError(path, f"duplicate contour name {name!r}")
        if name not in CONTOUR_NAMES:
            raise SemanticsError(path, f"unknown contour name {name!r} (contour_01 .. contour_17)")
        vs = _int_list(path, it.get("vertices"), f"contour {name!r}", n)
        if len(vs) < 2:
            raise SemanticsError(path, f"contour {name!r} needs at least 2 vertices, got {len(vs)}")
        if len(set(vs)) != len(vs):
            raise SemanticsError(path, f"contour {name!r} repeats a vertex (it must be a simple ordered path)")
        contours[name] = vs

    seg_names, labels, weights = (), None, None
    seg = doc.get("segments")
    if seg is not None:
        if not isinstance(seg, dict) or not isinstance(seg.get("names"), list) or not seg["names"]:
            raise SemanticsError(path, "segments must be null or an object with a non-empty names list")
        seg_names = seg["names"]
        if not all(isinstance(s, str) and s for s in seg_names):
            raise SemanticsError(path, "segments.names must be non-empty strings")
        if len(set(seg_names)) != len(seg_names):
            raise SemanticsError(path, "segments.names must be unique")
        S = len(seg_names)
        if seg.get("labels") is not None:
            labels = seg["labels"]
            if not isinstance(labels, list) or len(labels) != n or not all(_is_int(x) for x in labels):
                raise SemanticsError(path, f"segments.labels must be a list of {n} integers")
            if any(x < -1 or x >= S for x in labels):
                raise SemanticsError(path, f"segments.labels must be in -1..{S - 1} (-1: no segment)")
            labels = np.array(labels, dtype=np.int8)
        if seg.get("weights") is not None:
            w = seg["weights"]
            if (not isinstance(w, list) or len(w) != n
                    or not all(isinstance(r, list) and len(r) == S for r in w)):
                raise SemanticsError(path, f"segments.weights must be {n} rows of {S} numbers")
            try:
                weights = np.array(w, dtype=np.float64)
            except (TypeError, ValueError):
                raise SemanticsError(path, "segments.weights must hold numbers only") from None
            if not np.isfinite(weights).all():
                raise SemanticsError(path, "segments.weights holds NaN or infinite values")
            if weights.min(initial=0.0) < 0 or np.abs(weights.sum(axis=1) - 1).max(initial=0.0) > 1e-4:
                raise SemanticsError(path, "segments.weights must be non-negative with rows summing to 1")
    for k, v in prov.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise SemanticsError(path, f"provenance.{k} is not finite")
    return Semantics(
        n_vertices=n, upper_face=np.array(upper, dtype=np.int64),
        landmarks=np.array([by_name[nm] for nm in INNER49_NAMES], dtype=np.int64),
        contours=tuple(np.array(contours[nm], dtype=np.int64) for nm in CONTOUR_NAMES),
        segment_names=tuple(seg_names), segment_labels=labels, segment_weights=weights,
        source=prov["source"], mesh=mesh, provenance={k: v for k, v in prov.items() if k != "source"},
    )
