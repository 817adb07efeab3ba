"""The SH lighting re-estimated for de-lighting the face's own texture (issue 21), the geometry fixed.

The fit's lighting (:mod:`.appearance`) is solved jointly with the few-component PCA albedo. On a
face whose albedo lies outside that span the lighting absorbs part of the difference (a redder
cheek becomes a redder light from that side), and dividing the image by it puts the difference
back as a colour error of the de-lit texture. Here, after the fit, the lighting is solved again
against a richer albedo, on the seen texels of the texture atlas:

    lit_c(x) = (P_c(x) + Phi(x) r_c) * (B(x) s_c)        per channel c

with ``P`` the fitted PCA albedo, ``Phi`` a smooth basis over the surface (Gaussian bumps of
width ``RESIDUAL_MM`` on the model's face, a free low-frequency residual per channel, which the
PCA cannot hold) and ``B`` the SH basis at the texel's normal (as the fit's ``vertex`` shading:
the vertices' basis interpolated). It is bilinear: alternated (:func:`relight`), each half a
linear least-squares solve (confidence-weighted):

- ``s_c`` with the albedo fixed; optional priors (both off by default: on the benchmark's frames,
  BENCHMARKS.md "texture", they made the de-lit texture worse) towards a *white* light (the
  channels' SH vectors equal up to one gain each, ``WHITE_WEIGHT``) and towards the fitted light
  (``FIT_WEIGHT``);
- ``r_c`` with the light fixed, with a ridge prior (``RESIDUAL_WEIGHT``, small: the residual is free
  to take what the light cannot explain; the scale ambiguity is left to the channel gains, which put
  the de-lit colours in the PCA albedo's scale afterwards).

The alternation runs ``ITERATIONS`` times, not to convergence: along the valley of the light /
residual ambiguity it moves slowly, so the count also bounds how far the light leaves the fit's
(``benchmarks/bench_texture_light.py`` measures the settings).

The lighting is a function of the normal only, the albedo of the position: where the face's
normals vary faster than its albedo (nose, eyes, mouth) the two separate.

**Pooled in cells** (:func:`relight`'s ``cell_mm``, :data:`CELL_MM`): why a subsample of the texels
is enough. The unknowns are few (``nb x 3`` light coefficients, ``m x 3`` bump weights with ``m`` about
one bump per ``RESIDUAL_MM`` of the face's extent and axis), the seen face texels many; each
half-solve's normal equations are sums over the texels of products of ``w``, ``B``, ``P`` and ``lit``,
with the residual ``Phi r`` entering as a factor. ``Phi`` is smooth at ``RESIDUAL_MM``; a cubic cell of
``CELL_MM`` (a fifth of it) sees a small fraction of a bump's range, so ``Phi`` is held at its value
at the cell's confidence-weighted centroid (where its deviations average out to first order).
Then every sum factors into per-cell moments of the texels' own values (``sum w B B^T``,
``sum w P B B^T``, ``sum w lit B``, ...), taken in one pass over the texels (:class:`_Pooled`) and
reused by all the alternations, which then cost a few hundred cells instead of every texel. Every
texel's normal, albedo and colour still enter the light's equations exactly: only the smooth
residual is sampled, at several cells per bump, more than its ``m`` weights need. The light solved
is then applied to every texel once. ``cell_mm=0`` gives each texel its own cell (the same solve,
unpooled: ``benchmarks/bench_texture_light.py`` and the tests compare the two).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RelitLight", "relight", "relit_frame_texture", "texel_sh_basis", "smooth_basis"]

#: width of the residual albedo's Gaussian bumps over the surface, mm
RESIDUAL_MM = 25.0
#: ridge weight of the residual's coefficients, relative to the data's power
RESIDUAL_WEIGHT = 1e-4
#: weight of the white-light prior, relative to the data's power
WHITE_WEIGHT = 0.0
#: weight of the pull towards the fitted light, relative to the data's power
FIT_WEIGHT = 0.0
#: alternations (not run to convergence: see the module docstring)
ITERATIONS = 30
#: side of the cells of the surface the alternation pools the seen texels in, mm (module docstring)
CELL_MM = 5.0


@dataclass(frozen=True)
class RelitLight:
    """The result of :func:`relight`.

    Attributes
    ----------
    sh : (nb, 3) float64
        The re-estimated lighting, camera axes (as the fit's).
    residual : (k, 3) float64
        The smooth albedo residual at the texels, its value at their cell (0 where not used).
    rms : float
        Weighted RMS of the lit colour's residual at the end.
    rms_fit : float
        The same with the fitted light and the PCA albedo alone.
    iterations : int
    """

    sh: np.ndarray
    residual: np.ndarray
    rms: float
    rms_fit: float
    iterations: int

    def record(self) -> dict:
        """JSON-ready: the light, the two RMS figures, the alternations (``texture.json``'s ``relight``)."""
        return {"sh": self.sh.tolist(), "rms": self.rms, "rms_fit": self.rms_fit, "iterations": self.iterations}


def texel_sh_basis(atlas, V: np.ndarray, R: np.ndarray, t: np.ndarray, order: int, *, per_texel: bool = False,
                   rows: np.ndarray | None = None) -> np.ndarray:
    """``(k, nb)``: the SH basis of the posed mesh's vertex normals, interpolated at the texels (the
    ``vertex`` shading's irradiance is this times the SH coefficients); ``per_texel``: at the texels'
    own (interpolated, unit) normals, the ``pixel`` shading's; ``rows``: at those texels only."""
    from ..geometry.sh import sh_basis

    return _texel_values(atlas, _camera_normals(atlas, V, R, t), lambda n: sh_basis(n, order), per_texel, rows)


def _camera_normals(atlas, V, R, t) -> np.ndarray:
    """``(n, 3)``: the posed mesh's unit vertex normals, camera axes."""
    from ..geometry.surface import vertex_normals

    Vc = np.asarray(V, np.float64) @ np.asarray(R).T + np.asarray(t)
    N = vertex_normals(Vc, atlas.faces)
    N[np.linalg.norm(N, axis=1) < 0.5] = (0.0, 0.0, -1.0)  # unused vertices: any unit normal
    return N


def _texel_values(atlas, N, f, per_texel: bool, rows=None) -> np.ndarray:
    """``f`` of the normals at the texels: of the vertices' ``N``, interpolated (``f`` linear in its
    values: the ``vertex`` shading), or of the texels' interpolated unit normals (``per_texel``)."""
    if per_texel:
        n = atlas.points(N, rows)
        return f(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12))
    return atlas.points(f(N), rows)


def smooth_basis(X: np.ndarray, width_mm: float = RESIDUAL_MM, *, count: np.ndarray | None = None,
                 box: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """``(k, m)``: normalised Gaussian bumps of ``width_mm`` over the points ``X (k, 3)``, mm, centred on
    a grid spanning them (a partition of unity: a constant is in the span).

    ``count (k,)``: how many texels each point stands for (a cell's centroid, :func:`relight`), for the
    choice of the bumps with data under them; ``box``: ``(lo, hi)`` the grid spans (the texels' bounding
    box; default the points')."""
    X = np.asarray(X, np.float64)
    lo, hi = (X.min(axis=0), X.max(axis=0)) if box is None else box
    n = np.ones(len(X)) if count is None else np.asarray(count, np.float64)
    axes = [np.linspace(lo[j], hi[j], max(2, int(np.ceil((hi[j] - lo[j]) / width_mm)) + 1)) for j in range(3)]
    C = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    d2 = (X * X).sum(1)[:, None] - 2.0 * X @ C.T + (C * C).sum(1)[None]
    G = np.exp(-0.5 * np.maximum(d2, 0.0) / width_mm ** 2)
    G = G[:, n @ G > 1e-3 * n.sum()]  # bumps with data under them
    return G / np.maximum(G.sum(axis=1, keepdims=True), 1e-12)


@dataclass(frozen=True, eq=False)
class _Pooled:
    """The alternation's normal equations summed once over the seen texels, per cell of the surface
    (:func:`_pool`; ``w`` the confidence, ``B`` the SH basis, ``P_c`` the PCA albedo and ``L_c`` the
    image colour of channel ``c``, ``g`` the cells, ``nb`` the SH bands)."""

    S0: np.ndarray  # (g, nb*nb): sum w B B^T per cell
    S1: np.ndarray  # (3, g, nb*nb): sum w P_c B B^T per cell
    S2: np.ndarray  # (3, nb*nb): sum w P_c^2 B B^T over all
    b0: np.ndarray  # (3, g, nb): sum w L_c B per cell
    b1: np.ndarray  # (3, nb): sum w L_c P_c B over all
    l2: np.ndarray  # (3,): sum w L_c^2 over all
    F: np.ndarray  # (g, m): the residual's bumps at the cells' centroids
    cell: np.ndarray  # (k,) int: each texel's cell
    w_sum: float

    def light_system(self, a: np.ndarray, c: int):
        """``(M, rhs)`` of the light of channel ``c`` (no prior), the albedo ``P_c + a`` (``a (g,)``
        the residual at the cells): ``sum w (P_c + a)^2 B B^T`` and ``sum w (P_c + a) L_c B``."""
        nb = self.b1.shape[1]
        M = self.S2[c] + (2.0 * a) @ self.S1[c] + (a * a) @ self.S0
        return M.reshape(nb, nb), self.b1[c] + a @ self.b0[c]

    def residual_system(self, s: np.ndarray, c: int):
        """``(M, rhs)`` of the residual of channel ``c`` (no ridge), the light ``s (nb,)``: with
        ``E = B . s``, ``F^T diag(sum w E^2) F`` and ``F^T sum w E (L_c - P_c E)``, the sums per cell."""
        ss = np.outer(s, s).ravel()
        d = self.S0 @ ss
        e = self.b0[c] @ s - self.S1[c] @ ss
        Fd = self.F * np.sqrt(np.maximum(d, 0.0))[:, None]  # d >= 0: a sum of squares
        return Fd.T @ Fd, self.F.T @ e

    def sse(self, s: np.ndarray, a: np.ndarray, c: int) -> float:
        """``sum w (L_c - (P_c + a) E)^2`` from the light's normal equations (exact for the pooled model)."""
        M, rhs = self.light_system(a, c)
        return float(self.l2[c] - 2.0 * s @ rhs + s @ M @ s)


def _cells(X: np.ndarray, cell_mm: float) -> np.ndarray:
    """``(k,) int``: each point's cubic cell of side ``cell_mm`` (numbered 0..), or its own (``cell_mm`` 0)."""
    if cell_mm <= 0:
        return np.arange(len(X))
    ijk = np.floor((X - X.min(axis=0)) / cell_mm).astype(np.int64)
    span = ijk.max(axis=0) + 1
    return np.unique((ijk[:, 0] * span[1] + ijk[:, 1]) * span[2] + ijk[:, 2], return_inverse=True)[1].ravel()


def _pool(L, w, B, P, X, width_mm: float, cell_mm: float) -> _Pooled:
    """The sums of :class:`_Pooled` over texels ``(k, .)`` (one pass over them; the rest of the alternation
    sees only the cells)."""
    import scipy.sparse as sp

    k, nb = B.shape
    cell = _cells(X, cell_mm)
    g = int(cell.max()) + 1
    order = np.argsort(cell, kind="stable")
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cell, minlength=g))])

    def per_cell(q, Y):  # sum over each cell's texels of q * Y
        return sp.csr_matrix((q[order], order, indptr), shape=(g, k)) @ Y

    BB = (B[:, :, None] * B[:, None, :]).reshape(k, nb * nb)
    wL, wP = w[:, None] * L, w[:, None] * P
    n = np.bincount(cell, minlength=g).astype(np.float64)
    w_cell = np.bincount(cell, w, minlength=g)
    centroid = per_cell(w, X) / w_cell[:, None]
    F = smooth_basis(centroid, width_mm, count=n, box=(X.min(axis=0), X.max(axis=0)))
    return _Pooled(S0=per_cell(w, BB), S1=np.stack([per_cell(wP[:, c], BB) for c in range(3)]),
                   S2=np.stack([(wP[:, c] * P[:, c]) @ BB for c in range(3)]),
                   b0=np.stack([per_cell(wL[:, c], B) for c in range(3)]),
                   b1=np.stack([(wL[:, c] * P[:, c]) @ B for c in range(3)]), l2=(wL * L).sum(axis=0),
                   F=F, cell=cell, w_sum=float(w.sum()))


