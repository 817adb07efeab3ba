"""The FaceWarehouse-layout template: a structured quad grid over the parameter domain.

The grid is denser over the face than at the sides (like FaceWarehouse), quads outside the mask
or inside the eye and mouth openings are removed, and vertices no quad uses are dropped. This
happens once, at generation, so the vertex order of the template is fixed from then on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .head import PHI_RANGE_DEG, THETA_MAX_DEG, canonical_coords, domain_limits
from .semantics import hole_mask, landmark_vertices

__all__ = ["Template", "build_template", "grid_shape"]

#: Grid columns x rows giving the FaceWarehouse vertex count (11,510) after trimming.
_BASE_GRID = (119, 97)
_BASE_VERTICES = 11_510


@dataclass(frozen=True, eq=False)
class Template:
    """Topology of the synthetic FaceWarehouse template.

    Attributes
    ----------
    theta, phi : (n,) float64, radians
        Parameters of each vertex.
    canonical : (n, 3) float64, mm
        Canonical face coordinates of each vertex (see :func:`head.canonical_coords`).
    quads : (m, 4) int64
        Quads, counter-clockwise seen from outside.
    uv : (n, 2) float64
        Texture coordinates in [0, 1] (one per vertex; ``faces_uv`` equals ``quads``).
    landmarks : (26,) int64
        Vertex index of each landmark of :data:`semantics.LANDMARKS`.
    """

    theta: np.ndarray
    phi: np.ndarray
    canonical: np.ndarray
    quads: np.ndarray
    uv: np.ndarray
    landmarks: np.ndarray

    @property
    def n_vertices(self) -> int:
        return len(self.theta)

    def triangles(self) -> np.ndarray:
        """The quads split into CCW triangles ``(2m, 3) int64`` (along the 0-2 diagonal)."""
        q = self.quads
        return np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]).astype(np.int64)


def _graded(n: int, lo: float, hi: float, centre: float, width: float, gain: float) -> np.ndarray:
    """``n`` samples of [lo, hi], ``1 + gain`` times denser near ``centre`` (inverse CDF)."""
    x = np.linspace(lo, hi, 4001)
    dens = 1.0 + gain * np.exp(-0.5 * ((x - centre) / width) ** 2)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(x))])
    return np.interp(np.linspace(0.0, cdf[-1], n), cdf, x)


def grid_shape(target_vertices: int) -> tuple[int, int]:
    """Grid columns and rows giving about ``target_vertices`` after trimming."""
    if target_vertices < 200:
        raise ValueError(f"template_vertices must be at least 200, got {target_vertices}")
    s = np.sqrt(target_vertices / _BASE_VERTICES)
    return max(12, int(round(_BASE_GRID[0] * s))), max(10, int(round(_BASE_GRID[1] * s)))


def build_template(target_vertices: int = _BASE_VERTICES) -> Template:
    """Build the template grid with about ``target_vertices`` vertices (11,510 by default).

    Returns
    -------
    Template
        Deterministic: the same ``target_vertices`` always gives the same arrays.
    """
    nt, nph = grid_shape(target_vertices)
    tm = np.radians(THETA_MAX_DEG)
    th = _graded(nt, -tm, tm, 0.0, np.radians(38.0), 2.0)
    lo, hi = np.radians(PHI_RANGE_DEG)
    s = (_graded(nph, lo, hi, 0.0, np.radians(22.0), 1.8) - lo) / (hi - lo)
    # each column spans its own elevation range, so the outer boundary follows grid lines
    # (no staircase) while rows stay graded towards the eyes and mouth
    plo, phi_hi = domain_limits(th)
    T = np.repeat(th[:, None], nph, axis=1)  # (nt, nph): i along theta (+x), j along phi (+y)
    P = plo[:, None] + (phi_hi - plo)[:, None] * s[None, :]
    idx = np.arange(nt * nph).reshape(nt, nph)

    # a cell is kept when its centre is inside the mask and outside the holes
    tc = 0.25 * (T[:-1, :-1] + T[1:, :-1] + T[1:, 1:] + T[:-1, 1:])
    pc = 0.25 * (P[:-1, :-1] + P[1:, :-1] + P[1:, 1:] + P[:-1, 1:])
    keep = ~hole_mask(canonical_coords(tc.ravel(), pc.ravel()))
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1)
    quads = quads.reshape(-1, 4)[keep]

    used = np.zeros(nt * nph, dtype=bool)
    used[quads.ravel()] = True
    new_index = np.cumsum(used) - 1
    quads = new_index[quads].astype(np.int64)
    theta, phi = T.ravel()[used], P.ravel()[used]
    C = canonical_coords(theta, phi)
    uv = np.column_stack([(theta + tm) / (2 * tm),
                          (phi - np.radians(PHI_RANGE_DEG[0])) / np.radians(np.ptp(PHI_RANGE_DEG))])
    # vertices inside the openings are gone, so eye and mouth landmarks land on the boundary
    lm = landmark_vertices(C)
    for a in (theta, phi, C, quads, uv, lm):
        a.setflags(write=False)
    return Template(theta=theta, phi=phi, canonical=C, quads=quads, uv=uv, landmarks=lm)
