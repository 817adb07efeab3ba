"""The bilinear core's rows that a fit's terms touch, and the per-model caches of them.

A term of the one-frame fit touches a few vertices (49 landmarks, 17 contour picks, the depth
pairs' corners), so its problem contracts only their rows of the core ``(K_id, K_exp, 3n)``:

- :func:`core_subset` copies the rows of a vertex set out of the model's core;
- :class:`CoreRows` keeps the rows of a fixed vertex set vertex-major (contiguous
  ``K_id x K_exp`` slabs), so that a problem whose vertices change every round but stay inside
  the set gathers them without striding through the whole core;
- :func:`landmark_rows`, :func:`model_rows` and :func:`contour_selector` keep one such object per
  model (the landmarks' rows, every vertex's rows, the contour lines' selector with the rows of
  their one-ring), set up on first use and dropped with the model;
- :func:`fixed_contours` gives the fixed jaw vertex of each contour line (``contour_mode="fixed"``),
  registered by :func:`use_fixed_contours` for a build's levels (the full model's frontal vertex
  carried to each level) or derived from the model's own mean face;
- :func:`use_model_rows` gives :func:`model_rows` a build's precomputed rows (a pyramid level's
  ``core_rows.npy``, memory-mapped by :func:`~femtools.fitting.build.load_fit_build`), so that no
  process rebuilds them; the other sets then gather from them too (the same values).
"""

from __future__ import annotations

import functools
import weakref
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ..geometry.silhouette import GRAZING_COS

if TYPE_CHECKING:
    from .contours import ContourSelector

__all__ = ["CoreRows", "core_subset", "landmark_rows", "model_rows", "use_model_rows", "contour_selector",
           "use_fixed_contours", "fixed_contours"]


def core_subset(model, vertices: np.ndarray, *, widen_below: int = 200) -> np.ndarray:
    """The core's rows of ``vertices``, ``(K_id, K_exp, 3k)``, C-contiguous.

    Up to ``widen_below`` vertices (a landmark set) the rows are widened to float64
    (``model.core_rows``, exact arithmetic); above, they stay in the core's float32 (~1e-7
    relative, 1e-5 mm on a face): a contraction streams the rows from memory, so float32 halves
    its time (BENCHMARKS.md, "one-off measurements").
    """
    v = np.asarray(vertices, dtype=np.int64).ravel()
    if v.size <= widen_below:
        # C order: fancy indexing of the last axis may leave the copy strided, and every
        # contraction would then copy it again (measured: 3 ms of 10 per evaluation at 2K x 75 dims)
        return np.ascontiguousarray(model.core_rows(v))
    if v.min() < 0 or v.max() >= model.n_vertices:
        raise InputError("vertices", f"indices outside [0, {model.n_vertices})")
    # np.take copies the columns into a C-contiguous array ~9x faster than fancy indexing the last
    # axis (measured: 0.04 s against 0.37 s for 4000 vertices of the 50 x 25 core)
    return np.take(model.core, (3 * v[:, None] + np.arange(3)).ravel(), axis=2)