def _solve(M: np.ndarray, rhs: np.ndarray, lam: float, x0: np.ndarray) -> np.ndarray:
    """``argmin`` of the quadratic of normal equations ``(M, rhs)`` plus ``lam |x - x0|^2``."""
    return np.linalg.solve(M + lam * np.eye(len(rhs)), rhs + lam * x0)


def relight(lit: np.ndarray, weight: np.ndarray, B: np.ndarray, P: np.ndarray, X: np.ndarray, sh0: np.ndarray,
            *, width_mm: float = RESIDUAL_MM, iterations: int = ITERATIONS, residual_weight: float = RESIDUAL_WEIGHT,
            white_weight: float = WHITE_WEIGHT, fit_weight: float = FIT_WEIGHT, cell_mm: float = CELL_MM
            ) -> RelitLight:
    """The lighting re-estimated against the PCA albedo plus a smooth residual (module docstring).

    Parameters
    ----------
    lit : (k, 3) float64
        Image colour at the texels (NaN where not seen).
    weight : (k,) float64
        The texels' confidence (0: not used).
    B : (k, nb) float64
        :func:`texel_sh_basis`.
    P : (k, 3) float64
        The fitted PCA albedo at the texels.
    X : (k, 3) float64, mm
        The texels' points on the surface (the residual's :func:`smooth_basis` is over them).
    sh0 : (nb, 3) float64
        The fitted lighting (the start and the prior's anchor).
    cell_mm : float
        Side of the cells the residual is held constant in (module docstring); 0: every texel its own.

    Returns
    -------
    RelitLight
    """
    use = (weight > 0) & np.isfinite(lit).all(axis=1) & np.isfinite(P).all(axis=1)
    pool = _pool(lit[use], weight[use], B[use], P[use], X[use], width_mm, cell_mm)
    sh0 = np.asarray(sh0, np.float64)
    s = sh0.copy()
    zero = np.zeros(len(pool.F))
    r = np.zeros((pool.F.shape[1], 3))
    power = float(pool.l2.sum()) / 3.0
    rms_fit = _rms(sum(pool.sse(sh0[:, c], zero, c) for c in range(3)), pool.w_sum)
    lam_w, lam_f = white_weight * power, fit_weight * power
    for _ in range(iterations):
        a = pool.F @ r
        g = s[0] / max(np.abs(s[0]).mean(), 1e-12)  # the channels' gains (their ambient band's share)
        shape = (s / np.where(np.abs(g) > 1e-6, g, 1.0)).mean(axis=1)
        for c in range(3):
            # the white prior pulls s_c to g_c * shape: a quadratic pull to a fixed target per alternation
            target = (lam_w * g[c] * shape + lam_f * sh0[:, c]) / max(lam_w + lam_f, 1e-30)
            s[:, c] = _solve(*pool.light_system(a[:, c], c), lam_w + lam_f, target)
        for c in range(3):
            r[:, c] = _solve(*pool.residual_system(s[:, c], c), residual_weight * power, np.zeros(len(r)))
    a = pool.F @ r
    res = np.zeros(lit.shape)
    res[use] = a[pool.cell]
    return RelitLight(sh=s, residual=res, rms=_rms(sum(pool.sse(s[:, c], a[:, c], c) for c in range(3)), pool.w_sum),
                      rms_fit=rms_fit, iterations=iterations)


