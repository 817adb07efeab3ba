"""Readers and writers of the real licensed-data formats, and manifest checks.

* :mod:`.facewarehouse` (+ :mod:`.shape_bs`): FaceWarehouse ``Tester_<k>/Blendshape`` layout.
* :mod:`.bfm`: :class:`DonorModel`, the Basel Face Model in femtools units.
* :mod:`.bfm2009` (``01_MorphableModel.mat``) and :mod:`.bfm2017` (statismo ``.h5``).
* :mod:`.ict`: ICT-FaceKit light npz, and its export to FaceWarehouse layout.
* :mod:`.manifest`: ``data_manifests/*.json`` and the model datasets' checks (every dataset's:
  :func:`femtools.datasets_check.check_dataset`).

scipy.io and h5py are imported only inside the functions that need them.
"""

from .bfm import DonorModel
from .bfm2009 import read_bfm2009, write_bfm2009
from .bfm2017 import read_bfm2017, write_bfm2017
from .facewarehouse import FaceWarehouseData, read_facewarehouse, write_facewarehouse
from .manifest import CheckReport, load_manifest
from .shape_bs import read_shape_bs, write_shape_bs

__all__ = [
    "DonorModel",
    "read_bfm2009",
    "write_bfm2009",
    "read_bfm2017",
    "write_bfm2017",
    "FaceWarehouseData",
    "read_facewarehouse",
    "write_facewarehouse",
    "read_shape_bs",
    "write_shape_bs",
    "CheckReport",
    "load_manifest",
]
