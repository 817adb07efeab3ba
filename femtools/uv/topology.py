"""What kind of surface a donor is, for unwrapping: a disc, a disc with holes, or neither.

A real donor may have open eyes and mouth: its outer rim plus one boundary loop per hole. Such a
mesh is a disc once each hole is filled *virtually* (:func:`fill_holes`): one centre vertex per
hole and a fan of triangles to its rim, appended after the donor's vertices and faces so the
donor's own vertex order is untouched; the unwrapper drops them again afterwards.

What the fill is for, and what it is not (measured by ``benchmarks/bench_uv_holes.py``: BENCHMARKS.md,
"uv: donors with holes"):

- LSCM itself runs on the donor *as it is*, hole rims free: libigl's LSCM has natural boundary
  conditions on every boundary, so it needs no disc. With the fill, LSCM must also flatten the
  fan's cone (its angles at the centre do not sum to 2 pi on a curved face), which pushes on
  the rims: on the full-size synthetic donor with eyes and mouth cut, free rims gave a lower
  conformal median and a one-to-one layout, the filled disc a higher one, a flipped triangle
  and crossing rim edges; on the ICT face free rims gave the lower median too (both fold at the
  mouth corners).
- The fill makes the donor a disc, which the *repair* needs: Tutte's theorem (a convex-rim
  embedding with positive weights is one-to-one) holds for discs only, and a repair patch that
  reaches a hole must cover it (its fan) rather than end at a free rim.
- Cutting (a seam from each hole to the rim) was not chosen: it splits the vertices along the
  seam, so the layout no longer has the donor's vertex set, and the seam runs through the
  cheek, where model triangles straddling it would need split vertices to texture cleanly.

A centre fan rather than a triangulation of the hole polygon: it needs no planar projection of a
curved, possibly non-convex rim (a mouth slit), and adds one vertex per hole.

Meshes that stay no disc after filling (several components, handles, closed) are laid out with
xatlas charts instead; meshes no unwrapper can be trusted with (non-manifold, duplicate faces,
inconsistent winding) raise :class:`~femtools.errors.InputError`. Vertices no face uses are the
caller's to drop first (:func:`donor_topology` wants none; :func:`~femtools.uv.unwrap.unwrap_disc`
lays out the used part and gives them their nearest vertex's UV).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["DonorTopology", "FilledMesh", "donor_topology", "fill_holes", "NOT_UNWRAPPABLE"]

#: Start of every message about a donor no unwrapper takes.
NOT_UNWRAPPABLE = "donor with no UV-able surface"


@dataclass(frozen=True, eq=False)
class DonorTopology:
    """Boundary loops and disc-ness of a donor mesh.

    Attributes
    ----------
    n_components : int
        Vertex-connected components.
    euler_characteristic : int
        ``V - E + F`` (1 for a disc, ``1 - h`` for a disc with ``h`` holes).
    loops : tuple of (k,) int64
        Ordered boundary loops, longest perimeter first: on a face the outer rim, then the mouth
        and the eyes.
    perimeters_mm : tuple of float
        Length of each loop.
    """

    n_components: int
    euler_characteristic: int
    loops: tuple
    perimeters_mm: tuple

    @property
    def outer(self) -> np.ndarray | None:
        """``(k,) int64``: the outer rim (the longest loop), or None for a closed mesh."""
        return self.loops[0] if self.loops else None

    @property
    def holes(self) -> tuple:
        """The inner loops (every loop but the outer rim)."""
        return self.loops[1:]

    @property
    def reason_not_disc(self) -> str:
        """Why the mesh is no disc even with its holes filled ('' when it is one)."""
        if self.n_components != 1:
            return f"{self.n_components} connected components"
        if not self.loops:
            return "a closed surface (no boundary loop)"
        chi = self.euler_characteristic + len(self.holes)  # each filled hole adds 1 vertex, k edges, k faces
        if chi != 1:
            return f"Euler characteristic {chi} after filling {len(self.holes)} holes (handles: {(1 - chi) // 2})"
        return ""

    @property
    def disc_after_fill(self) -> bool:
        return not self.reason_not_disc


def donor_topology(V, F, *, name: str = "donor") -> DonorTopology:
    """Classify a donor mesh for unwrapping (:func:`femtools.geometry.topology.mesh_stats`).

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64
    name : str
        File named in errors.

    Returns
    -------
    DonorTopology

    Raises
    ------
    InputError
        ``"donor with no UV-able surface: ..."`` for unused vertices (the solvers cannot place
        them), duplicate faces, non-manifold edges or vertices, or inconsistent winding.
    """
    from ..geometry.topology import mesh_stats

    s = mesh_stats(V, F, name=name)
    problems = [(s.n_unreferenced_vertices, "vertices are not used by any face (drop them first)"),
                (s.n_duplicate_faces, "duplicate faces (the same three vertices twice)"),
                (s.n_nonmanifold_edges, "non-manifold edges (shared by more than two faces)"),
                (s.n_nonmanifold_vertices, "non-manifold vertices (fans touching at a vertex)"),
                (s.n_inconsistent_edges, "edges between faces wound in opposite directions")]
    for count, what in problems:
        if count:
            raise InputError(name, f"{NOT_UNWRAPPABLE}: {count} {what}")
    loops = tuple(np.asarray(lp, dtype=np.int64) for lp in s.boundary_loops)
    return DonorTopology(n_components=s.n_components, euler_characteristic=s.euler_characteristic, loops=loops,
                         perimeters_mm=tuple(float(p) for p in s.boundary_loop_perimeters_mm))


@dataclass(frozen=True, eq=False)
class FilledMesh:
    """A donor with its holes filled virtually (the donor's vertices and faces come first).

    Attributes
    ----------
    V : (n + h, 3) float64, mm
        The donor's vertices, then one centre vertex per hole.
    F : (m + f, 3) int64
        The donor's faces, then the fill fans (hole by hole, in rim order).
    n_vertices, n_faces : int
        The donor's counts ``n`` and ``m``: ``V[:n]``, ``F[:m]`` are the donor.
    hole_of_face : (f,) int64
        Hole of each fill face.
    """

    V: np.ndarray
    F: np.ndarray
    n_vertices: int
    n_faces: int
    hole_of_face: np.ndarray

    @property
    def fill_faces(self) -> np.ndarray:
        return self.F[self.n_faces:]


def fill_holes(V, F, holes) -> FilledMesh:
    """Close each hole with a centre vertex and a fan wound like the donor (see the module docstring).

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64, consistently wound
    holes : sequence of (k,) int64
        Ordered rim loops to fill.

    Returns
    -------
    FilledMesh
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    # directed edges of the donor's faces: a fill triangle runs its rim edge the other way
    half = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    code = np.sort(half[:, 0] * n + half[:, 1])
    Vs, Fs, hof = [V], [F], []
    for k, loop in enumerate(holes):
        a = np.asarray(loop, dtype=np.int64)
        b = np.roll(a, -1)
        c = np.full_like(a, n + k)
        q = a * n + b
        forward = code[np.minimum(np.searchsorted(code, q), len(code) - 1)] == q
        Fs.append(np.where(forward[:, None], np.stack([b, a, c], 1), np.stack([a, b, c], 1)))
        Vs.append(V[a].mean(0, keepdims=True))
        hof.append(np.full(len(a), k, dtype=np.int64))
    return FilledMesh(V=np.concatenate(Vs), F=np.concatenate(Fs), n_vertices=n, n_faces=len(F),
                      hole_of_face=np.concatenate(hof) if hof else np.zeros(0, dtype=np.int64))
