"""The BFM 2009-layout albedo donor: a denser, differently meshed disc of the same face.

Its vertices are a rotated, jittered lattice in parameter space (not the template grid), its
triangles their Delaunay triangulation; it has one boundary loop (eyes and mouth closed: the
surface runs continuously over the lids and lips, like BFM). Its mean shape is one seeded
identity at neutral, its shape PCA comes from identity variation around it, and its albedo
PCA from :mod:`femtools.synth.albedo`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .head import THETA_MAX_DEG, canonical_coords, domain_limits
from .identity import identity_surface, sample_identities
from .semantics import landmark_vertices, segment_labels

__all__ = ["DonorMesh", "donor_mesh", "shape_pca"]

# The lattice spacing is measured in a stretched parameter metric (elevation x 1.2) in which
# cells are nearly square in mm over the face.
_PHI_STRETCH = 1.2


@dataclass(frozen=True, eq=False)
class DonorMesh:
    """Donor topology: parameters, canonical coordinates, triangles, semantics.

    Attributes
    ----------
    theta, phi : (n,) float64, radians
    canonical : (n, 3) float64, mm
    F : (m, 3) int64, CCW seen from outside
    segments : (n,) int8 (see :data:`semantics.SEGMENT_NAMES`)
    landmarks : (26,) int64 vertex indices
    """

    theta: np.ndarray
    phi: np.ndarray
    canonical: np.ndarray
    F: np.ndarray
    segments: np.ndarray
    landmarks: np.ndarray

    @property
    def n_vertices(self) -> int:
        return len(self.theta)


def _boundary_points(h: float) -> np.ndarray:
    """Points on the mask boundary, spaced about ``h`` in the stretched parameter metric."""
    tm = np.radians(THETA_MAX_DEG)
    ts = np.linspace(-tm, tm, 4001)
    lo, hi = domain_limits(ts)
    pts = []
    for curve in (np.column_stack([ts, lo]), np.column_stack([ts, hi])[::-1]):
        seg = np.diff(curve * [1.0, _PHI_STRETCH], axis=0)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*seg.T))])
        k = max(2, int(np.ceil(s[-1] / h)))
        u = np.linspace(0.0, s[-1], k + 1)[:-1]
        pts.append(np.column_stack([np.interp(u, s, curve[:, 0]), np.interp(u, s, curve[:, 1])]))
    for t, start, stop in ((tm, 0, 1), (-tm, 1, 0)):
        lo_t, hi_t = (float(x) for x in domain_limits(np.array(t)))
        ends = (lo_t, hi_t) if start == 0 else (hi_t, lo_t)
        k = max(2, int(np.ceil(abs(hi_t - lo_t) * _PHI_STRETCH / h)))
        ph = np.linspace(ends[0], ends[1], k + 1)[1:-1]
        pts.append(np.column_stack([np.full_like(ph, t), ph]))
    return np.concatenate(pts)


def donor_mesh(n_vertices: int = 50_000, seed: int = 0) -> DonorMesh:
    """Build the donor topology with about ``n_vertices`` vertices.

    A lattice rotated by 27 degrees and jittered by 25 % of its spacing (seeded), clipped to
    the mask, plus points on the mask boundary; triangulated by Delaunay in parameter space.
    """
    from scipy.spatial import Delaunay

    if n_vertices < 500:
        raise ValueError(f"donor_vertices must be at least 500, got {n_vertices}")
    rng = np.random.default_rng([seed, 2009])
    tm = np.radians(THETA_MAX_DEG)
    lo, hi = np.radians(-75.0), np.radians(65.0)
    ts = np.linspace(-tm, tm, 2001)
    plo, phi_hi = domain_limits(ts)
    area = float(np.mean(phi_hi - plo) * 2 * tm) * _PHI_STRETCH  # stretched area of the mask
    h = np.sqrt(area / n_vertices)
    span = np.hypot(2 * tm, (hi - lo) * _PHI_STRETCH)
    k = np.arange(-np.ceil(span / h), np.ceil(span / h) + 1)
    a, b = np.meshgrid(k * h, k * h, indexing="ij")
    ang = np.radians(27.0)
    u = np.cos(ang) * a.ravel() - np.sin(ang) * b.ravel()
    v = np.sin(ang) * a.ravel() + np.cos(ang) * b.ravel()
    pts = np.column_stack([u, v / _PHI_STRETCH + 0.5 * (lo + hi)])
    pts = pts + rng.uniform(-0.25, 0.25, pts.shape) * [h, h / _PHI_STRETCH]
    plo, phi_hi = domain_limits(pts[:, 0])
    margin = 0.5 * h
    inside = ((np.abs(pts[:, 0]) < tm - margin) & (pts[:, 1] > plo + margin / _PHI_STRETCH)
              & (pts[:, 1] < phi_hi - margin / _PHI_STRETCH))
    pts = np.concatenate([_boundary_points(h), pts[inside]])
    # a deterministic vertex order: sort by elevation then azimuth (like a scan line)
    order = np.lexsort((pts[:, 0], np.round(pts[:, 1] / (0.5 * h / _PHI_STRETCH))))
    pts = pts[order]
    tri = Delaunay(pts * [1.0, _PHI_STRETCH]).simplices.astype(np.int64)
    # orient every triangle counter-clockwise in (theta, phi), which is outward on the surface
    p = pts[tri]
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    tri[cross < 0] = tri[cross < 0][:, [0, 2, 1]]
    # the hull of the boundary points is the mask; drop the slivers Delaunay puts on its edge
    area2 = np.abs(cross)
    tri = tri[area2 > 1e-6 * h * h]
    theta, phi = pts[:, 0].copy(), pts[:, 1].copy()
    C = canonical_coords(theta, phi)
    seg = segment_labels(C)
    lm = landmark_vertices(C)
    for arr in (theta, phi, C, tri, seg, lm):
        arr.setflags(write=False)
    return DonorMesh(theta=theta, phi=phi, canonical=C, F=tri, segments=seg, landmarks=lm)


def shape_pca(mesh: DonorMesh, z_mean: np.ndarray, n_components: int, rng: np.random.Generator):
    """Mean shape and identity-variation PCA of the donor.

    Parameters
    ----------
    mesh : DonorMesh
    z_mean : (N_IDENTITY_PARAMS,) float64
        The donor identity: the mean of the model.
    n_components : int
    rng : numpy Generator

    Returns
    -------
    mean : (n, 3) float64, mm
    basis : (3n, K) float32, orthonormal columns
    std : (K,) float64, mm
    """
    mean = identity_surface(mesh.theta, mesh.phi, z_mean)
    n_samples = 2 * n_components + 8
    Z = sample_identities(rng, n_samples)
    # samples about the donor: the model's mean is the donor, its modes the population's
    X = np.stack([(identity_surface(mesh.theta, mesh.phi, z) - identity_surface(mesh.theta, mesh.phi, None)).ravel()
                  for z in Z])
    X -= X.mean(axis=0)
    _, s, Vt = np.linalg.svd(X, full_matrices=False)
    K = min(n_components, len(s))
    std = s[:K] / np.sqrt(n_samples - 1)
    basis = Vt[:K].T.astype(np.float32)
    return mean, basis, std
