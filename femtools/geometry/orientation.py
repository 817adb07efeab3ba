"""Which way a face mesh's polygons are wound: outward (CCW seen from outside) or inward.

femtools' convention is counter-clockwise seen from outside, so normals point out of the head
and, on the front of a face, towards +z (:mod:`femtools.conventions`). A donor wound the other
way registers badly and silently: its normals oppose the model's, so the normal-angle
rejection of the dense steps throws most pairs away. The readers of BFM 2009, BFM 2017 and
FaceWarehouse check the winding once on load with :func:`orient_outward`, and reverse it (with
an :class:`OrientationWarning` naming the file) when it is inward.

Two measures, each in [-1, 1] and changing sign with the winding:

* ``volume``: the signed volume about the surface's centroid, normalised:
  ``sum_f (g_f - c) . N_f / sum_f |g_f - c| |N_f|`` (``g_f`` triangle centroid, ``N_f`` its area
  vector). It is the signed volume of a closed mesh and stays decisive for a head open at the
  neck, but tends to 0 on a nearly flat patch.
* ``forward``: the mean area-weighted normal against the face's forward axis +z,
  ``sum_f N_f . z / sum_f |N_f|``. Decisive on a face mask or a flat patch, about 0 on a whole
  head (its vector area is only that of its openings).

A face is convex towards the front, so the two agree in sign there; the more decisive one
(larger magnitude) decides, and below :data:`UNDECIDED` both are taken as undetermined and the
winding is kept. Both assume a coherent winding (neighbours run their shared edge in opposite
directions); a mesh with some faces wound against the others, which no global reversal can
mend, is made coherent first (:func:`incoherent_faces`).
"""

from __future__ import annotations

import contextlib
import warnings
from dataclasses import dataclass
from typing import Iterator

import numpy as np

__all__ = ["OrientationWarning", "Orientation", "Oriented", "face_orientation", "reverse_faces", "orient_outward",
           "incoherent_faces", "orientation_warnings", "UNDECIDED"]

#: Below this magnitude of both measures the winding is undetermined (kept as it is).
UNDECIDED = 0.02


class OrientationWarning(UserWarning):
    """A mesh was read with inward-facing polygons and its winding was reversed."""


@dataclass(frozen=True)
class Orientation:
    """How a mesh's winding was judged.

    Attributes
    ----------
    outward : bool or None
        True: counter-clockwise seen from outside (femtools' convention); False: inward; None:
        undetermined (both measures below :data:`UNDECIDED`).
    volume : float
        Normalised signed volume about the centroid, in [-1, 1].
    forward : float
        Mean area-weighted normal against +z, in [-1, 1].
    method : str
        The measure that decided (``"volume"`` or ``"forward"``), or ``"undetermined"``.
    """

    outward: bool | None
    volume: float
    forward: float
    method: str

    @property
    def score(self) -> float:
        """The deciding measure's value (positive: outward)."""
        return self.forward if self.method == "forward" else self.volume

    def describe(self) -> str:
        """One phrase for messages: ``signed volume -0.62`` / ``mean normal . +z -0.81``."""
        if self.method == "forward":
            return f"mean normal . +z {self.forward:+.2f}"
        if self.method == "volume":
            return f"signed volume about the centroid {self.volume:+.2f}"
        return f"undetermined: signed volume {self.volume:+.2f}, mean normal . +z {self.forward:+.2f}"

    def to_dict(self) -> dict:
        """JSON-ready record (kept in a loader's ``source``)."""
        return {"outward": self.outward, "volume": round(self.volume, 4), "forward": round(self.forward, 4),
                "method": self.method}


@dataclass(frozen=True)
class Oriented:
    """What :func:`orient_outward` returns.

    Attributes
    ----------
    faces : polygons
        The faces, wound coherently and outward (same layout as given).
    faces_uv : polygons or None
        The uv faces, reversed with them (corner ``k`` still matches corner ``k``).
    flipped : bool
        Whether the whole mesh was reversed (it faced inward).
    orientation : Orientation
        As judged on the coherently wound faces, before the whole mesh was reversed.
    reoriented : int
        Faces reversed first to agree with their neighbours (0 when the winding was coherent).
    """

    faces: object
    faces_uv: object
    flipped: bool
    orientation: Orientation
    reoriented: int = 0

    def to_dict(self) -> dict:
        """JSON-ready record for a loader's ``source["orientation"]``."""
        return {**self.orientation.to_dict(), "flipped": self.flipped, "reoriented_faces": self.reoriented}