class CoreRows:
    """The core's rows of a fixed vertex set, kept vertex-major (solver object).

    A fit whose rows change every round (the contour vertices) but stay inside one set (the
    landmarks and the contour lines' one-ring) gathers them from here: contiguous
    ``K_id x K_exp`` slabs, where gathering the same rows from the model's ``(K_id, K_exp, 3n)``
    core strides through all of it (at the 2K level that gathering took as long as a whole
    landmark fit: BENCHMARKS.md, "fitting, landmarks + contours"). Stored in the core's dtype
    (float32 for a build: 7.5 MB for 500 vertices of a 50 x 25 model) and widened to float64 on
    gathering, exactly as :meth:`BilinearModel.core_rows` does.

    Parameters
    ----------
    model : BilinearModel
    vertices : (q,) int
        The vertex set, in this order (repeats dropped): a prefix of it synthesizes alone
        (:meth:`shape` ``upto``).
    """

    def __init__(self, model, vertices):
        v = np.asarray(vertices, dtype=np.int64).ravel()
        if v.size and (v.min() < 0 or v.max() >= model.n_vertices):
            raise InputError("vertices", f"indices outside [0, {model.n_vertices})")
        _, first = np.unique(v, return_index=True)
        v = v[np.sort(first)]
        self.vertices = v
        self._where = np.full(model.n_vertices, -1, dtype=np.int64)
        self._where[v] = np.arange(v.size)
        self.id_dims, self.exp_dims = model.id_dims, model.exp_dims
        every = _CACHE.get(model, {}).get("all")
        if every is not None:
            # every vertex's rows are at hand (use_model_rows): contiguous slabs, the same values
            self.slabs = every.gather(every.positions(v), dtype=model.core.dtype)
        else:
            cols = (3 * v[:, None] + np.arange(3)).ravel()
            #: (3q, K_id, K_exp): row c of vertex j at 3 * position(j) + c
            self.slabs = np.ascontiguousarray(np.moveaxis(model.core[:, :, cols], 2, 0))
        self._mu = (model.mu_alpha, model.mu_beta)

    @functools.cached_property
    def mean_shape(self) -> np.ndarray:
        """``(q, 3)`` mm: the mean shape of the set (the scale of its float32 rounding); computed on
        first use, as a build's memory-mapped rows are then read only where a fit needs them."""
        return self.shape(*self._mu)

    @classmethod
    def of_every_vertex(cls, model, slabs: np.ndarray) -> "CoreRows":
        """Every vertex's rows from ``slabs``, the model's core already vertex-major (``(3n, K_id,
        K_exp)``, the core's dtype: :func:`femtools.pyramid.artifacts.vertex_major_core`), kept as
        given (a memory map stays one: nothing is copied)."""
        shape = (3 * model.n_vertices, model.id_dims, model.exp_dims)
        if slabs.shape != shape or slabs.dtype != model.core.dtype:
            raise InputError("slabs", f"expected {model.core.dtype} {shape}, got {slabs.dtype} {slabs.shape}")
        self = cls.__new__(cls)
        self.vertices = np.arange(model.n_vertices)
        self._where = self.vertices.copy()
        self.id_dims, self.exp_dims = model.id_dims, model.exp_dims
        self.slabs = np.asarray(slabs)
        self._mu = (model.mu_alpha, model.mu_beta)
        return self

    def positions(self, vertices) -> np.ndarray | None:
        """Positions of ``vertices`` in :attr:`vertices`, or None when one is not in the set."""
        v = np.asarray(vertices, dtype=np.int64).ravel()
        if v.size and (v.min() < 0 or v.max() >= self._where.size):
            return None
        pos = self._where[v]
        return None if v.size and pos.min() < 0 else pos

    def shape(self, alpha, beta, positions=None, *, upto: int | None = None) -> np.ndarray:
        """``S`` of the set's vertices (or of ``positions`` in it, or of its first ``upto``), ``(k, 3)
        float64`` mm: one GEMV in the stored dtype (over the prefix, or the whole set: cheaper than
        gathering a subset first)."""
        w = np.multiply.outer(np.asarray(alpha, np.float64), np.asarray(beta, np.float64)).ravel()
        G = self.slabs.reshape(-1, self.id_dims * self.exp_dims)
        if upto is not None:
            G = G[:3 * upto]
        S = (G @ w.astype(G.dtype)).astype(np.float64).reshape(-1, 3)
        return S if positions is None else S[positions]

    def gather(self, positions, dtype=np.float64) -> np.ndarray:
        """The rows of ``positions``, ``(3k, K_id, K_exp)`` in ``dtype``, C order."""
        q = self.slabs.shape[0] // 3
        G = self.slabs.reshape(q, 3, self.id_dims, self.exp_dims)[positions]
        return G.reshape(-1, self.id_dims, self.exp_dims).astype(dtype, copy=False)


