"""The QSlim decimation pyramid with correspondence maps (paper II-C, Fig. 6).

Modules: :mod:`.decimate` (vertex-subset quadric-error decimation, pymeshlab or
fast-simplification), :mod:`.maps` (level <-> full and level <-> level maps, ``.npz``),
:mod:`.carry` (the level's core tensor, model bundle and per-vertex arrays),
:mod:`.quality` (Hausdorff / mean distance, topology, flips), :mod:`.report` (QA page),
:mod:`.stage` (the ``decimate`` stage). Only numpy is imported at module level.
"""

from __future__ import annotations

from .artifacts import PyramidLevel, PyramidOutput, read_pyramid
from .carry import carry_basis, carry_rows, carry_transfer, carry_uv, level_model, vertex_columns
from .decimate import METHODS, Decimation, check_decimatable, decimate_chain, decimate_mesh, faces_for_vertices
from .maps import LevelMap, between, level_map, load_level_map, save_between, save_level_map
from .quality import LevelQuality, SurfaceDistance, flipped_faces, level_quality, surface_distance, topology
from .stage import DecimateOptions, DecimateResult, Pyramid, build_pyramid, decimate_stage

__all__ = [
    "carry_basis", "carry_rows", "carry_transfer", "carry_uv", "level_model", "vertex_columns",
    "METHODS", "Decimation", "check_decimatable", "decimate_chain", "decimate_mesh", "faces_for_vertices",
    "LevelMap", "between", "level_map", "load_level_map", "save_between", "save_level_map",
    "LevelQuality", "SurfaceDistance", "flipped_faces", "level_quality", "surface_distance", "topology",
    "DecimateOptions", "DecimateResult", "Pyramid", "build_pyramid", "decimate_stage",
    "PyramidLevel", "PyramidOutput", "read_pyramid",
]
