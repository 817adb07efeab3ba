"""The bilinear face shape model (paper II-A): reduced core, factors, priors, synthesis.

A face is ``S = C_r x2 alpha x3 beta`` (eq. 3): ``alpha (K_id,)`` identity and ``beta
(K_exp,)`` expression weights contracted with the reduced core ``C_r (K_id, K_exp, 3n)``. The
training mesh ``(i, e)`` is reproduced (up to truncation) by ``alpha = U_id[i]``, ``beta =
U_exp[e]``. There is **no mean shape**: like FaceWarehouse's bilinear model, the HOSVD is of
the raw tensor, so the first identity and expression modes carry the average face.

Priors ("derived from matrices U_id and U_exp"): ``mu_alpha, sigma_alpha`` are the mean and
sample standard deviation (``ddof=1``) over the rows of the truncated ``U_id``; likewise
``mu_beta, sigma_beta`` over the rows of ``U_exp``. Because each column of ``U`` is a unit
vector, ``mu_k^2 + sigma_k^2 (I-1)/I = 1/I`` for every mode ``k``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..arrays import readonly_view
from ..errors import InputError, OptionsError
from ..options import Range
from .decomposition import HosvdResult, hosvd

__all__ = ["BuildOptions", "BilinearModel", "compute_priors", "model_from_hosvd", "build_bilinear", "bilinear_jacobians"]


@dataclass(frozen=True, kw_only=True)
class BuildOptions:
    """Options of :func:`build_bilinear` (defaults from the paper)."""

    id_dims: int = field(default=50, metadata={"help": "identity dimensions kept (paper: 50); clipped to the number of identities",
                                                   "range": Range(min=1)})
    exp_dims: int = field(default=25, metadata={"help": "expression dimensions kept (paper: 25); clipped to the number of expressions",
                                                   "range": Range(min=1)})
    chunk_mib: int = field(default=64, metadata={"help": "size of one float64 vertex slab in MiB (memory / speed trade-off)",
                                                   "range": Range(min=1)})

    def __post_init__(self):
        for name in ("id_dims", "exp_dims", "chunk_mib"):
            if int(getattr(self, name)) < 1:
                raise OptionsError(f"{name} must be >= 1, got {getattr(self, name)}")


def _readonly(a: Any, dtype=None) -> np.ndarray | None:
    return None if a is None else readonly_view(a, dtype)


def compute_priors(U_id: np.ndarray, U_exp: np.ndarray) -> dict[str, np.ndarray]:
    """Gaussian priors of the parameters from the rows of the truncated factors.

    Parameters
    ----------
    U_id : (I, K_id) float64
    U_exp : (E, K_exp) float64

    Returns
    -------
    dict
        ``mu_alpha, sigma_alpha (K_id,)``, ``mu_beta, sigma_beta (K_exp,)`` float64; sigma
        with ``ddof=1`` (``I, E >= 2``).
    """
    return {
        "mu_alpha": U_id.mean(axis=0),
        "sigma_alpha": U_id.std(axis=0, ddof=1),
        "mu_beta": U_exp.mean(axis=0),
        "sigma_beta": U_exp.std(axis=0, ddof=1),
    }


@dataclass(frozen=True, eq=False)
class BilinearModel:
    """A bilinear shape model (arrays stored read-only).

    Attributes
    ----------
    core : (K_id, K_exp, 3n) float32, mm
        Reduced core tensor ``C_r``; vertex axis flattened ``x0, y0, z0, x1, ...``.
    U_id : (I, K_id) float64
        Truncated identity factor; row ``i`` is the ``alpha`` of training identity ``i``.
    U_exp : (E, K_exp) float64
        Truncated expression factor; row ``e`` is the ``beta`` of training expression ``e``.
    sv_id : (I,) float64, mm
        Full identity-mode spectrum (singular values, decreasing).
    sv_exp : (E,) float64, mm
        Full expression-mode spectrum.
    mu_alpha, sigma_alpha : (K_id,) float64
    mu_beta, sigma_beta : (K_exp,) float64
    faces : (m, 3) int64
        Triangulated template, CCW.
    template_faces : (q, k) int64 or None
        Template polygons as in the OBJ (quads for FaceWarehouse).
    uv : (t, 2) float64 or None
        Template texture coordinates.
    faces_uv : (q, k) int64 or None
        uv index of each polygon corner.
    tester_names : tuple of str
        Identity names, in ``U_id`` row order.
    build_info : dict
        How it was built (options, clipping, ranks, timings, source).
    """

    core: np.ndarray
    U_id: np.ndarray
    U_exp: np.ndarray
    sv_id: np.ndarray
    sv_exp: np.ndarray
    mu_alpha: np.ndarray
    sigma_alpha: np.ndarray
    mu_beta: np.ndarray
    sigma_beta: np.ndarray
    faces: np.ndarray
    template_faces: np.ndarray | None = None
    uv: np.ndarray | None = None
    faces_uv: np.ndarray | None = None
    tester_names: tuple[str, ...] = ()
    build_info: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.core.ndim != 3 or self.core.shape[2] % 3:
            raise InputError("core", f"expected (K_id, K_exp, 3n), got {self.core.shape}")
        K_id, K_exp, m = self.core.shape
        n = m // 3
        expect = {"U_id": (None, K_id), "U_exp": (None, K_exp), "mu_alpha": (K_id,),
                  "sigma_alpha": (K_id,), "mu_beta": (K_exp,), "sigma_beta": (K_exp,)}
        for name, shape in expect.items():
            a = getattr(self, name)
            if a.ndim != len(shape) or any(s is not None and s != t for s, t in zip(shape, a.shape)):
                raise InputError(name, f"shape {a.shape} does not match core {self.core.shape}")
        object.__setattr__(self, "core", _readonly(self.core))
        for name in ("U_id", "U_exp", "sv_id", "sv_exp", "mu_alpha", "sigma_alpha", "mu_beta", "sigma_beta"):
            object.__setattr__(self, name, _readonly(getattr(self, name), np.float64))
        F = _readonly(self.faces, np.int64)
        if F.ndim != 2 or F.shape[1] != 3 or (F.size and (F.min() < 0 or F.max() >= n)):
            raise InputError("faces", f"expected (m, 3) indices into {n} vertices")
        object.__setattr__(self, "faces", F)
        for name, dt in (("template_faces", np.int64), ("uv", np.float64), ("faces_uv", np.int64)):
            object.__setattr__(self, name, _readonly(getattr(self, name), dt))
        object.__setattr__(self, "tester_names", tuple(str(t) for t in self.tester_names))

    # ------------------------------------------------------------------ sizes
    @property
    def n_vertices(self) -> int:
        return int(self.core.shape[2] // 3)

    @property
    def id_dims(self) -> int:
        return int(self.core.shape[0])

    @property
    def exp_dims(self) -> int:
        return int(self.core.shape[1])

    @property
    def n_identities(self) -> int:
        return int(self.U_id.shape[0])

    @property
    def n_expressions(self) -> int:
        return int(self.U_exp.shape[0])

    # ------------------------------------------------------------------ synthesis
    def _core_rows(self, vertices: Sequence[int] | np.ndarray | None) -> np.ndarray:
        if vertices is None:
            return self.core
        v = np.asarray(vertices, dtype=np.int64).ravel()
        if v.size and (v.min() < 0 or v.max() >= self.n_vertices):
            raise InputError("vertices", f"indices outside [0, {self.n_vertices})")
        cols = (3 * v[:, None] + np.arange(3)).ravel()
        return np.asarray(self.core[:, :, cols], dtype=np.float64)  # small: exact arithmetic

    def core_rows(self, vertices: Sequence[int] | np.ndarray) -> np.ndarray:
        """The core restricted to some vertices, ``(K_id, K_exp, 3k) float64`` (``C_{r,i}`` of eq. 5)."""
        return self._core_rows(vertices)

    def synthesize(self, alpha: np.ndarray, beta: np.ndarray, *, vertices=None) -> np.ndarray:
        """``S = C_r x2 alpha x3 beta`` (paper eq. 3).

        Parameters
        ----------
        alpha : (K_id,) or (B, K_id) float
        beta : (K_exp,) or (B, K_exp) float
        vertices : (k,) int64 or None
            Only these vertices (landmarks); all when None.

        Returns
        -------
        (n, 3) or (B, n, 3) float64, mm
        """
        a = np.asarray(alpha, dtype=np.float64)
        b = np.asarray(beta, dtype=np.float64)
        single = a.ndim == 1 and b.ndim == 1
        a2, b2 = np.atleast_2d(a), np.atleast_2d(b)
        if a2.shape[1] != self.id_dims or b2.shape[1] != self.exp_dims:
            raise InputError("alpha/beta", f"expected {self.id_dims} and {self.exp_dims} weights, "
                             f"got {a2.shape[1]} and {b2.shape[1]}")
        if len(a2) != len(b2) and 1 not in (len(a2), len(b2)):
            raise InputError("alpha/beta", f"batch sizes {len(a2)} and {len(b2)} differ")
        B = max(len(a2), len(b2))
        a2 = np.broadcast_to(a2, (B, self.id_dims))
        b2 = np.broadcast_to(b2, (B, self.exp_dims))
        core = self._core_rows(vertices)
        C2 = core.reshape(self.id_dims * self.exp_dims, -1)
        # One GEMM against the flattened core with the outer products alpha (x) beta; for the
        # full core the weights are cast to its float32 so the 173 MB core is never widened
        # (relative error ~1e-7, i.e. ~1e-5 mm on a head).
        W = np.einsum("ba,bc->bac", a2, b2).reshape(B, -1).astype(C2.dtype)
        S = (W @ C2).astype(np.float64).reshape(B, -1, 3)
        return S[0] if single else S

    def synthesize_training(self, i: int, e: int) -> np.ndarray:
        """Reconstruction of training mesh ``(i, e)``: ``alpha = U_id[i]``, ``beta = U_exp[e]``; ``(n, 3)`` mm."""
        return self.synthesize(self.U_id[i], self.U_exp[e])

    def identity_basis(self, beta: np.ndarray, *, vertices=None) -> np.ndarray:
        """Linear map of ``alpha`` at fixed ``beta``: ``S.ravel() = A @ alpha``.

        Parameters
        ----------
        beta : (K_exp,) float
        vertices : (k,) int64 or None
            Rows of these vertices only (``3k`` rows, ``x, y, z`` per vertex).

        Returns
        -------
        A : (3n, K_id) or (3k, K_id) float64
        """
        core = self._core_rows(vertices)
        b = np.asarray(beta, dtype=core.dtype).reshape(self.exp_dims)
        return np.matmul(b, core).T.astype(np.float64)  # batched over K_id: (K_id, 3n)

    def expression_basis(self, alpha: np.ndarray, *, vertices=None) -> np.ndarray:
        """Linear map of ``beta`` at fixed ``alpha``: ``S.ravel() = B @ beta``; ``(3n or 3k, K_exp)`` float64."""
        core = self._core_rows(vertices)
        a = np.asarray(alpha, dtype=core.dtype).reshape(self.id_dims)
        return (a @ core.reshape(self.id_dims, -1)).reshape(self.exp_dims, -1).T.astype(np.float64)

    def project(self, V: np.ndarray, **kwargs) -> "ProjectionResult":  # noqa: F821
        """Best ``alpha, beta`` for a mesh in the model's vertex order, rigidly aligned to the model
        unless ``rigid=True`` (then ``R, t`` too); see :func:`femtools.model.projection.project`.
        Warns :class:`~femtools.model.projection.ProjectionWarning` when it does not converge."""
        from .projection import project

        return project(self, V, **kwargs)


def model_from_hosvd(
    h: HosvdResult,
    faces: np.ndarray,
    *,
    template_faces=None,
    uv=None,
    faces_uv=None,
    tester_names: Sequence[str] = (),
    build_info: dict | None = None,
) -> BilinearModel:
    """Assemble a :class:`BilinearModel` from HOSVD factors (truncating ``U`` and adding priors)."""
    U_id = h.U_id[:, : h.id_dims]
    U_exp = h.U_exp[:, : h.exp_dims]
    return BilinearModel(core=h.core, U_id=U_id, U_exp=U_exp, sv_id=h.sv_id, sv_exp=h.sv_exp,
                         **compute_priors(U_id, U_exp), faces=faces, template_faces=template_faces,
                         uv=uv, faces_uv=faces_uv, tester_names=tuple(tester_names),
                         build_info=dict(build_info or {}))


def hosvd_info(h: HosvdResult, options: BuildOptions, n_identities: int, n_expressions: int) -> dict:
    """Build metadata: requested vs used dims, numerical ranks, conventions."""
    def rank(sv):
        return int((sv > sv[0] * 1e-7).sum()) if sv.size and sv[0] > 0 else 0

    return {
        "method": "HOSVD via eigendecomposition of the mode Gram matrices (float64)",
        "mean_subtracted": False,
        "vertex_mode_reduced": False,
        "sign_convention": "largest-magnitude entry of each eigenvector is positive",
        "options": dataclasses.asdict(options),
        "n_identities": int(n_identities),
        "n_expressions": int(n_expressions),
        "id_dims_requested": int(options.id_dims),
        "exp_dims_requested": int(options.exp_dims),
        "id_dims": int(h.id_dims),
        "exp_dims": int(h.exp_dims),
        "clipped": bool(h.id_dims < options.id_dims or h.exp_dims < options.exp_dims),
        "rank_id": rank(h.sv_id),
        "rank_exp": rank(h.sv_exp),
        "priors": "mean and std (ddof=1) over rows of the truncated U_id / U_exp",
    }


def build_bilinear(
    tensor: np.ndarray,
    options: BuildOptions | None = None,
    *,
    faces: np.ndarray | None = None,
    template_faces=None,
    uv=None,
    faces_uv=None,
    tester_names: Sequence[str] = (),
    progress=None,
    name: str = "tensor",
) -> BilinearModel:
    """Build the bilinear model of a shape tensor (paper II-A).

    Parameters
    ----------
    tensor : (I, E, n, 3) float32, mm; may be an ``np.memmap``
    options : BuildOptions or None
    faces : (m, 3) int64 or None
        Triangulated template (an empty face list when None).
    template_faces, uv, faces_uv : optional template polygons and texture coordinates
    tester_names : sequence of str
    progress : callable(done, total, label) or None
    name : str
        Name for error messages.

    Returns
    -------
    BilinearModel
    """
    options = options or BuildOptions()
    h = hosvd(tensor, options.id_dims, options.exp_dims, chunk_bytes=options.chunk_mib << 20,
              progress=progress, name=name)
    info = hosvd_info(h, options, tensor.shape[0], tensor.shape[1])
    return model_from_hosvd(h, np.zeros((0, 3), np.int64) if faces is None else faces,
                            template_faces=template_faces, uv=uv, faces_uv=faces_uv,
                            tester_names=tester_names, build_info=info)


def bilinear_jacobians(core: np.ndarray, alpha: np.ndarray | None, beta: np.ndarray | None):
    """Contract a (row-restricted) bilinear core with the weights: shape and its two Jacobians.

    Parameters
    ----------
    core : (K_id, K_exp, 3k) float32 or float64, mm
        ``BilinearModel.core`` (float32; contracted in float32 so the full core is never
        widened, ~1e-7 relative rounding) or ``BilinearModel.core_rows`` (float64).
    alpha : (K_id,) float or None
        When None, ``dS/dbeta`` and ``S`` are not computed.
    beta : (K_exp,) float or None
        When None, ``dS/dalpha`` and ``S`` are not computed (``S = dS/dalpha @ alpha``).

    Returns
    -------
    S : (3k,) float64 or None
        ``C x2 alpha x3 beta`` (needs both weights).
    dS_dalpha : (3k, K_id) or None
        ``C x3 beta``; the transpose of a C-contiguous ``(K_id, 3k)`` array (core dtype).
    dS_dbeta : (3k, K_exp) or None
        ``C x2 alpha``; likewise the transpose of a ``(K_exp, 3k)`` array.
    """
    K1, K2, m = core.shape
    dt = core.dtype
    A = B = S = None
    if beta is not None:
        b = np.asarray(beta, dtype=dt).reshape(K2)
        A = np.empty((K1, m), dtype=dt)
        # one GEMV per identity slab (each (K_exp, 3k), contiguous): ~one pass over the core,
        # where numpy's batched matmul of a vector with the 3-D core is ~20x slower
        for i in range(K1):
            np.dot(b, core[i], out=A[i])
    if alpha is not None:
        a = np.asarray(alpha, dtype=dt).reshape(K1)
        B = (a @ core.reshape(K1, K2 * m)).reshape(K2, m)
        if beta is not None:
            S = np.asarray(alpha, dtype=np.float64) @ A if dt == np.float64 else \
                (np.asarray(alpha, dtype=np.float64) @ A.astype(np.float64))
    return S, (None if A is None else A.T), (None if B is None else B.T)