# ---------------------------------------------------------------------------------------- caches
#: per model, kept while the model lives: its landmarks' CoreRows, every vertex's ("all") and one
#: ContourSelector. A selector's set-up (the core rows of the lines' one-ring) costs about as much
#: as a landmark-only fit, and every vertex's rows take the core's size again in memory.
_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def landmark_rows(model, semantics) -> CoreRows:
    """The core rows of ``semantics.landmarks`` (cached per model, like :func:`contour_selector`):
    a landmark fit without contours gathers its rows there."""
    lm = np.asarray(semantics.landmarks, np.int64)
    key = ("landmarks", hash(lm.tobytes()))
    per_model = _CACHE.setdefault(model, {})
    if key not in per_model:
        for k in [k for k in per_model if k[0] == "landmarks"]:
            del per_model[k]
        per_model[key] = CoreRows(model, lm)
    return per_model[key]


def model_rows(model) -> CoreRows:
    """The core rows of every vertex of ``model``, vertex-major (cached per model while it lives):
    a depth fit gathers the rows of its pairs there, where gathering them from the model's
    ``(K_id, K_exp, 3n)`` core strides through all of it (BENCHMARKS.md, fit section: the set-up
    once per model against the time it saves in every association round)."""
    per_model = _CACHE.setdefault(model, {})
    if "all" not in per_model:
        per_model["all"] = CoreRows(model, np.arange(model.n_vertices))
    return per_model["all"]


def use_model_rows(model, slabs: np.ndarray) -> CoreRows:
    """Make ``slabs`` (every vertex's rows of ``model``, vertex-major: a build's ``core_rows.npy``)
    what :func:`model_rows` returns for ``model`` while it lives (:meth:`CoreRows.of_every_vertex`);
    the landmark and contour sets made after it gather their rows from it."""
    rows = CoreRows.of_every_vertex(model, slabs)
    _CACHE.setdefault(model, {})["all"] = rows
    return rows


def contour_selector(model, semantics, grazing_cos: float = GRAZING_COS) -> ContourSelector:
    """The :class:`~femtools.fitting.contours.ContourSelector` of ``model`` and
    ``semantics.contours``, with the landmarks' rows in its :attr:`~ContourSelector.core_rows`
    (cached per model: one set of contours at a time)."""
    # imported here: the selector is built on CoreRows, so contours imports this module
    from .contours import ContourSelector

    lines = [np.asarray(c, np.int64) for c in semantics.contours]
    lm = np.asarray(semantics.landmarks, np.int64)
    key = ("contours", tuple(len(c) for c in lines), hash(np.concatenate(lines + [lm]).tobytes()), float(grazing_cos))
    per_model = _CACHE.setdefault(model, {})
    if key not in per_model:
        for k in [k for k in per_model if k[0] == "contours"]:
            del per_model[k]  # one set of contours per model in practice; do not grow (model_rows' "all" stays)
        per_model[key] = ContourSelector(model, lines, grazing_cos=grazing_cos, extra_vertices=lm)
    return per_model[key]


def use_fixed_contours(model, vertices) -> np.ndarray:
    """Make ``vertices`` (one per contour line of ``model``, -1 none) what :func:`fixed_contours`
    returns for ``model`` while it lives: :func:`~femtools.fitting.build.load_fit_build` registers
    the full model's frontal vertices carried to each level, so every level (and
    ``femtools synth-frames``) puts a line's fixed point at the same place on the face."""
    v = np.asarray(vertices, np.int64).ravel()
    if v.size and (v.min() < -1 or v.max() >= model.n_vertices):
        raise InputError("vertices", f"indices outside [-1, {model.n_vertices})")
    _CACHE.setdefault(model, {})["fixed_contours"] = v
    return v


def fixed_contours(model, semantics, grazing_cos: float = GRAZING_COS) -> np.ndarray:
    """The fixed vertex of each of ``semantics.contours`` on ``model`` ``(n_lines,) int64`` (-1: none):
    what :func:`use_fixed_contours` registered, else
    :func:`~femtools.geometry.silhouette.frontal_contour_vertices` of the model's mean face (a
    model without a build, the full model being itself), cached per model."""
    from ..geometry.silhouette import frontal_contour_vertices

    per_model = _CACHE.setdefault(model, {})
    if "fixed_contours" not in per_model:
        V = model.synthesize(model.mu_alpha, model.mu_beta)
        per_model["fixed_contours"] = frontal_contour_vertices(V, model.faces, semantics.contours,
                                                               grazing_cos=grazing_cos)
    return per_model["fixed_contours"]