def _directed_edges(faces) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(face, u, v)`` of every polygon edge, running ``u -> v`` in the polygon's corner order."""
    if isinstance(faces, np.ndarray) and faces.ndim == 2:
        F = np.asarray(faces, dtype=np.int64)
        return (np.repeat(np.arange(len(F)), F.shape[1]), F.ravel(), np.roll(F, -1, axis=1).ravel())
    polys = [np.asarray(f, dtype=np.int64).ravel() for f in faces]
    if not polys:
        return (np.zeros(0, np.int64),) * 3
    return (np.repeat(np.arange(len(polys)), [len(q) for q in polys]), np.concatenate(polys),
            np.concatenate([np.roll(q, -1) for q in polys]))


def _face_pairs(faces, n_vertices: int):
    """Faces meeting at a manifold edge (two faces), and whether they run it the same way
    (``same``: they disagree, one of them is wound against the other)."""
    fid, u, v = _directed_edges(faces)
    key = np.minimum(u, v) * np.int64(n_vertices) + np.maximum(u, v)
    order = np.argsort(key, kind="stable")
    _, start, counts = np.unique(key[order], return_index=True, return_counts=True)
    two = start[counts == 2]
    a, b = order[two], order[two + 1]
    keep = fid[a] != fid[b]
    a, b = a[keep], b[keep]
    return fid[a], fid[b], u[a] == u[b]


def incoherent_faces(faces, n_vertices: int) -> np.ndarray:
    """Which faces to reverse so that every face agrees with its neighbours, ``(m,) bool``.

    Two faces agree when they run their shared edge in opposite directions. In each connected
    piece (across manifold edges) the faces are brought to one winding by a breadth-first walk,
    and the smaller of its two sides is the one reversed. All False when the winding is coherent
    (the usual case, found without building any graph).
    """
    fa, fb, same = _face_pairs(faces, n_vertices)
    m = len(faces)
    flip = np.zeros(m, dtype=bool)
    if not same.any():
        return flip
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    G = coo_matrix((np.ones(len(fa)), (fa, fb)), shape=(m, m)).tocsr()
    pair = np.minimum(fa, fb) * np.int64(m) + np.maximum(fa, fb)
    by_pair = np.argsort(pair)
    n_comp, label = connected_components(G, directed=False)
    for c in range(n_comp):
        seed = int(np.flatnonzero(label == c)[0])
        walk, pred = breadth_first_order(G, seed, directed=False, return_predecessors=True)
        child = walk[1:]
        parent = pred[child]
        k = np.minimum(parent, child) * np.int64(m) + np.maximum(parent, child)
        disagree = same[by_pair[np.searchsorted(pair, k, sorter=by_pair)]].tolist()
        state = {seed: False}
        for node, up, d in zip(child.tolist(), parent.tolist(), disagree):
            state[node] = state[up] ^ d
        flip[walk] = [state[f] for f in walk.tolist()]
        if 2 * int(flip[walk].sum()) > len(walk):
            flip[walk] = ~flip[walk]
    return flip


def _reverse_some(faces, which: np.ndarray):
    """``faces`` with the polygons where ``which`` holds reversed (:func:`reverse_faces`)."""
    if isinstance(faces, np.ndarray) and faces.ndim == 2:
        out = np.array(faces, copy=True)
        out[which] = reverse_faces(out[which])
        return out
    out = [reverse_faces([f])[0] if w else f for f, w in zip(faces, which)]
    return tuple(out) if isinstance(faces, tuple) else out


def _fan(faces) -> np.ndarray:
    """Triangles ``(p0, p_i, p_i+1)`` of polygons: enough for area vectors and centroids."""
    if isinstance(faces, np.ndarray) and faces.ndim == 2:
        blocks = [np.asarray(faces, dtype=np.int64)]
    else:
        polys = [np.asarray(f, dtype=np.int64).ravel() for f in faces]
        sizes = np.array([len(p) for p in polys], dtype=np.int64)
        blocks = [np.stack([polys[i] for i in np.flatnonzero(sizes == k)]) for k in np.unique(sizes)]
    tris = [np.stack([b[:, 0], b[:, i], b[:, i + 1]], axis=1) for b in blocks for i in range(1, b.shape[1] - 1)]
    return np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64)


