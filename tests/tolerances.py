"""Tolerances for comparing two float32 evaluations of the same model product.

A bilinear synthesis ``S = C x2 alpha x3 beta`` is one float32 GEMV or GEMM over the
``K = K_id * K_exp`` rows of the core. The order in which a BLAS kernel sums those ``K``
products depends on the CPU (its kernel and vector width), on the batch shape (GEMV for one
face, GEMM for several), on the memory layout of the operand (a gathered ``vertices=`` subset
against contiguous level rows) and on the thread count. Two such evaluations are therefore
equal only up to rounding, and how much they differ on this machine says little about another.

:func:`synthesis_atol` is a bound that holds for any order: each float32 sum of ``K`` rounded
products is within ``gamma_K * sum_k |w_k C_kj|`` of the exact value, ``gamma_K = K u / (1 - K u)``
with ``u = 2**-24`` (Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed., eq. 3.5
and section 4.2), so two evaluations differ by at most twice that. Typical differences are
~50 times smaller (random rounding errors grow like ``sqrt(K)``); the bound is what makes a
test hold on a CPU whose kernel sums in another order.
"""

from __future__ import annotations

import numpy as np

#: unit roundoff of float32 (half the machine epsilon)
U32 = float(np.finfo(np.float32).eps) / 2


def synthesis_atol(model, alpha, beta) -> float:
    """Largest difference, mm, between two float32 syntheses of ``alpha, beta`` that sum the
    core's ``K`` products in different orders: ``2 gamma_K max_j sum_k |w_k C_kj|``.

    Parameters
    ----------
    model : femtools.model.BilinearModel
    alpha : (K_id,) or (B, K_id) float
    beta : (K_exp,) or (B, K_exp) float

    Returns
    -------
    float
        The bound over every vertex coordinate (and every face of a batch).
    """
    a, b = np.atleast_2d(np.asarray(alpha, np.float64)), np.atleast_2d(np.asarray(beta, np.float64))
    n = max(len(a), len(b))
    a, b = np.broadcast_to(a, (n, a.shape[1])), np.broadcast_to(b, (n, b.shape[1]))
    K = model.id_dims * model.exp_dims
    # the weights as synthesize casts them: their own rounding is the same on both sides
    w = np.abs(np.einsum("ba,bc->bac", a, b).reshape(n, K).astype(np.float32))
    C = np.abs(np.asarray(model.core, np.float64).reshape(K, -1))
    gamma = K * U32 / (1 - K * U32)
    return float(2 * gamma * (w.astype(np.float64) @ C).max())