def _rms(sse: float, w_sum: float) -> float:
    return float(np.sqrt(max(sse, 0.0) / max(3.0 * w_sum, 1e-30)))


def relit_frame_texture(atlas, V: np.ndarray, R: np.ndarray, t: np.ndarray, camera, rgb: np.ndarray, sh: np.ndarray,
                        pca: np.ndarray, options=None, *, shading: str = "vertex", depth_map=None):
    """:func:`~.texture.frame_texture` de-lit by the re-estimated lighting (module docstring).

    Parameters
    ----------
    atlas, V, R, t, camera, rgb, sh, options, shading, depth_map : as :func:`~.texture.frame_texture`
        ``sh`` is the fit's lighting (the start and the prior's anchor).
    pca : (h, w, 3) float
        The fitted PCA albedo baked in the atlas.

    Returns
    -------
    (FrameTexture, RelitLight)
        The frame's texture with ``irradiance`` and ``delit`` from the re-estimated light (texels
        it leaves below :data:`~.texture.MIN_IRRADIANCE` not seen), and the light's record.
    """
    from dataclasses import replace

    from ..geometry.sh import irradiance, sh_basis
    from .texture import MIN_IRRADIANCE, frame_texture

    ft = frame_texture(atlas, V, R, t, camera, rgb, sh, options, shading=shading, depth_map=depth_map)
    sh = np.asarray(sh, np.float64)
    order = 1 if sh.shape[0] == 4 else 2
    weight = ft.confidence * atlas.region
    rows = np.flatnonzero(weight > 0)  # the seen face texels: the solve's data, a fraction of the atlas
    if len(rows) < 10 * sh.shape[0]:
        return ft, None  # too few seen face texels to re-estimate a light: the fit's stays
    N = _camera_normals(atlas, V, R, t)
    per_texel = shading == "pixel"
    B = _texel_values(atlas, N, lambda n: sh_basis(n, order), per_texel, rows)
    rl = relight(ft.lit[rows], weight[rows], B, atlas.texels(pca, rows), atlas.points(V, rows), sh)
    # the solved light applied to every texel once (the vertices' irradiance interpolated: linear)
    E = np.where(np.isfinite(ft.irradiance), _texel_values(atlas, N, lambda n: irradiance(n, rl.sh), per_texel),
                 np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = ft.seen & (np.minimum(np.minimum(E[:, 0], E[:, 1]), E[:, 2]) > MIN_IRRADIANCE)
        lit = np.where(ok[:, None], ft.lit, np.nan)
        delit = lit / E
    residual = np.zeros(ft.lit.shape)
    residual[rows] = rl.residual
    n_region = max(int(atlas.region.sum()), 1)
    return replace(ft, lit=lit, irradiance=E, delit=delit, confidence=np.where(ok, ft.confidence, 0.0),
                   blend=np.where(ok, ft.blend, 0.0),
                   coverage=float((ok & atlas.region).sum() / n_region)), replace(rl, residual=residual)
