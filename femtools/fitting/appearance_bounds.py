"""Physical appearance: the irradiance non-negative towards the camera, the albedo in [0, 1].

The colour is ``albedo x irradiance``, so ``(-albedo) x (-irradiance)`` renders the same image,
and nothing in the unconstrained fit keeps a channel's light positive: an albedo outside the
model's span is matched as well by a negative light times a negative albedo. These constraints
rule that out, as linear inequalities in each unknown (the irradiance ``E(n) = Y(n) l`` is linear
in the SH lighting ``l``, the albedo ``mean + basis diag(std) c`` in its coefficients ``c``):

- **light**: ``E_ch(n_j) >= 0`` in every channel at ``n_j``, a dense even sample of the
  camera-facing hemisphere (unit normals with ``n_z <= 0``, camera axes: :func:`camera_hemisphere`);
- **albedo**: ``lo <= mean + basis diag(std) c <= hi`` per channel at the constrained vertices
  (the face region, or the vertices the pixels touch).

Both hold at the start of every solve (``l = 0`` and the mean albedo are feasible), and the
solves keep them (:func:`femtools.solvers.constrained.quadratic_min_inequality` in the linear
halves and in each joint step). They pin the sign per channel: a channel whose irradiance and
albedo are both non-negative cannot be replaced by the negated pair, and ``E >= 0`` on the
hemisphere's rim and pole makes the ``l = 0`` (DC) coefficient non-negative at order 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["camera_hemisphere", "AppearanceBounds", "appearance_bounds", "light_bounds"]


@lru_cache(maxsize=8)
def _hemisphere(k: int) -> np.ndarray:
    # a ring on the rim n_z = 0, where the minimum of an irradiance over the hemisphere often
    # lies and a lattice's points are sparse (at the lattice's own spacing), then a Fibonacci
    # lattice on n_z in [-1, 0): even in area
    ring = min(int(np.ceil(np.sqrt(2.0 * np.pi * k))), k // 2)
    a = 2.0 * np.pi * np.arange(ring) / ring
    m = k - ring
    i = np.arange(m)
    z = -1.0 + i / m
    rho = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    n = np.concatenate([np.stack([np.cos(a), np.sin(a), np.zeros(ring)], axis=1),
                        np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)])
    n.setflags(write=False)
    return n


def camera_hemisphere(k: int = 4096) -> np.ndarray:
    """``(k, 3)`` unit normals evenly spread over the camera-facing hemisphere (``n_z <= 0``,
    camera axes: :mod:`femtools.geometry.sh`): about ``sqrt(2 pi k)`` of them on its rim
    ``n_z = 0``, the others a Fibonacci lattice down to the pole; read-only."""
    return _hemisphere(int(k))


@dataclass(frozen=True, eq=False)
class AppearanceBounds:
    """The inequality rows of the light and albedo constraints (module docstring).

    Attributes
    ----------
    light : (h, nb) float64 or None
        ``Y(n_j)``: ``light @ l[:, ch] >= 0`` per channel; None: the light is free.
    albedo_basis : (r, M) float64 or None
        ``basis diag(std)`` at the constrained albedo rows (vertex x channel); None: free.
    albedo_mean : (r,) float64 or None
        The mean albedo at those rows.
    lo, hi : float
        Albedo bounds.
    """

    light: np.ndarray | None
    albedo_basis: np.ndarray | None
    albedo_mean: np.ndarray | None
    lo: float = 0.0
    hi: float = 1.0

    @classmethod
    def build(cls, order: int, *, light_normals: int, mean=None, basis=None, std=None, vertices=None,
              lo: float = 0.0, hi: float = 1.0) -> "AppearanceBounds":
        """Rows for SH ``order`` with ``light_normals`` hemisphere normals (0: light free) and,
        given the albedo model ``(mean (n, 3), basis (3n, M), std (M,))`` and the constrained
        ``vertices`` (indices or an ``(n,)`` mask), the albedo rows (no model: albedo free)."""
        from ..geometry.sh import sh_basis

        Y = sh_basis(camera_hemisphere(light_normals), order) if light_normals > 0 else None
        if mean is None or vertices is None:
            return cls(Y, None, None, lo, hi)
        v = np.asarray(vertices)
        v = np.flatnonzero(v) if v.dtype == bool else v.astype(np.int64)
        rows = (3 * v[:, None] + np.arange(3)).ravel()
        return cls(Y, np.asarray(basis)[rows] * np.asarray(std)[None, :], np.asarray(mean).reshape(-1)[rows], lo, hi)

    @property
    def has_light(self) -> bool:
        return self.light is not None

    @property
    def has_albedo(self) -> bool:
        return self.albedo_basis is not None

    def albedo_rows(self, c: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(C, d)`` with ``C dc >= d`` the albedo bounds on a step ``dc`` from ``c`` (the
        coefficients themselves when ``c`` is None)."""
        a = self.albedo_mean if c is None else self.albedo_mean + self.albedo_basis @ c
        C = self.__dict__.get("_albedo_stack")
        if C is None:  # the same at every point: stacked once, kept (as _joint_matrix)
            C = np.vstack([self.albedo_basis, -self.albedo_basis])
            self.__dict__["_albedo_stack"] = C
        return C, np.concatenate([self.lo - a, a - self.hi])

    def light_rows(self, l_ch: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(C, d)`` with ``C dl >= d`` the non-negative irradiance of one channel on a step
        ``dl`` from ``l_ch (nb,)`` (the coefficients themselves when None)."""
        d = np.zeros(len(self.light)) if l_ch is None else -(self.light @ l_ch)
        return self.light, d

    def joint_rows(self, l: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(C, d)`` of a joint step ``[dl[:, 0], dl[:, 1], dl[:, 2], dc]`` from ``(l, c)`` (``C``
        is the same at every point: built once, kept)."""
        nb, M = l.shape[0], len(c)
        C = self._joint_matrix(nb, M)
        rhs = [self.light_rows(l[:, ch])[1] for ch in range(3)] if self.has_light else []
        if self.has_albedo:
            rhs.append(self.albedo_rows(c)[1])
        return C, np.concatenate(rhs) if rhs else np.zeros(0)

    def _joint_matrix(self, nb: int, M: int) -> np.ndarray:
        kept = self.__dict__.get("_joint")
        if kept is not None and kept.shape[1] == 3 * nb + M:
            return kept
        blocks = []
        if self.has_light:
            for ch in range(3):
                C = np.zeros((len(self.light), 3 * nb + M))
                C[:, ch * nb:(ch + 1) * nb] = self.light
                blocks.append(C)
        if self.has_albedo:
            C = np.zeros((2 * len(self.albedo_basis), 3 * nb + M))
            C[:, 3 * nb:] = self.albedo_rows()[0]
            blocks.append(C)
        C = np.vstack(blocks) if blocks else np.zeros((0, 3 * nb + M))
        object.__setattr__(self, "_joint", C)  # a cache on the frozen instance, not state
        return C


def light_bounds(options) -> AppearanceBounds | None:
    """The lighting's constraint alone for :class:`~.appearance.AppearanceOptions` ``options``
    (its ``order`` and ``light_normals``; None when 0): for the lighting fits with the albedo
    fixed outside :func:`~.appearance.fit_appearance` (the tracker's per-frame light)."""
    if not options.light_normals:
        return None
    return AppearanceBounds.build(options.order, light_normals=options.light_normals)


def appearance_bounds(options, mean: np.ndarray, basis: np.ndarray, std: np.ndarray,
                      vertices: np.ndarray) -> AppearanceBounds | None:
    """The constraints :class:`~.appearance.AppearanceOptions` ``options`` asks for, or None.

    Parameters
    ----------
    options : AppearanceOptions
        ``order``, ``light_normals`` and ``albedo_in_range``.
    mean : (n, 3) float64
    basis : (3n, M)
    std : (M,)
        The albedo model.
    vertices : (n,) bool or (v,) int
        The vertices whose albedo is kept in [0, 1].

    Raises
    ------
    InputError
        ``vertices`` do not index the model, or its mean lies outside [0, 1] at one of them
        (no albedo of the model is then in range to start from).
    """
    from ..errors import InputError

    if options.light_normals == 0 and not options.albedo_in_range:
        return None
    v = np.asarray(vertices)
    if v.dtype == bool and v.shape != (len(mean),):
        raise InputError("bound_vertices", f"expected a ({len(mean)},) mask, got {v.shape}")
    if v.dtype != bool and v.size and (v.min() < 0 or v.max() >= len(mean)):
        raise InputError("bound_vertices", f"vertex ids outside 0..{len(mean) - 1}")
    model = dict(mean=mean, basis=basis, std=std, vertices=v) if options.albedo_in_range else {}
    b = AppearanceBounds.build(options.order, light_normals=options.light_normals, **model)
    if b.has_albedo and not ((b.albedo_mean >= b.lo) & (b.albedo_mean <= b.hi)).all():
        raise InputError("albedo model", f"its mean lies outside [{b.lo:g}, {b.hi:g}] at a bounded vertex: no "
                                         f"albedo in range to start from (albedo_in_range=false fits it unbounded)")
    return b
