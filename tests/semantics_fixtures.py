"""Tiny known-geometry fixtures of the semantics tests: the synthetic template at low resolution
and a flat grid mesh with hand-placed semantics."""

from __future__ import annotations

import functools

import numpy as np

from femtools.semantics.schema import CONTOUR_NAMES, INNER49_NAMES, Semantics


@functools.cache
def template(n: int = 1500):
    from femtools.synth.template import build_template

    return build_template(n)


@functools.cache
def synthetic(n: int = 1500) -> Semantics:
    from femtools.semantics.synthetic import synthetic_semantics

    return synthetic_semantics(template(n))


def grid(nx: int = 20, ny: int = 21, h: float = 2.0):
    """A flat ``nx x ny`` vertex grid (mm), vertex ``(i, j)`` at index ``j * nx + i``, CCW triangles."""
    x, y = np.meshgrid(np.arange(nx) * h, np.arange(ny) * h)
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(nx * ny)])
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]).astype(np.int64)
    return V, F


def grid_semantics(nx: int = 20, ny: int = 21) -> Semantics:
    """Semantics on :func:`grid`: upper half rows, 49 distinct landmarks, 17 vertical contours."""
    rng = np.random.default_rng(3)
    n = nx * ny
    landmarks = rng.choice(n, size=len(INNER49_NAMES), replace=False)
    # contour k: column k + 1, rows 2 .. ny - 3 (a straight edge path)
    contours = tuple(np.arange(2, ny - 2) * nx + (k + 1) for k in range(len(CONTOUR_NAMES)))
    labels = (np.arange(n) % nx >= nx // 2).astype(np.int8)
    W = np.column_stack([1.0 - labels, labels.astype(float)])
    return Semantics(n_vertices=n, upper_face=np.arange(n // 2, n), landmarks=landmarks, contours=contours,
                     segment_names=("left", "right"), segment_labels=labels, segment_weights=W,
                     source="imported", mesh="grid")
