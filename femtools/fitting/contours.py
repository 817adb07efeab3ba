"""The contour term's picks: the silhouette vertex on each of the 17 face-contour lines, from
the model's parameters (paper II-C, III-A).

The rule itself, and :func:`~femtools.geometry.silhouette.silhouette_vertices` on a posed mesh,
are in :mod:`femtools.geometry.silhouette`.

For fitting, :class:`ContourSelector` applies the same rule from the model's parameters alone:
it keeps the core rows of the contour-line vertices and of their one-ring (the corners of the
triangles around them, which the area-weighted normals need; 455 of the 2K level's 2000
vertices) in a :class:`~.core_rows.CoreRows`, so a re-selection contracts those rows instead of
synthesizing the mesh, and the fit's problems gather their rows (landmarks, picks) there. Its
``"backface"`` visibility replaces the ray cast where no renderer is at hand: a line vertex is
seen when one of its triangles faces the camera (so the vertices just past the outline, which a
grazing ray still reaches, count as the renderer counts them) and so does every vertex before
it along its line (past a line's first hidden vertex, what faces the camera again, behind the
ear or the jaw, is occluded). At the truth 94-98% of its picks are the ray cast's (the rest a
vertex along the line); the vertex-normal test ``d_i < 0`` alone agreed on 87-90%.
The detected side of the term: :func:`contour_landmarks` (a frame's 17 contour points) and
:func:`image_contour_normals` (the unit normal of the detected image contour at each of them,
the direction of the point-to-line residual of :class:`femtools.fitting.energies.FrameProblem`).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..geometry.silhouette import GRAZING_COS, grazing_cosines, pad_lines, pick, pick_rows
from .core_rows import CoreRows

__all__ = ["VISIBILITY", "contour_landmarks", "image_contour_normals", "resolve_contour_mode", "with_contour_mode",
           "ContourSelector"]

#: visibility tests of :meth:`ContourSelector.select`
VISIBILITY = ("raycast", "backface")

# ---------------------------------------------------------------------------------------- fitting
def contour_landmarks(frame) -> np.ndarray:
    """The frame's 17 contour landmarks ``(17, 2)`` px in the order of the semantics' contours
    (iBUG jaw 1-17), NaN rows missing; all NaN when the frame has no landmarks or a scheme
    without them (``facewarehouse74``), so a fit then simply has no contour term."""
    from ..rgbd.landmarks2d import ibug68_to_inner49_contour17

    if frame.landmarks is None:
        return np.full((17, 2), np.nan)
    if frame.landmark_scheme == "inner49_contour17":
        return np.array(frame.landmarks[49:66], dtype=np.float64)
    if frame.landmark_scheme == "ibug68":
        return ibug68_to_inner49_contour17(frame.landmarks)[49:]
    return np.full((17, 2), np.nan)


def resolve_contour_mode(mode: str, frame) -> str:
    """``"silhouette"`` or ``"fixed"``: ``mode`` itself, or for ``"auto"`` what the frame's landmark
    file declares (``frame.landmark_contour``), else ``"silhouette"``: a file that does not say
    (every ``.pts``, a CSV or JSON made before the field) is taken as a 2-D detector's, the
    300-W convention, as femtools fitted all landmarks before the field existed."""
    if mode not in ("auto", "silhouette", "fixed"):
        raise InputError("contour_mode", f"must be auto, silhouette or fixed, got {mode!r}")
    if mode != "auto":
        return mode
    return getattr(frame, "landmark_contour", None) or "silhouette"


def with_contour_mode(terms, frame):
    """``terms`` (a :class:`~femtools.fitting.energies.FrameTermsOptions`) with its ``contour_mode``
    resolved for ``frame`` (:func:`resolve_contour_mode`): what the problems built on it see."""
    from dataclasses import replace

    mode = resolve_contour_mode(terms.contour_mode, frame)
    return terms if mode == terms.contour_mode else replace(terms, contour_mode=mode)


def image_contour_normals(U: np.ndarray) -> np.ndarray:
    """Unit normals of the detected image contour at each of its points.

    The tangent at point ``i`` is the chord between its valid neighbours ``u_{i-1}`` and
    ``u_{i+1}``, one-sided (``u_{i+1} - u_i`` or ``u_i - u_{i-1}``) at an end of the polyline or
    next to a missing point; the normal is the tangent turned by 90 degrees (its sign does not
    matter to a squared residual).

    Parameters
    ----------
    U : (k, 2) float64, px
        The contour points in order (17 for the jaw), NaN rows missing.

    Returns
    -------
    (k, 2) float64
        Unit normals; NaN where the point is missing, has no valid neighbour, or coincides with
        both neighbours.
    """
    U = np.asarray(U, dtype=np.float64)
    if U.ndim != 2 or U.shape[1] != 2:
        raise InputError("contour landmarks", f"expected (k, 2) points, got shape {U.shape}")
    ok = np.isfinite(U).all(axis=1)
    k = len(U)
    i = np.arange(k)
    ok_prev = np.concatenate([[False], ok[:-1]])
    ok_next = np.concatenate([ok[1:], [False]])
    prev = np.where(ok_prev, i - 1, i)
    nxt = np.where(ok_next, i + 1, i)
    T = U[nxt] - U[prev]
    length = np.hypot(T[:, 0], T[:, 1])
    good = ok & (prev != nxt) & (length > 0)
    N = np.full((k, 2), np.nan)
    N[good] = np.column_stack([-T[good, 1], T[good, 0]]) / length[good, None]
    return N


class ContourSelector:
    """The silhouette vertex of each contour line from the model's parameters (solver object).

    Set up once per model level and contours: the contour-line vertices, the triangles around
    them, their one-ring and its core rows. :meth:`select` then synthesizes only the ring
    (one GEMV of ``K_id K_exp x 3 n_ring``, a fraction of the time the whole mesh takes:
    BENCHMARKS.md, "fitting, landmarks + contours"), forms the area-weighted vertex normals of
    the line vertices (the renderer's, as ``femtools synth-frames`` uses) and applies
    :func:`silhouette_vertices`' rule.

    Parameters
    ----------
    model : BilinearModel
        The full model or a level's.
    contours : sequence of (k_i,) int arrays
        ``Semantics.contours`` of ``model``'s vertices.
    grazing_cos : float
        The rule's near-grazing threshold (:data:`GRAZING_COS`, as ``femtools synth-frames``).
    extra_vertices : (k,) int or None
        More vertices whose core rows :attr:`core_rows` keeps (a fit's landmarks), so that a
        :class:`~femtools.fitting.energies.FrameProblem` on them and the picks gathers its rows there.

    Attributes
    ----------
    line_vertices : (q,) int64
        Model vertices of all lines (sorted, unique).
    ring : (r,) int64
        ``line_vertices`` and their neighbours (sorted): the rows :meth:`select` synthesizes.
    core_rows : CoreRows
        The core rows of ``ring`` and ``extra_vertices``.
    """

    def __init__(self, model, contours, *, grazing_cos: float = GRAZING_COS, extra_vertices=None):
        from scipy.sparse import csr_matrix

        if not 0.0 < float(grazing_cos) < 1.0:
            raise InputError("grazing_cos", f"must be in (0, 1), got {grazing_cos}")
        n = model.n_vertices
        lines = []
        for k, line in enumerate(contours):
            idx = np.asarray(line)
            if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer) or \
                    (idx.size and (idx.min() < 0 or idx.max() >= n)):
                raise InputError(f"contours[{k}]", f"expected a 1-d array of vertex indices below {n}")
            lines.append(idx.astype(np.int64))
        self.grazing_cos = float(grazing_cos)
        self.n_vertices = n
        self.line_vertices = np.unique(np.concatenate(lines)) if lines else np.zeros(0, np.int64)
        F = np.asarray(model.faces, dtype=np.int64)
        around = F[np.isin(F, self.line_vertices).any(axis=1)]
        self.ring = np.unique(np.concatenate([around.ravel(), self.line_vertices]))
        self._F = np.searchsorted(self.ring, around)                     # triangles in ring indices
        self._line_in_ring = np.searchsorted(self.ring, self.line_vertices)
        self._lines = pad_lines([np.searchsorted(self.line_vertices, ln) for ln in lines])  # into line_vertices
        # incidence of the line vertices in their triangles: the area-weighted normal is inc @ C
        q, m = self.line_vertices.size, len(around)
        pos = np.searchsorted(self.line_vertices, around.ravel())
        hit = (pos < q) & (self.line_vertices[np.minimum(pos, q - 1)] == around.ravel())
        self._inc = csr_matrix((np.ones(int(hit.sum())), (pos[hit], np.repeat(np.arange(m), 3)[hit])), shape=(q, m))
        extra = np.zeros(0, np.int64) if extra_vertices is None else np.asarray(extra_vertices, np.int64).ravel()
        #: the core rows of the ring (and of ``extra_vertices``), in the core's dtype: float32 for a
        #: build, whose 1e-5 mm rounding is far below what moves a pick
        # the ring first: a pick synthesizes that prefix alone
        self.core_rows = CoreRows(model, np.concatenate([self.ring, extra]))

    @property
    def n_lines(self) -> int:
        return int(self._lines.shape[0]) if self.line_vertices.size else 0

    def on_lines(self, picks) -> bool:
        """Whether ``picks`` ``(n_lines,)`` holds, per line, one of its own vertices or -1 (picks
        of this model and contours, e.g. a previous fit's)."""
        p = np.asarray(picks)
        if p.shape != (self.n_lines,) or not np.issubdtype(p.dtype, np.integer):
            return False
        pad = self._lines
        mine = np.where(pad >= 0, self.line_vertices[np.maximum(pad, 0)], -2)
        return bool(((mine == p[:, None]).any(axis=1) | (p == -1)).all())

    def ring_shape(self, alpha: np.ndarray, beta: np.ndarray) -> np.ndarray:
        """``S`` of :attr:`ring`, ``(r, 3) float64`` mm, model frame."""
        return self.core_rows.shape(alpha, beta, upto=self.ring.size)

    def line_geometry(self, alpha, beta, R, t, *, V: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame positions ``(q, 3)`` mm and unit normals ``(q, 3)`` of :attr:`line_vertices`.

        ``V`` (``(n, 3)`` model-frame vertices of the whole mesh), when the caller has them,
        replaces the ring's synthesis.
        """
        S = self.ring_shape(alpha, beta) if V is None else np.asarray(V, np.float64)[self.ring]
        X = S @ np.asarray(R, np.float64).T + np.asarray(t, np.float64)
        P0 = X[self._F[:, 0]]
        e1, e2 = X[self._F[:, 1]] - P0, X[self._F[:, 2]] - P0
        C = np.empty_like(e1)  # e1 x e2 (conventions.face_normals; np.cross costs 3x more here)
        C[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
        C[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
        C[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        N = self._inc @ C   # |C| = 2 area: the sum weights by area
        length = np.sqrt(np.einsum("ij,ij->i", N, N))
        N /= np.where(length > 0, length, 1.0)[:, None]
        self._front = np.einsum("ij,ij->i", C, P0) < 0.0
        return X[self._line_in_ring], N

    def select(self, alpha, beta, R, t, *, visibility: str = "backface", visible: np.ndarray | None = None,
               V: np.ndarray | None = None) -> np.ndarray:
        """The picked vertex of each line at the parameters (model indices, -1 where none).

        Parameters
        ----------
        alpha : (K_id,) float64
        beta : (K_exp,) float64
        R : (3, 3) float64
            Model-to-camera rotation.
        t : (3,) float64, mm
        visibility : {"backface", "raycast"}
            ``"backface"``: a line vertex is visible when it faces the camera (``d < 0``);
            ``"raycast"``: ``visible`` gives it (the renderer's per-vertex visibility).
        visible : (n,) bool or None
            :meth:`femtools.geometry.raycast.Renderer.visible_vertices` of the posed model in
            the camera of the landmarks; required with ``"raycast"``.
        V : (n, 3) float64 or None
            The whole mesh at ``alpha, beta`` (model frame), when already synthesized.

        Returns
        -------
        (n_lines,) int64
        """
        if visibility not in VISIBILITY:
            raise InputError("visibility", f"must be one of {', '.join(VISIBILITY)}, got {visibility!r}")
        X, N = self.line_geometry(alpha, beta, R, t, V=V)
        d = grazing_cosines(X, N)
        if visibility == "raycast":
            vis = np.asarray(visible)
            if visible is None or vis.shape != (self.n_vertices,) or vis.dtype != bool:
                raise InputError("visible", f"raycast visibility needs ({self.n_vertices},) bool per vertex")
            vis = vis[self.line_vertices]
            local = pick(d, vis, self._lines, self.grazing_cos)
        else:
            # seen from the camera: a triangle around the vertex faces it, and so does every vertex
            # before it along the line (a line runs from the face front backwards: past its first
            # hidden vertex, what faces the camera again, behind the ear or the jaw, is occluded)
            facing = (self._inc @ self._front.astype(np.float64)) > 0
            valid = self._lines >= 0
            idx = np.where(valid, self._lines, 0)
            run = np.cumprod(facing[idx] | ~valid, axis=1).astype(bool) & valid
            local = pick_rows(d[idx], run, self._lines, self.grazing_cos)
        return np.where(local >= 0, self.line_vertices[np.maximum(local, 0)], -1)
