"""Quality of a decimated level against full resolution (paper II-C): distances and topology.

Distances are surface to surface, both ways, through :class:`~femtools.geometry.surface.SurfaceQuery`:
the vertices of one mesh are projected onto the other. Vertex-to-surface sampling bounds the
Hausdorff distance from below; with the full mesh's vertices ~2 mm apart it is what the QA
needs (the decimated vertices are full vertices, so the level-to-full direction is measured
at the level's face centroids as well, where the coarse surface departs most).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SurfaceDistance", "surface_distance", "flipped_faces", "topology", "LevelQuality", "level_quality",
           "sample_pairs"]


@dataclass(frozen=True)
class SurfaceDistance:
    """Symmetric distance between two surfaces, mm.

    Attributes
    ----------
    hausdorff : float
        ``max(forward_max, backward_max)``.
    mean : float
        Mean of both directions' samples pooled.
    forward_max, forward_mean : float
        From the first mesh (full resolution) to the second (level).
    backward_max, backward_mean : float
        From the second to the first.
    """

    hausdorff: float
    mean: float
    forward_max: float
    forward_mean: float
    backward_max: float
    backward_mean: float

    def to_dict(self) -> dict:
        return {k: round(float(v), 6) for k, v in self.__dict__.items()}


def _centroids(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    return V[F].mean(axis=1)


def surface_distance(V_a: np.ndarray, F_a: np.ndarray, V_b: np.ndarray, F_b: np.ndarray, *,
                     query_a=None, query_b=None) -> SurfaceDistance:
    """Symmetric Hausdorff and mean distance between mesh ``a`` and mesh ``b`` (mm).

    Samples: vertices and face centroids of each mesh, projected onto the other surface.

    Parameters
    ----------
    V_a : (n, 3) float64, mm
    F_a : (m, 3) int64
    V_b : (k, 3) float64, mm
    F_b : (f, 3) int64
    query_a, query_b : SurfaceQuery, optional
        Prebuilt queries on ``a`` / ``b`` (reuse when measuring many shapes of one topology is
        not possible: a query is built per geometry).
    """
    from ..geometry.surface import SurfaceQuery

    qa = query_a if query_a is not None else SurfaceQuery(V_a, F_a, name="full")
    qb = query_b if query_b is not None else SurfaceQuery(V_b, F_b, name="level")
    fwd = qb.closest_points(np.vstack([V_a, _centroids(V_a, F_a)])).distance
    bwd = qa.closest_points(np.vstack([V_b, _centroids(V_b, F_b)])).distance
    return SurfaceDistance(hausdorff=float(max(fwd.max(), bwd.max())),
                           mean=float(np.concatenate([fwd, bwd]).mean()),
                           forward_max=float(fwd.max()), forward_mean=float(fwd.mean()),
                           backward_max=float(bwd.max()), backward_mean=float(bwd.mean()))


def _face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def flipped_faces(V_level: np.ndarray, F_level: np.ndarray, V_full: np.ndarray, F_full: np.ndarray, *,
                  query_full=None) -> np.ndarray:
    """Level faces whose normal points against the full-resolution surface under them.

    The reference normal at a level face is the full mesh's interpolated vertex normal at the
    closest full-surface point to the face centroid.

    Returns
    -------
    (j,) int64
        Indices of flipped level faces (normal dot reference < 0).
    """
    from ..geometry.surface import SurfaceQuery

    q = query_full if query_full is not None else SurfaceQuery(V_full, F_full, name="full")
    cp = q.closest_points(_centroids(V_level, F_level))
    dots = np.einsum("kc,kc->k", _face_normals(V_level, F_level), cp.normal)
    return np.flatnonzero(dots < 0).astype(np.int64)


def topology(V: np.ndarray, F: np.ndarray) -> dict:
    """Boundary loops, non-manifold edges/vertices, degenerate faces and Euler characteristic."""
    from ..geometry.topology import mesh_stats

    st = mesh_stats(V, F)
    return {"n_vertices": st.n_vertices, "n_faces": st.n_faces, "n_boundary_loops": st.n_boundary_loops,
            "boundary_loop_lengths": list(st.boundary_loop_lengths), "n_nonmanifold_edges": st.n_nonmanifold_edges,
            "n_nonmanifold_vertices": st.n_nonmanifold_vertices, "n_degenerate_faces": st.n_degenerate_faces,
            "n_inconsistent_edges": st.n_inconsistent_edges, "euler_characteristic": st.euler_characteristic}


def sample_pairs(model, n_pairs: int, seed: int) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The mean face plus ``n_pairs`` seeded training (identity, expression) pairs.

    Returns
    -------
    list of (label, alpha (K_id,), beta (K_exp,))
    """
    rng = np.random.default_rng(seed)
    out = [("mean", np.asarray(model.mu_alpha), np.asarray(model.mu_beta))]
    for _ in range(int(n_pairs)):
        i = int(rng.integers(model.n_identities))
        e = int(rng.integers(model.n_expressions))
        out.append((f"id{i}_exp{e}", np.asarray(model.U_id[i]), np.asarray(model.U_exp[e])))
    return out


