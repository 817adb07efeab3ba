"""The donor's PCA albedo moved onto the bilinear model's vertices (paper II-B, Fig. 3).

The donor's albedo at a point is ``a = mean + B diag(std) c`` with ``c ~ N(0, I)``. Every term is
a per-vertex field, so the transfer moves the mean and *each component column* with the same
correspondence map and keeps the standard deviations. The result is again generative:
``AlbedoModel.synthesize(c)`` gives, at every model vertex, exactly the donor's albedo for the
same ``c`` at the corresponding donor point.

Orthonormality
    The donor's columns are orthonormal over ``3 n_donor`` entries; interpolated to ``n``
    model vertices they are not: their norms shrink by about ``sqrt(n / n_donor)`` and they
    are no longer exactly orthogonal (the model samples the face unevenly). We deliberately
    do **not** re-orthonormalise: that would rotate and rescale the components and change the
    per-vertex distribution, so samples would no longer match the donor's at the
    corresponding points. The deviation is measured by :func:`gram_deviation` and recorded
    (``transfer.json``) so a user who needs an orthonormal basis (e.g. for a least-squares
    fit) knows how far off it is and can orthonormalise downstream.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..arrays import readonly_copy
from ..atomic import save_npy
from ..errors import InputError
from .correspondence import CorrespondenceMap

__all__ = ["AlbedoModel", "transfer_albedo", "gram_deviation", "save_albedo", "load_albedo", "ALBEDO_FILES"]

#: file names of the albedo model inside a transfer directory: mean, basis, std
ALBEDO_FILES = {"mean": "albedo_mean.npy", "basis": "albedo_basis.npy", "std": "albedo_std.npy"}




@dataclass(frozen=True, eq=False)
class AlbedoModel:
    """A PCA albedo model on the bilinear model's vertices (arrays read-only).

    Attributes
    ----------
    mean : (n, 3) float64, RGB in [0, 1]
    basis : (3n, M) float32
        Components in the ``r0, g0, b0, r1, ...`` order (not orthonormal; see the module notes).
    std : (M,) float64, [0, 1] colour units
        Standard deviation of each coefficient (the donor's, unchanged).
    units : str
        Colour units of ``mean`` and ``basis @ diag(std)``.
    source : dict
        Donor file, map mode and anything else worth recording.
    """

    mean: np.ndarray
    basis: np.ndarray
    std: np.ndarray
    units: str = "RGB in [0, 1]"
    source: dict = field(default_factory=dict)

    def __post_init__(self):
        name = str(self.source.get("path", "albedo model"))
        mean = np.asarray(self.mean)
        if mean.ndim != 2 or mean.shape[1] != 3 or mean.shape[0] == 0:
            raise InputError(name, f"mean must be (n, 3), got {mean.shape}")
        n = mean.shape[0]
        basis = np.asarray(self.basis)
        if basis.ndim != 2 or basis.shape[0] != 3 * n:
            raise InputError(name, f"basis must be (3n={3 * n}, M), got {basis.shape}")
        std = np.asarray(self.std)
        if std.shape != (basis.shape[1],):
            raise InputError(name, f"std must be ({basis.shape[1]},) (one per basis column), got {std.shape}")
        for label, a in (("mean", mean), ("basis", basis), ("std", std)):
            if not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).all():
                raise InputError(name, f"{label} holds non-numeric or non-finite values")
        if (std < 0).any():
            raise InputError(name, "std must be >= 0")
        object.__setattr__(self, "mean", readonly_copy(mean, np.float64))
        object.__setattr__(self, "basis", readonly_copy(basis, np.float32))
        object.__setattr__(self, "std", readonly_copy(std, np.float64))

    @property
    def n_vertices(self) -> int:
        return int(self.mean.shape[0])

    @property
    def n_components(self) -> int:
        return int(self.basis.shape[1])

    def synthesize(self, coeffs=None) -> np.ndarray:
        """Albedo from coefficients in units of standard deviations.

        Parameters
        ----------
        coeffs : (k,) or (B, k) float, k <= M, optional
            Coefficients of the first ``k`` components (None: the mean).

        Returns
        -------
        (n, 3) or (B, n, 3) float64, RGB clipped to [0, 1]
        """
        if coeffs is None:
            return np.clip(self.mean, 0.0, 1.0)
        c = np.asarray(coeffs, dtype=np.float64)
        single = c.ndim == 1
        c2 = np.atleast_2d(c)
        if c2.ndim != 2 or c2.shape[1] > self.n_components:
            raise InputError("coeffs", f"expected (k,) or (B, k) with k <= {self.n_components}, got shape {c.shape}")
        k = c2.shape[1]
        delta = (c2 * self.std[:k]) @ self.basis[:, :k].T.astype(np.float64)
        out = np.clip(self.mean[None] + delta.reshape(len(c2), self.n_vertices, 3), 0.0, 1.0)
        return out[0] if single else out


def gram_deviation(basis: np.ndarray, reference_scale: float = 1.0) -> dict:
    """How far the columns of ``basis`` are from orthonormal.

    Parameters
    ----------
    basis : (3n, M) float
    reference_scale : float
        Expected column norm (``sqrt(n / n_donor)`` for an interpolated unit basis).

    Returns
    -------
    dict
        ``max_offdiag_cosine`` (largest ``|cos|`` between two columns), ``offdiag_cosine_fro``
        (Frobenius norm of the correlation matrix minus I), ``column_norm_min/max`` and their
        ratios to ``reference_scale``, and ``gram_minus_identity_max`` (``max |B^T B - I|``,
        the raw deviation, dominated by the norm shrinkage).
    """
    B = np.asarray(basis, dtype=np.float64)
    G = B.T @ B
    norms = np.sqrt(np.clip(np.diag(G), 0.0, None))
    safe = np.where(norms > 0, norms, 1.0)
    C = G / np.outer(safe, safe)
    off = C - np.diag(np.diag(C))
    return {
        "n_components": int(B.shape[1]),
        "max_offdiag_cosine": float(np.abs(off).max()) if B.shape[1] > 1 else 0.0,
        "offdiag_cosine_fro": float(np.linalg.norm(off)),
        "column_norm_min": float(norms.min()) if norms.size else float("nan"),
        "column_norm_max": float(norms.max()) if norms.size else float("nan"),
        "column_norm_reference": float(reference_scale),
        "column_norm_ratio_min": float(norms.min() / reference_scale) if norms.size else float("nan"),
        "column_norm_ratio_max": float(norms.max() / reference_scale) if norms.size else float("nan"),
        "gram_minus_identity_max": float(np.abs(G - np.eye(len(G))).max()) if norms.size else 0.0,
    }


def transfer_albedo(cmap: CorrespondenceMap, donor) -> AlbedoModel:
    """Move the donor's mean albedo and every component onto the model's vertices.

    Parameters
    ----------
    cmap : CorrespondenceMap
        Model -> donor map (its ``mode`` decides copy vs. interpolation).
    donor : femtools.datasets.bfm.DonorModel
        Needs ``tex_mean (n_donor, 3)``, ``tex_basis (3 n_donor, M)``, ``tex_std (M,)``.

    Returns
    -------
    AlbedoModel
        ``mean (n, 3)``, ``basis (3n, M) float32``, ``std`` = the donor's.

    Raises
    ------
    InputError
        If the map was built for a donor with another vertex count.
    """
    name = str(donor.source.get("path", "donor"))
    n_d = int(donor.tex_mean.shape[0])
    if n_d != cmap.n_donor:
        raise InputError(name, f"donor has {n_d} vertices but the correspondence map refers to {cmap.n_donor}")
    M = int(donor.tex_basis.shape[1])
    mean = cmap.apply(donor.tex_mean)
    # (3 n_d, M) -> (n_d, 3, M): rows of one vertex together, so the map moves whole vertices.
    basis = cmap.apply(np.asarray(donor.tex_basis).reshape(n_d, 3, M)).reshape(3 * cmap.n_vertices, M)
    return AlbedoModel(mean=mean, basis=basis.astype(np.float32), std=np.asarray(donor.tex_std),
                       source={"donor": name, "n_donor_vertices": n_d, "mode": cmap.mode})


def save_albedo(directory: str | os.PathLike, albedo: AlbedoModel) -> dict[str, Path]:
    """Write ``albedo_mean.npy``, ``albedo_basis.npy``, ``albedo_std.npy`` into ``directory``.

    Each file is written atomically; a stage that needs the three to appear together writes
    them inside its own :func:`~femtools.atomic.atomic_directory`.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    return {key: save_npy(directory / fname, getattr(albedo, key)) for key, fname in ALBEDO_FILES.items()}


def load_albedo(directory: str | os.PathLike) -> AlbedoModel:
    """Read an albedo model written by :func:`save_albedo` (e.g. a ``femtools transfer`` output).

    Raises
    ------
    InputError
        Naming the file: missing, not a readable ``.npy``, wrong shape, dtype or values.
    """
    directory = Path(directory)
    arrays = {}
    for key, fname in ALBEDO_FILES.items():
        p = directory / fname
        if not p.is_file():
            raise InputError(p, "missing albedo file (is this a femtools transfer directory?)")
        try:
            arrays[key] = np.load(p, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise InputError(p, f"not a readable .npy array ({exc})") from None
        if not np.issubdtype(arrays[key].dtype, np.floating):
            raise InputError(p, f"dtype {arrays[key].dtype}, expected floating point")
    try:
        return AlbedoModel(**arrays, source={"path": str(directory)})
    except InputError as exc:
        raise InputError(directory, exc.problem) from None
