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
winding is kept.
"""

from __future__ import annotations

import contextlib
import warnings
from dataclasses import dataclass
from typing import Iterator

import numpy as np

__all__ = ["OrientationWarning", "Orientation", "Oriented", "face_orientation", "reverse_faces", "orient_outward",
           "orientation_warnings", "UNDECIDED"]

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
        The faces, reversed when they were inward (same layout as given).
    faces_uv : polygons or None
        The uv faces, reversed with them (corner ``k`` still matches corner ``k``).
    flipped : bool
    orientation : Orientation
        As judged on the faces given (before any reversal).
    """

    faces: object
    faces_uv: object
    flipped: bool
    orientation: Orientation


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
    """Faces wound outward (femtools' CCW): reversed, with a warning naming ``name``, when inward.

    The one check of every mesh reader (BFM 2009 ``.mat``, BFM 2017 ``.h5``, FaceWarehouse).
    Vertex order is never touched; an undetermined winding is kept as it is.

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
        When the faces were inward and have been reversed.
    """
    o = face_orientation(V, faces)
    if o.outward is not False:
        return Oriented(faces, faces_uv, False, o)
    warnings.warn(OrientationWarning(
        f"{name}: the {what} face inward ({o.describe()}): reversed to face outward (counter-clockwise seen "
        "from outside, femtools' convention)"), stacklevel=2)
    return Oriented(reverse_faces(faces), None if faces_uv is None else reverse_faces(faces_uv), True, o)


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