@dataclass(frozen=True)
class LevelQuality:
    """Quality of one level over sampled shapes.

    Attributes
    ----------
    n_vertices, target : int
    topology : dict
        :func:`topology` of the level mesh (shape-independent).
    boundary_loops_kept : bool
        Same number of boundary loops as full resolution.
    hausdorff_mm, mean_mm : dict
        ``max``, ``mean`` over the sampled shapes of the per-shape Hausdorff / mean distance.
    n_flipped_faces : int
        Most flipped faces over the sampled shapes.
    per_shape : list of dict
        ``label, hausdorff_mm, mean_mm, n_flipped`` per shape.
    """

    n_vertices: int
    target: int
    topology: dict
    boundary_loops_kept: bool
    hausdorff_mm: dict
    mean_mm: dict
    n_flipped_faces: int
    per_shape: list

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def level_quality(model, levels, *, n_pairs: int = 10, seed: int = 0,
                  full_loops: int | None = None) -> dict[int, LevelQuality]:
    """Measure levels against full resolution over the mean face and seeded training pairs.

    Every shape is synthesised once at full resolution and its surface query shared by all
    levels; a level's shape is its rows at ``level_to_full`` (exact for vertex-subset levels).

    Parameters
    ----------
    model : BilinearModel
        Full-resolution model.
    levels : sequence of (target int, level_to_full (k,) int64, F_level (f, 3) int64)
    n_pairs : int
        Training pairs besides the mean face.
    seed : int
    full_loops : int, optional
        Boundary loops of the full mesh (computed when omitted).

    Returns
    -------
    dict of int -> LevelQuality
        By target.
    """
    from ..geometry.surface import SurfaceQuery
    from ..geometry.topology import mesh_stats

    F_full = np.asarray(model.faces)
    levels = [(int(k), np.asarray(idx, dtype=np.int64), np.asarray(F, dtype=np.int64)) for k, idx, F in levels]
    per_shape: dict[int, list] = {k: [] for k, _, _ in levels}
    V_mean = None
    for label, a, b in sample_pairs(model, n_pairs, seed):
        V = model.synthesize(a, b)
        V_mean = V if V_mean is None else V_mean
        q_full = SurfaceQuery(V, F_full, name="full")
        for k, idx, F_level in levels:
            Vl = V[idx]
            d = surface_distance(V, F_full, Vl, F_level, query_a=q_full)
            flips = flipped_faces(Vl, F_level, V, F_full, query_full=q_full)
            per_shape[k].append({"label": label, "hausdorff_mm": round(d.hausdorff, 6), "mean_mm": round(d.mean, 6),
                                 "n_flipped": int(len(flips))})
    if full_loops is None:
        full_loops = mesh_stats(V_mean, F_full).n_boundary_loops
    out = {}
    for k, idx, F_level in levels:
        topo = topology(V_mean[idx], F_level)
        h = np.array([s["hausdorff_mm"] for s in per_shape[k]])
        m = np.array([s["mean_mm"] for s in per_shape[k]])
        out[k] = LevelQuality(n_vertices=int(len(idx)), target=k, topology=topo,
                              boundary_loops_kept=topo["n_boundary_loops"] == full_loops,
                              hausdorff_mm={"max": float(h.max()), "mean": float(h.mean())},
                              mean_mm={"max": float(m.max()), "mean": float(m.mean())},
                              n_flipped_faces=int(max(s["n_flipped"] for s in per_shape[k])),
                              per_shape=per_shape[k])
    return out
