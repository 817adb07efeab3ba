"""HOSVD of a face-shape tensor through its small mode Gram matrices (paper II-A, eq. 1-2).

The tensor ``T`` is ``(I, E, n, 3) float32`` (identities, expressions, vertices, xyz), seen as
the third-order tensor ``(I, E, 3n)`` of the paper (mode 1 = vertex coordinates, mode 2 =
identity, mode 3 = expression; here stored identity-first). Following FaceWarehouse and the
paper, the vertex mode is **not** reduced and **no mean is subtracted**: ``T = C x2 U_id x3
U_exp`` with orthonormal ``U_id (I, I)`` and ``U_exp (E, E)``.

Why Gram matrices: the mode-2 unfolding is ``I x (E * 3n)`` (150 x 1.6 million on
FaceWarehouse); its left singular vectors are the eigenvectors of the ``I x I`` Gram matrix
``T_(2) T_(2)^T``, which is accumulated slab by slab over the vertex axis in float64 without
ever forming the unfolding, a float64 copy of the tensor, or an SVD of a wide matrix. The
squared condition number costs nothing that matters here: a singular value below
``sqrt(eps) * sigma_1`` (about 1e-8 relative) is lost, far below geometric noise.

Sign convention: each eigenvector is flipped so that its entry of largest magnitude is
positive (the first such entry on ties), so two builds of the same data give the same factors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from ..errors import InputError

__all__ = [
    "HosvdResult",
    "check_tensor",
    "chunk_vertices",
    "iter_slabs",
    "mode_grams",
    "eigenbasis",
    "mode_product_core",
    "hosvd",
]

Progress = Callable[..., None]

#: Default working-set size of one float64 vertex slab (bytes).
DEFAULT_CHUNK_BYTES = 64 * 1024 * 1024


@dataclass(frozen=True, eq=False)
class HosvdResult:
    """The HOSVD factors of a tensor, full bases plus the truncated core.

    Attributes
    ----------
    core : (K_id, K_exp, 3n) float32, mm
        Reduced core ``C_r = T x2 U_id[:, :K_id]^T x3 U_exp[:, :K_exp]^T``.
    U_id : (I, I) float64
        All identity-mode eigenvectors, columns by decreasing singular value.
    U_exp : (E, E) float64
        All expression-mode eigenvectors.
    sv_id : (I,) float64, mm
        Mode-2 singular values (square roots of the Gram eigenvalues, clipped at 0).
    sv_exp : (E,) float64, mm
        Mode-3 singular values.
    id_dims, exp_dims : int
        Truncation actually used (requested values clipped to ``I`` and ``E``).
    """

    core: np.ndarray
    U_id: np.ndarray
    U_exp: np.ndarray
    sv_id: np.ndarray
    sv_exp: np.ndarray
    id_dims: int
    exp_dims: int


def check_tensor(tensor: np.ndarray, name: str = "tensor") -> np.ndarray:
    """Validate a shape tensor and return it unchanged (never copied, any strides).

    Parameters
    ----------
    tensor : (I, E, n, 3) float32 (or any real float), mm; ``np.memmap`` or a lazy
        :class:`~femtools.datasets.stacked.TesterStack` allowed
    name : str
        Name used in error messages (a file path when the tensor came from one).

    Returns
    -------
    (I, E, n, 3) array or TesterStack
        ``tensor`` itself (array-likes other than those converted with ``np.asarray``).

    Raises
    ------
    InputError
        Wrong rank, last axis not 3, fewer than 2 identities or expressions, no vertices,
        non-float dtype.
    """
    # A lazy tensor (femtools.datasets.stacked.TesterStack: shape, dtype, slab indexing) is
    # used as it is: the model code only ever reads vertex slabs.
    lazy = all(hasattr(tensor, a) for a in ("shape", "dtype", "ndim", "__getitem__"))
    if not isinstance(tensor, np.ndarray) and not lazy:
        tensor = np.asarray(tensor)
    if tensor.ndim != 4 or tensor.shape[3] != 3:
        raise InputError(name, f"expected an (I, E, n, 3) tensor, got shape {tensor.shape}")
    I, E, n, _ = tensor.shape
    if I < 2 or E < 2:
        raise InputError(name, f"need at least 2 identities and 2 expressions, got {I} x {E}")
    if n < 1:
        raise InputError(name, "tensor has no vertices")
    if tensor.dtype.kind != "f":
        raise InputError(name, f"expected a float tensor, got dtype {tensor.dtype}")
    return tensor


def chunk_vertices(I: int, E: int, n: int, chunk_bytes: int = DEFAULT_CHUNK_BYTES) -> list[slice]:
    """Slices of the vertex axis so that one ``(I, E, c, 3)`` float64 slab fits ``chunk_bytes``."""
    step = max(1, int(chunk_bytes) // (I * E * 3 * 8))
    return [slice(a, min(a + step, n)) for a in range(0, n, step)]


def iter_slabs(
    tensor: np.ndarray, chunks: list[slice], vertices: np.ndarray | None = None
) -> Iterator[tuple[slice, np.ndarray]]:
    """Yield ``(slice, X)`` with ``X (I, E, 3c) float64`` the slab of each vertex chunk, mm.

    The slabs are the only place the tensor is ever widened to float64. They share one
    preallocated buffer (so ``X`` is only valid until the next iteration): fresh large
    allocations cost a page fault per 4 KiB, which on small VMs is slower than the arithmetic.
    Any strides work (memmaps, transposed views) without copying the whole tensor.

    Parameters
    ----------
    tensor : (I, E, n, 3) float
    chunks : list of slice
        Ranges of the vertex axis, or of ``vertices`` when given.
    vertices : (k,) int64 or None
        Gather these vertices instead of ranges (sorted gives the best locality).
    """
    I, E = tensor.shape[:2]
    biggest = max((sl.stop - sl.start for sl in chunks), default=0)
    buf = np.empty(I * E * biggest * 3)
    gather = getattr(tensor, "copy_slab_to", None)  # lazy tensors fill the slab directly
    for sl in chunks:
        c = sl.stop - sl.start
        X = buf[: I * E * c * 3].reshape(I, E, c, 3)
        key = sl if vertices is None else vertices[sl]
        if gather is not None:
            gather(X, key)
        else:
            np.copyto(X, tensor[:, :, key])
        yield sl, X.reshape(I, E, 3 * c)


def _finite_or_raise(X: np.ndarray, name: str, vertices: slice) -> None:
    what = "NaN or infinite values" if not np.isfinite(X).all() else "values too large to square in float64"
    raise InputError(name, f"tensor holds {what} (vertices {vertices.start}..{vertices.stop - 1})")


def mode_grams(
    tensor: np.ndarray,
    *,
    chunk_bytes: int = DEFAULT_CHUNK_BYTES,
    progress: Progress | None = None,
    name: str = "tensor",
    on_slab: Callable[[slice, np.ndarray], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Identity and expression Gram matrices, accumulated in float64 over vertex slabs.

    Parameters
    ----------
    tensor : (I, E, n, 3) float, mm
    chunk_bytes : int
        Size of one float64 slab.
    progress : callable(done, total, label) or None
    name : str
        Name for error messages.
    on_slab : callable(vertex_slice, X) or None
        Called with each float64 slab ``X (I, E, 3c)`` (valid only during the call), so a
        caller can gather what it needs (a QA vertex sample) without another pass.

    Returns
    -------
    G_id : (I, I) float64, mm^2
        ``G_id[i, j] = <T[i], T[j]>`` (mode-2 unfolding times its transpose).
    G_exp : (E, E) float64, mm^2
        ``G_exp[e, f] = sum_i <T[i, e], T[i, f]>``.

    Raises
    ------
    InputError
        Bad shape, or NaN / infinite values.
    """
    T = check_tensor(tensor, name)
    I, E, n, _ = T.shape
    G_id = np.zeros((I, I))
    G_exp = np.zeros((E, E))
    chunks = chunk_vertices(I, E, n, chunk_bytes)
    for k, (sl, X) in enumerate(iter_slabs(T, chunks)):
        X2 = X.reshape(I, -1)
        g = X2 @ X2.T  # numpy dispatches A @ A.T to syrk (half the flops)
        # The trace is the slab's sum of squares: NaN/inf anywhere makes it non-finite, so
        # this locates bad values without another pass over the slab.
        if not np.isfinite(np.trace(g)):
            _finite_or_raise(X, name, sl)
        G_id += g
        G_exp += np.matmul(X, X.transpose(0, 2, 1)).sum(axis=0)
        if on_slab is not None:
            on_slab(sl, X)
        if progress is not None:
            progress(k + 1, len(chunks), "mode Gram matrices")
    # Symmetrise away round-off so eigh sees an exactly symmetric matrix.
    return (G_id + G_id.T) / 2, (G_exp + G_exp.T) / 2


