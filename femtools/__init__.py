"""femtools: a facial expression model with generative albedo texture.

Builds the model of Li et al., "A Facial Expression Model with Generative Albedo Texture"
(bilinear FaceWarehouse shape model + Basel Face Model albedo) as inspectable stages.

The conventions every stage follows (axes, units, dtypes, tensor layout) are fixed in
:mod:`femtools.conventions`. Heavy libraries (open3d, pyvista, pymeshlab) are imported only
inside the functions that need them, so ``import femtools`` is cheap; open3d's own eager import of
its Plotly/Dash web viewer is deferred to its first use (:mod:`femtools._open3d_import`).
"""

from ._open3d_import import install as _install_open3d_import

__version__ = "0.1.0"

_install_open3d_import()

__all__ = ["__version__"]
