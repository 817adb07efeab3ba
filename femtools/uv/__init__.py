"""UV atlas and texture maps (paper II-B, Fig. 4): unwrap the donor disc, bake the albedo mean and
principal components into dense texture maps, and give the bilinear model UV coordinates through
the registration correspondence.

Modules: :mod:`.unwrap` (the layout: LSCM of the donor, holes kept; repaired by Tutte + SLIM
on the virtually filled disc when it folds; xatlas for non-discs), :mod:`.topology` (disc, holes, refusals,
virtual fill), :mod:`.solvers` (LSCM, Tutte, SLIM, xatlas), :mod:`.quality` (bijectivity
certificate, distortion), :mod:`.bake`
(rasterise once, bake many maps, dilate, sample), :mod:`.model_uv` (model UVs, flips, seams),
:mod:`.atlas` (the model atlas: the donor chart kept where the donor covers the model, the rest as
charts of their own; the maps are baked in it), :mod:`.stage` (``femtools uv``). Heavy imports (igl, xatlas, scipy, matplotlib) stay inside
functions so importing this package is cheap.
"""

from .atlas import ModelAtlas, build_atlas
from .bake import Raster, bake, bake_vertex_maps, dilation_fill, rasterize, sample_texture
from .model_uv import ModelUV, model_uv
from .unwrap import UVResult, check_disc, unwrap_disc

__all__ = ["ModelAtlas", "build_atlas", "UVResult", "unwrap_disc", "check_disc", "Raster", "rasterize", "bake", "bake_vertex_maps",
           "dilation_fill", "sample_texture", "ModelUV", "model_uv"]