def eigenbasis(G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvectors of a Gram matrix by decreasing eigenvalue, with a fixed sign convention.

    Parameters
    ----------
    G : (k, k) float64, symmetric positive semi-definite

    Returns
    -------
    U : (k, k) float64
        Orthonormal columns; each column's largest-magnitude entry is positive.
    sv : (k,) float64
        Singular values ``sqrt(max(eigenvalue, 0))``, decreasing.
    """
    w, U = np.linalg.eigh(G)
    order = np.argsort(w)[::-1]
    w, U = w[order], U[:, order]
    lead = U[np.argmax(np.abs(U), axis=0), np.arange(U.shape[1])]
    U = U * np.where(lead < 0, -1.0, 1.0)
    return np.ascontiguousarray(U), np.sqrt(np.clip(w, 0.0, None))


def mode_product_core(
    tensor: np.ndarray,
    A_id: np.ndarray,
    A_exp: np.ndarray,
    *,
    vertices: np.ndarray | None = None,
    chunk_bytes: int = DEFAULT_CHUNK_BYTES,
    dtype=np.float32,
    progress: Progress | None = None,
    name: str = "tensor",
    on_slab: Callable[[slice, np.ndarray, np.ndarray], None] | None = None,
) -> np.ndarray:
    """``T x2 A_id^T x3 A_exp^T`` over vertex slabs: the (reduced) core tensor.

    Parameters
    ----------
    tensor : (I, E, n, 3) float, mm
    A_id : (I, a) float64
        Identity-mode factor (e.g. the first ``K_id`` columns of ``U_id``).
    A_exp : (E, b) float64
        Expression-mode factor.
    vertices : (c,) int64 or None
        Subset of vertices to compute (all when None); the output holds their ``3c`` columns.
    chunk_bytes : int
    dtype : numpy dtype
        Output dtype (float32 for a stored core).
    progress : callable(done, total, label) or None
    on_slab : callable(vertex_slice, X, core_block) or None
        Called with each float64 slab ``X (I, E, 3c)`` and its float64 core block
        ``(a, b, 3c)`` (valid only during the call): reconstruction QA reuses them.

    Returns
    -------
    (a, b, 3c) array of ``dtype``, mm
    """
    T = check_tensor(tensor, name)
    I, E, n, _ = T.shape
    A_id = np.asarray(A_id, dtype=np.float64)
    A_exp = np.asarray(A_exp, dtype=np.float64)
    if A_id.shape[0] != I or A_exp.shape[0] != E:
        raise InputError(name, f"factors {A_id.shape}, {A_exp.shape} do not match tensor {T.shape[:2]}")
    a, b = A_id.shape[1], A_exp.shape[1]
    if vertices is not None:
        vertices = np.asarray(vertices, dtype=np.int64)
    n_out = n if vertices is None else len(vertices)
    out = np.empty((a, b, 3 * n_out), dtype=dtype)
    chunks = chunk_vertices(I, E, n_out, chunk_bytes)
    At_exp = np.ascontiguousarray(A_exp.T)
    for k, (sl, X) in enumerate(iter_slabs(T, chunks, vertices)):
        c = X.shape[2]
        Y = (A_id.T @ X.reshape(I, E * c)).reshape(a, E, c)
        block = np.matmul(At_exp, Y)
        out[:, :, 3 * sl.start : 3 * sl.stop] = block
        if on_slab is not None:
            on_slab(sl, X, block)
        if progress is not None:
            progress(k + 1, len(chunks), "core tensor")
    return out


def hosvd(
    tensor: np.ndarray,
    id_dims: int = 50,
    exp_dims: int = 25,
    *,
    chunk_bytes: int = DEFAULT_CHUNK_BYTES,
    progress: Progress | None = None,
    name: str = "tensor",
) -> HosvdResult:
    """Truncated HOSVD ``T ~ C_r x2 U_id[:, :K_id] x3 U_exp[:, :K_exp]`` (paper eq. 1-2).

    Parameters
    ----------
    tensor : (I, E, n, 3) float32, mm; may be an ``np.memmap`` (read twice, slab by slab)
    id_dims, exp_dims : int
        Requested truncation; clipped to ``I`` and ``E``.
    chunk_bytes : int
        Size of one float64 working slab; peak extra memory is a few slabs plus the core.
    progress : callable(done, total, label) or None
    name : str
        Name for error messages.

    Returns
    -------
    HosvdResult
    """
    if id_dims < 1 or exp_dims < 1:
        raise InputError(name, f"id_dims and exp_dims must be >= 1, got {id_dims}, {exp_dims}")
    G_id, G_exp = mode_grams(tensor, chunk_bytes=chunk_bytes, progress=progress, name=name)
    U_id, sv_id = eigenbasis(G_id)
    U_exp, sv_exp = eigenbasis(G_exp)
    K_id, K_exp = min(int(id_dims), len(sv_id)), min(int(exp_dims), len(sv_exp))
    core = mode_product_core(
        tensor, U_id[:, :K_id], U_exp[:, :K_exp], chunk_bytes=chunk_bytes, progress=progress, name=name
    )
    return HosvdResult(core, U_id, U_exp, sv_id, sv_exp, K_id, K_exp)
