"""Basel Face Model 2017 (``model2017-1_bfm_nomouth.h5`` / ``..._face12_nomouth.h5``, statismo).

HDF5 layout read here (N = 53,149 vertices and 199/199/100 components in the bfm_nomouth
release)::

    shape/model/mean          (3N,)    float32  mm, x1 y1 z1 x2 ...
    shape/model/pcaBasis      (3N, K)  float32  orthonormal columns (statismo stores U)
    shape/model/pcaVariance   (K,)     float32  variances, mm^2 (std = sqrt)
    shape/representer/points  (3, N)   float32  reference mesh, mm
    shape/representer/cells   (3, M)   int      0-based triangles, CCW
    color/model/...           RGB in [0, 1], same layout
    expression/model/...      expression PCA in mm (optional for our reader)

BFM 2017 is in millimetres and [0, 1] colour (unlike 2009's µm and 0..255), so no scaling is
applied. The winding of ``cells`` is checked on the mean shape
(:func:`femtools.geometry.orientation.orient_outward`): clockwise cells (facing inward) are
reversed, with an :class:`~femtools.geometry.orientation.OrientationWarning` naming the file.
The release has no segmentation; femtools stores a donor's segments in an extra group
``segmentation/labels`` (N,) int8 (-1 = none) with the names in its ``names`` attribute, read
back by name (absent in the real files: ``segments`` is None).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import DatasetError
from ..geometry.orientation import orient_outward
from .bfm import DonorModel, name_segments

__all__ = ["read_bfm2017", "write_bfm2017"]


def _get(f, key: str, path: Path) -> np.ndarray:
    if key not in f:
        raise DatasetError(path, f"missing dataset /{key} (not a BFM 2017 statismo .h5?)")
    return np.asarray(f[key])


def _pca(f, group: str, n3: int, path: Path, required: bool = True):
    if not required and f"{group}/model/mean" not in f:
        return None
    mean = _get(f, f"{group}/model/mean", path).reshape(-1)
    basis = _get(f, f"{group}/model/pcaBasis", path)
    var = _get(f, f"{group}/model/pcaVariance", path).reshape(-1)
    if mean.shape != (n3,):
        raise DatasetError(path, f"/{group}/model/mean must be ({n3},), got {mean.shape}")
    if basis.ndim != 2 or basis.shape[0] != n3:
        raise DatasetError(path, f"/{group}/model/pcaBasis must be ({n3}, K), got {basis.shape}")
    if var.shape != (basis.shape[1],):
        raise DatasetError(path, f"/{group}/model/pcaVariance must be ({basis.shape[1]},), got {var.shape}")
    if not (np.isfinite(mean).all() and np.isfinite(var).all()) or (var < 0).any():
        raise DatasetError(path, f"/{group}/model has NaN or negative variances")
    norms = np.linalg.norm(basis[:, : min(10, basis.shape[1])].astype(np.float64), axis=0)
    if len(norms) and np.abs(norms - 1).max() > 1e-3:
        raise DatasetError(path, f"/{group}/model/pcaBasis columns are not unit-norm (norms {norms[:3].round(4).tolist()})")
    return mean.astype(np.float64), basis.astype(np.float32, copy=False), np.sqrt(var.astype(np.float64))


def read_bfm2017(path: str | os.PathLike, *, segment_names: tuple | None = None) -> DonorModel:
    """Read a BFM 2017 ``.h5`` as a :class:`DonorModel` (shape, colour, expression if present).

    Segments (femtools' ``segmentation`` group) are named by the file's ``names`` attribute, or
    by ``segment_names`` when given.

    Raises
    ------
    DatasetError
        Missing file or dataset, or a dataset of the wrong shape, naming the file and the
        HDF5 path.

    Warns
    -----
    OrientationWarning
        When the cells run clockwise seen from outside (face inward): reversed.
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "BFM 2017 model file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DatasetError(path, f"not an HDF5 file ({exc})") from None
    with f:
        pts = _get(f, "shape/representer/points", path)
        if pts.ndim != 2 or pts.shape[0] != 3:
            raise DatasetError(path, f"/shape/representer/points must be (3, N), got {pts.shape}")
        n = pts.shape[1]
        cells = _get(f, "shape/representer/cells", path)
        if cells.ndim != 2 or cells.shape[0] != 3:
            raise DatasetError(path, f"/shape/representer/cells must be (3, M), got {cells.shape}")
        F = cells.T.astype(np.int64)
        if len(F) and (F.min() < 0 or F.max() >= n):
            raise DatasetError(path, f"/shape/representer/cells indices must be 0..{n - 1}")
        shape = _pca(f, "shape", 3 * n, path)
        color = _pca(f, "color", 3 * n, path)
        expr = _pca(f, "expression", 3 * n, path, required=False)
        segments, seg_names = None, ()
        if "segmentation/labels" in f:
            segments = np.asarray(f["segmentation/labels"]).astype(np.int8)
            if segments.shape != (n,):
                raise DatasetError(path, f"/segmentation/labels must be ({n},), got {segments.shape}")
            stored = tuple(str(x.decode() if isinstance(x, bytes) else x)
                           for x in f["segmentation/labels"].attrs.get("names", ()))
            k = int(segments.max(initial=-1)) + 1
            seg_names = name_segments(max(k, len(stored)), segment_names, stored, path)
    shape_mean = shape[0].reshape(n, 3)
    oriented = orient_outward(shape_mean, F, name=str(path), what="triangles of /shape/representer/cells")
    return DonorModel(
        shape_mean=shape_mean,
        shape_basis=shape[1],
        shape_std=shape[2],
        tex_mean=color[0].reshape(n, 3),
        tex_basis=color[1],
        tex_std=color[2],
        F=oriented.faces,
        segments=segments,
        segment_names=seg_names,
        source={
            "path": str(path),
            "format": "bfm2017 (statismo hdf5)",
            "shape_unit": "mm",
            "shape_unit_factor": 1.0,
            "tex_scale": 1.0,
            "std": "sqrt(pcaVariance)",
            "has_expression": expr is not None,
            "orientation": oriented.to_dict(),
        },
        exp_basis=None if expr is None else expr[1],
        exp_std=None if expr is None else expr[2],
    )


def write_bfm2017(path: str | os.PathLike, donor: DonorModel) -> Path:
    """Write ``donor`` in the BFM 2017 statismo layout (mm, [0, 1], variances), atomically.

    The expression group is written when the donor has an expression model.
    """
    import h5py

    n = donor.n_vertices
    pts = donor.shape_mean.T.astype(np.float32)
    cells = donor.F.T.astype(np.uint32)
    groups = [
        ("shape", donor.shape_mean.reshape(-1), donor.shape_basis, donor.shape_std),
        ("color", donor.tex_mean.reshape(-1), donor.tex_basis, donor.tex_std),
    ]
    if donor.exp_basis is not None:
        groups.append(("expression", np.zeros(3 * n), donor.exp_basis, donor.exp_std))
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for g, mean, basis, std in groups:
                f[f"{g}/model/mean"] = np.asarray(mean, dtype=np.float32)
                f[f"{g}/model/pcaBasis"] = np.asarray(basis, dtype=np.float32)
                f[f"{g}/model/pcaVariance"] = np.square(np.asarray(std, dtype=np.float64)).astype(np.float32)
                f[f"{g}/model/noiseVariance"] = np.float32(0.0)
                f[f"{g}/representer/points"] = pts
                f[f"{g}/representer/cells"] = cells
            if donor.segments is not None:
                f["segmentation/labels"] = np.asarray(donor.segments, dtype=np.int8)
                f["segmentation/labels"].attrs["names"] = [str(x) for x in donor.segment_names]
    return Path(path)
