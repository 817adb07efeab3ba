"""femtools: a facial expression model with generative albedo texture.

Builds the model of Li et al., "A Facial Expression Model with Generative Albedo Texture"
(bilinear FaceWarehouse shape model + Basel Face Model albedo) as inspectable stages.

The conventions every stage follows (axes, units, dtypes, tensor layout) are fixed in
:mod:`femtools.conventions`. Heavy libraries (open3d, pyvista, pymeshlab) are imported only
inside the functions that need them, so ``import femtools`` is cheap.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