def face_orientation(V: np.ndarray, faces) -> Orientation:
    """Judge the winding of a face mesh (see the module docstring for the two measures).

    Parameters
    ----------
    V : (n, 3) float, mm
        Vertices, +z out of the face.
    faces : (m, k) int array or sequence of int arrays
        0-based polygons (triangles, quads or mixed).

    Returns
    -------
    Orientation
    """
    V = np.asarray(V, dtype=np.float64)
    T = _fan(faces)
    if len(T) == 0:
        return Orientation(None, 0.0, 0.0, "undetermined")
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    N = np.cross(b - a, c - a)  # twice the area vector
    area = np.linalg.norm(N, axis=1)
    total = float(area.sum())
    if not np.isfinite(total) or total <= 0.0:
        return Orientation(None, 0.0, 0.0, "undetermined")
    g = (a + b + c) / 3.0
    r = g - (area @ g) / total  # from the area-weighted centroid
    denom = float(np.linalg.norm(r, axis=1) @ area)
    volume = float(np.einsum("ij,ij->", r, N) / denom) if denom > 0 else 0.0
    forward = float(N[:, 2].sum() / total)
    method = "volume" if abs(volume) >= abs(forward) else "forward"
    score = volume if method == "volume" else forward
    if abs(score) < UNDECIDED:
        return Orientation(None, volume, forward, "undetermined")
    return Orientation(bool(score > 0), volume, forward, method)


def reverse_faces(faces):
    """The same polygons wound the other way, first corner kept: ``(p0, p_k-1, ..., p1)``.

    For triangles that is ``(a, c, b)``; applying it twice gives the faces back exactly.
    """
    if isinstance(faces, np.ndarray) and faces.ndim == 2:
        return np.concatenate([faces[:, :1], faces[:, :0:-1]], axis=1)
    out = [np.concatenate([np.asarray(f)[:1], np.asarray(f)[:0:-1]]) for f in faces]
    return tuple(out) if isinstance(faces, tuple) else out


def orient_outward(V: np.ndarray, faces, *, name: str, faces_uv=None, what: str = "polygons") -> Oriented:
    """Faces wound coherently and outward (femtools' CCW), with a warning naming ``name`` for each fix.

    The one check of every mesh reader (BFM 2009 ``.mat``, BFM 2017 ``.h5``, FaceWarehouse).
    First the faces wound against their neighbours, if any, are reversed
    (:func:`incoherent_faces`); then the whole mesh is reversed when it faces inward
    (:func:`face_orientation`). Vertex order is never touched; an undetermined winding is kept.

    Parameters
    ----------
    V : (n, 3) float, mm
    faces : (m, k) int array or sequence of int arrays
    name : str
        The file the mesh came from (named in the warning).
    faces_uv : same layout as ``faces``, optional
        Reversed together with ``faces``.
    what : str
        What the faces are called in the warning (``"triangles"``, ``"quads"``).

    Returns
    -------
    Oriented

    Warns
    -----
    OrientationWarning
        When some faces were wound against their neighbours, and when the faces were inward:
        each is reversed.
    """
    n = len(V)
    odd = incoherent_faces(faces, n)
    k = int(odd.sum())
    if k:
        faces = _reverse_some(faces, odd)
        faces_uv = None if faces_uv is None else _reverse_some(faces_uv, odd)
        left = int(_face_pairs(faces, n)[2].sum())
        warnings.warn(OrientationWarning(
            f"{name}: {k} of {len(odd)} {what} are wound against their neighbours (an inconsistent winding): "
            "reversed to agree with them" + (f"; {left} edges still join faces wound opposite ways (a non-orientable "
                                             "patch)" if left else "")), stacklevel=2)
    o = face_orientation(V, faces)
    if o.outward is not False:
        return Oriented(faces, faces_uv, False, o, k)
    warnings.warn(OrientationWarning(
        f"{name}: the {what} face inward ({o.describe()}): reversed to face outward (counter-clockwise seen "
        "from outside, femtools' convention)"), stacklevel=2)
    return Oriented(reverse_faces(faces), None if faces_uv is None else reverse_faces(faces_uv), True, o, k)


@contextlib.contextmanager
def orientation_warnings() -> Iterator[list]:
    """Collect the :class:`OrientationWarning` messages raised inside, for a stage's warnings.

    A stage reading a mesh wraps the read in it and adds the messages to ``run.warnings``, so
    the CLI prints them as ``stage: warning: ...`` and the stage's record keeps them. Every other
    warning is passed on as if it had not been caught.

    Yields
    ------
    list of str
        Filled when the block ends.
    """
    found: list = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", OrientationWarning)
        yield found
    for w in caught:
        if issubclass(w.category, OrientationWarning):
            found.append(str(w.message))
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
