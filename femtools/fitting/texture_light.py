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


@dataclass(frozen=True)
class RelitLight:
    """The result of :func:`relight`.

    Attributes
    ----------
    sh : (nb, 3) float64
        The re-estimated lighting, camera axes (as the fit's).
    residual : (k, 3) float64
        The smooth albedo residual at the texels (0 where not used).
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


def texel_sh_basis(atlas, V: np.ndarray, R: np.ndarray, t: np.ndarray, order: int, *, per_texel: bool = False
                   ) -> np.ndarray:
    """``(k, nb)``: the SH basis of the posed mesh's vertex normals, interpolated at the texels (the
    ``vertex`` shading's irradiance is this times the SH coefficients); ``per_texel``: at the texels'
    own (interpolated, unit) normals, the ``pixel`` shading's."""
    from ..geometry.sh import sh_basis
    from ..geometry.surface import vertex_normals

    Vc = np.asarray(V, np.float64) @ np.asarray(R).T + np.asarray(t)
    N = vertex_normals(Vc, atlas.faces)
    bad = np.linalg.norm(N, axis=1) < 0.5
    N[bad] = (0.0, 0.0, -1.0)  # unused vertices: any unit normal
    if per_texel:
        n = atlas.points(N)
        return sh_basis(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12), order)
    return atlas.points(sh_basis(N, order))


def smooth_basis(X: np.ndarray, width_mm: float = RESIDUAL_MM) -> np.ndarray:
    """``(k, m)``: normalised Gaussian bumps of ``width_mm`` over the points ``X (k, 3)``, mm, centred on
    a grid spanning them (a partition of unity: a constant is in the span)."""
    X = np.asarray(X, np.float64)
    lo, hi = X.min(axis=0), X.max(axis=0)
    axes = [np.linspace(lo[j], hi[j], max(2, int(np.ceil((hi[j] - lo[j]) / width_mm)) + 1)) for j in range(3)]
    C = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    d2 = (X * X).sum(1)[:, None] - 2.0 * X @ C.T + (C * C).sum(1)[None]
    G = np.exp(-0.5 * np.maximum(d2, 0.0) / width_mm ** 2)
    G = G[:, G.sum(axis=0) > 1e-3 * len(X)]  # bumps with data under them
    return G / np.maximum(G.sum(axis=1, keepdims=True), 1e-12)


def _solve(A: np.ndarray, b: np.ndarray, w: np.ndarray, lam: float, x0: np.ndarray) -> np.ndarray:
    """``argmin sum w (A x - b)^2 + lam |x - x0|^2``."""
    Aw = A * w[:, None]
    M = A.T @ Aw + lam * np.eye(A.shape[1])
    return np.linalg.solve(M, Aw.T @ b + lam * x0)


def relight(lit: np.ndarray, weight: np.ndarray, B: np.ndarray, P: np.ndarray, X: np.ndarray, sh0: np.ndarray,
            *, width_mm: float = RESIDUAL_MM, iterations: int = ITERATIONS, residual_weight: float = RESIDUAL_WEIGHT,
            white_weight: float = WHITE_WEIGHT, fit_weight: float = FIT_WEIGHT) -> RelitLight:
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

    Returns
    -------
    RelitLight
    """
    use = (weight > 0) & np.isfinite(lit).all(axis=1) & np.isfinite(P).all(axis=1)
    L, w, Bu, Pu = lit[use], weight[use], B[use], P[use]
    F = smooth_basis(X[use], width_mm)
    s = np.array(sh0, np.float64)
    r = np.zeros((F.shape[1], 3))
    power = float((w[:, None] * L * L).sum()) / 3.0
    rms_fit = _rms(L, Pu * (Bu @ s), w)
    for _ in range(iterations):
        A = Pu + F @ r
        g = s[0] / max(np.abs(s[0]).mean(), 1e-12)  # the channels' gains (their ambient band's share)
        shape = (s / np.where(np.abs(g) > 1e-6, g, 1.0)).mean(axis=1)
        for c in range(3):
            # the white prior pulls s_c to g_c * shape: a quadratic pull to a fixed target per alternation
            lam_w, lam_f = white_weight * power, fit_weight * power
            target = (lam_w * g[c] * shape + lam_f * sh0[:, c]) / max(lam_w + lam_f, 1e-30)
            s[:, c] = _solve(A[:, c:c + 1] * Bu, L[:, c], w, lam_w + lam_f, target)
        E = Bu @ s
        for c in range(3):
            r[:, c] = _solve(E[:, c:c + 1] * F, L[:, c] - Pu[:, c] * E[:, c], w, residual_weight * power,
                             np.zeros(F.shape[1]))
    res = np.zeros(lit.shape)
    res[use] = F @ r
    return RelitLight(sh=s, residual=res, rms=_rms(L, (Pu + F @ r) * (Bu @ s), w), rms_fit=rms_fit,
                      iterations=iterations)


def _rms(L, M, w) -> float:
    return float(np.sqrt((w[:, None] * (L - M) ** 2).sum() / max(3.0 * w.sum(), 1e-30)))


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

    from .texture import MIN_IRRADIANCE, frame_texture

    ft = frame_texture(atlas, V, R, t, camera, rgb, sh, options, shading=shading, depth_map=depth_map)
    sh = np.asarray(sh, np.float64)
    order = 1 if sh.shape[0] == 4 else 2
    B = texel_sh_basis(atlas, V, R, t, order, per_texel=shading == "pixel")
    weight = ft.confidence * atlas.region
    if (weight > 0).sum() < 10 * B.shape[1]:
        return ft, None  # too few seen face texels to re-estimate a light: the fit's stays
    rl = relight(ft.lit, weight, B, atlas.texels(pca), atlas.points(V), sh)
    E = np.where(np.isfinite(ft.irradiance), B @ rl.sh, np.nan)
    with np.errstate(invalid="ignore"):
        ok = ft.seen & (E.min(axis=1) > MIN_IRRADIANCE)
    delit = np.full(E.shape, np.nan)
    delit[ok] = ft.lit[ok] / E[ok]
    lit = np.where(ok[:, None], ft.lit, np.nan)
    n_region = max(int(atlas.region.sum()), 1)
    return replace(ft, lit=lit, irradiance=E, delit=delit, confidence=np.where(ok, ft.confidence, 0.0),
                   blend=np.where(ok, ft.blend, 0.0),
                   coverage=float((ok & atlas.region).sum() / n_region)), rl

