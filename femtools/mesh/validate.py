"""The one validator every mesh goes through at the boundary (dtype, shape, finiteness, index
range, degenerate and duplicate faces).

potpourri3d's validator compared the *minimum* index where the maximum was meant, so faces
pointing past the last vertex passed; this one checks both sides and is tested for both.
"""

from __future__ import annotations

import numpy as np

from ..errors import MeshValidationError

__all__ = ["validate_mesh", "validate_vertices", "validate_faces"]


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def validate_vertices(V, *, name: str = "mesh", dim: int = 3) -> np.ndarray:
    """Check a vertex array and return it as ``(n, dim) float64``.

    Parameters
    ----------
    V : (n, dim) array_like, any real dtype
    name : str
        The mesh or file name used in error messages.

    Raises
    ------
    MeshValidationError
        If ``V`` is not convertible to float64, not ``(n, dim)``, or holds NaN/inf.
    """
    try:
        Va = np.asarray(V, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MeshValidationError(name, f"vertices are not convertible to float64 ({exc})") from None
    if Va.ndim != 2 or Va.shape[1] != dim:
        raise MeshValidationError(name, f"vertices must have shape (n, {dim}), got {Va.shape}")
    bad = ~np.isfinite(Va).all(axis=1)
    if bad.any():
        i = _first(bad)
        raise MeshValidationError(
            name, f"{int(bad.sum())} vertices have NaN or infinite coordinates; first: vertex {i} = {Va[i].tolist()}"
        )
    return Va


def validate_faces(F, n_vertices: int, *, name: str = "mesh", corners: int | None = 3) -> np.ndarray:
    """Check a face index array against ``n_vertices`` and return it as ``(m, k) int64``.

    Both ends of the index range are checked: an index < 0 and an index >= ``n_vertices``
    are each reported with the first offending face and how many faces are affected.

    Parameters
    ----------
    F : (m, k) array_like of integers
    n_vertices : int
    corners : int or None
        Required ``k`` (3 for triangles); None accepts any ``k >= 3``.
    """
    Fa = np.asarray(F)
    if Fa.size == 0 and Fa.ndim < 2:
        Fa = Fa.reshape(0, corners or 3)
    if Fa.ndim != 2 or (corners is not None and Fa.shape[1] != corners) or Fa.shape[1] < 3:
        want = f"(m, {corners})" if corners is not None else "(m, k) with k >= 3"
        raise MeshValidationError(name, f"faces must have shape {want}, got {Fa.shape}")
    if Fa.dtype.kind == "f":
        if not np.isfinite(Fa).all() or not np.array_equal(Fa, np.round(Fa)):
            raise MeshValidationError(name, "face indices are not whole numbers")
    elif Fa.dtype.kind not in "iub":
        raise MeshValidationError(name, f"face indices have non-integer dtype {Fa.dtype}")
    Fa = Fa.astype(np.int64, copy=False)
    for bad, what in ((Fa < 0, "a negative index"), (Fa >= n_vertices, f"an index >= n_vertices ({n_vertices})")):
        rows = bad.any(axis=1)
        if rows.any():
            i = _first(rows)
            raise MeshValidationError(
                name, f"{int(rows.sum())} faces have {what}; first: face {i} = {Fa[i].tolist()}"
            )
    return Fa


def validate_mesh(
    V,
    F,
    *,
    name: str = "mesh",
    allow_degenerate: bool = False,
    allow_duplicate: bool = False,
    allow_unreferenced: bool = True,
    area_tol: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Validate a triangle mesh and return ``(V (n,3) float64, F (m,3) int64)``.

    Parameters
    ----------
    V : (n, 3) array_like, mm
    F : (m, 3) array_like of int, 0-based
    name : str
        Mesh or file name, used in every error message.
    allow_degenerate : bool
        Accept faces that repeat a vertex index (and, with ``area_tol``, near-zero area).
    allow_duplicate : bool
        Accept two faces on the same vertex set (in any order or winding).
    allow_unreferenced : bool
        Accept vertices that no face uses (FaceWarehouse-like meshes may have some).
    area_tol : float or None, mm^2
        If given, a face whose area is <= ``area_tol`` counts as degenerate too.

    Returns
    -------
    V : (n, 3) float64
    F : (m, 3) int64
        Converted arrays (the inputs are never modified).

    Raises
    ------
    MeshValidationError
        Naming ``name``, the first offending face or vertex and how many there are.
    """
    Va = validate_vertices(V, name=name)
    Fa = validate_faces(F, len(Va), name=name, corners=3)
    if not allow_degenerate and len(Fa):
        rep = (Fa[:, 0] == Fa[:, 1]) | (Fa[:, 1] == Fa[:, 2]) | (Fa[:, 0] == Fa[:, 2])
        if rep.any():
            i = _first(rep)
            raise MeshValidationError(
                name, f"{int(rep.sum())} degenerate faces repeat a vertex index; first: face {i} = {Fa[i].tolist()}"
            )
        if area_tol is not None:
            cross = np.cross(Va[Fa[:, 1]] - Va[Fa[:, 0]], Va[Fa[:, 2]] - Va[Fa[:, 0]])
            area = 0.5 * np.linalg.norm(cross, axis=1)
            small = area <= area_tol
            if small.any():
                i = _first(small)
                raise MeshValidationError(
                    name,
                    f"{int(small.sum())} faces have area <= {area_tol} mm^2; first: face {i} = {Fa[i].tolist()} "
                    f"(area {area[i]:.3g})",
                )
    if not allow_duplicate and len(Fa) > 1:
        key = np.sort(Fa, axis=1)
        _, first_idx, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
        dup = first_idx[inverse] != np.arange(len(Fa))
        if dup.any():
            i = _first(dup)
            j = int(first_idx[inverse[i]])
            raise MeshValidationError(
                name,
                f"{int(dup.sum())} duplicate faces (same vertex set); first: face {i} = {Fa[i].tolist()} "
                f"repeats face {j} = {Fa[j].tolist()}",
            )
    if not allow_unreferenced:
        used = np.zeros(len(Va), dtype=bool)
        used[Fa.ravel()] = True
        if not used.all():
            i = _first(~used)
            raise MeshValidationError(
                name, f"{int((~used).sum())} vertices are not used by any face; first: vertex {i}"
            )
    return Va, Fa
