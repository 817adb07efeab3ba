"""The donor's segmentation on the bilinear model: binary labels and smooth weights (paper Fig. 5).

Binary labels: each model vertex takes the label of its nearest donor vertex (``"nearest"``,
the paper's correspondence) or the label carrying the largest barycentric weight among the
corners of its closest donor triangle (``"face"``, a weighted majority vote).

Weights: the donor's one-hot labels interpolated through the map, then smoothed by a few
implicit heat-diffusion steps on the model mesh, ``(M - t L) u_{k+1} = M u_k`` with libigl's
cotangent Laplacian ``L`` and Voronoi mass matrix ``M`` (one sparse factorisation reused for
every step and segment), then normalised so each vertex's weights sum to 1. The implicit
scheme is unconditionally stable, the cotangent weights make the blur follow surface distance
rather than mesh density, and open boundaries (eyes, mouth, neck) get the natural zero-flux
condition, so nothing leaks across a hole.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import InputError
from .correspondence import CorrespondenceMap

__all__ = ["SegmentTransfer", "transfer_segments", "heat_smooth", "LABEL_RULES", "NO_SEGMENT"]

LABEL_RULES = ("face", "nearest")
#: label of a vertex whose correspondent carries no donor segment
NO_SEGMENT = -1


@dataclass(frozen=True, eq=False)
class SegmentTransfer:
    """Segments on the model's vertices.

    Attributes
    ----------
    labels : (n,) int8
        Segment index per vertex (into ``names``), ``-1`` where the donor has none.
    weights : (n, S) float64
        Smooth segment weights, each row summing to 1 (a row is 0 only if no segment reaches
        that vertex's connected component).
    names : tuple of str
        Segment names, ``S`` of them.
    """

    labels: np.ndarray
    weights: np.ndarray
    names: tuple

    def __iter__(self):
        # ``labels, weights = transfer_segments(...)``, as in the architecture contract.
        return iter((self.labels, self.weights))


def _donor_segments(donor) -> tuple[np.ndarray, tuple]:
    name = str(donor.source.get("path", "donor"))
    if donor.segments is None:
        raise InputError(name, "donor has no segmentation (BFM 2009 'segbin' or the 2017 segment masks); "
                         "segments cannot be transferred")
    names = tuple(donor.segment_names)
    seg = np.asarray(donor.segments, dtype=np.int64)
    S = max(len(names), int(seg.max()) + 1 if seg.size else 0)
    if S == 0:
        raise InputError(name, "donor segmentation has no segments")
    if len(names) < S:
        names = names + tuple(f"segment_{i}" for i in range(len(names), S))
    return seg, names


def heat_smooth(V, F, values, *, steps: int = 3, time: float = 2.0) -> np.ndarray:
    """Implicit heat diffusion of per-vertex ``values`` on a triangle mesh.

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64
    values : (n, c) float
    steps : int
        Number of backward-Euler steps (0: no smoothing).
    time : float
        Diffusion time per step in units of the squared mean edge length, so the blur is
        about ``sqrt(2 * steps * time)`` edges wide whatever the mesh scale.

    Returns
    -------
    (n, c) float64
        Vertices no face uses keep their values.
    """
    import igl
    import scipy.sparse as sp
    from scipy.sparse.linalg import factorized

    u = np.array(values, dtype=np.float64, copy=True)
    if steps < 0 or not time >= 0:
        raise InputError("heat_smooth", f"steps must be >= 0 and time >= 0, got {steps} and {time}")
    if steps == 0 or time == 0 or len(F) == 0:
        return u
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    h = float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean())
    L = igl.cotmatrix(V, F)
    M = igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI)
    m = np.asarray(M.diagonal()).copy()
    lonely = m <= 0  # unreferenced vertices: an identity row keeps the system non-singular
    m[lonely] = 1.0
    Md = sp.diags(m)
    A = (Md - (time * h * h) * L).tocsc()
    solve = factorized(A)
    for _ in range(int(steps)):
        u = np.column_stack([solve(m * u[:, j]) for j in range(u.shape[1])])
    return u


def transfer_segments(cmap: CorrespondenceMap, donor, V, F, *, label_rule: Literal["face", "nearest"] = "face",
                      smoothing_steps: int = 3, smoothing_time: float = 2.0) -> SegmentTransfer:
    """Transfer the donor's segments to the model: binary labels and smooth weights (Fig. 5).

    Parameters
    ----------
    cmap : CorrespondenceMap
        Model -> donor map.
    donor : femtools.datasets.bfm.DonorModel
        Must carry ``segments (n_donor,)`` and ``segment_names``.
    V : (n, 3) float64, mm
        Model mesh the weights are smoothed on (the registered mesh).
    F : (m, 3) int64
        Model triangles.
    label_rule : {"face", "nearest"}
        Binary label from the closest triangle's corners (largest barycentric weight per
        label) or from the nearest donor vertex.
    smoothing_steps, smoothing_time
        Heat-diffusion steps and time per step (squared mean edge lengths); see
        :func:`heat_smooth`.

    Returns
    -------
    SegmentTransfer

    Raises
    ------
    InputError
        Donor without segments, a donor of another vertex count than the map, ``V`` of another
        size than the map.
    """
    from ..mesh.validate import validate_mesh

    if label_rule not in LABEL_RULES:
        raise InputError("label_rule", f"expected one of {LABEL_RULES}, got {label_rule!r}")
    seg, names = _donor_segments(donor)
    dname = str(donor.source.get("path", "donor"))
    if len(seg) != cmap.n_donor:
        raise InputError(dname, f"donor has {len(seg)} vertices but the correspondence map refers to {cmap.n_donor}")
    V, F = validate_mesh(V, F, name="model mesh", allow_degenerate=True, allow_duplicate=True)
    if len(V) != cmap.n_vertices:
        raise InputError("model mesh", f"{len(V)} vertices but the correspondence map has {cmap.n_vertices}")
    S = len(names)
    # One extra "no segment" column, so unlabelled donor vertices vote for -1 rather than
    # for whichever segment happens to be next in the triangle.
    onehot = np.zeros((len(seg), S + 1))
    onehot[np.arange(len(seg)), np.where(seg >= 0, seg, S)] = 1.0
    if label_rule == "nearest":
        col = np.where(seg >= 0, seg, S)[cmap.vertex]
    else:
        votes = cmap.with_mode("barycentric").apply(onehot)
        col = votes.argmax(axis=1)
    labels = np.where(col == S, NO_SEGMENT, col).astype(np.int8)
    w = heat_smooth(V, F, cmap.apply(onehot[:, :S]), steps=smoothing_steps, time=smoothing_time)
    w = np.clip(w, 0.0, None)  # negative cotangent weights (obtuse triangles) can undershoot 0 slightly
    total = w.sum(axis=1, keepdims=True)
    w = np.divide(w, total, out=np.zeros_like(w), where=total > 1e-12)
    labels.setflags(write=False)
    w.setflags(write=False)
    return SegmentTransfer(labels=labels, weights=w, names=names)
