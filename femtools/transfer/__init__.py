"""Transfer of the donor's generative albedo and segments to the bilinear model (paper II-B, II-C).

- :mod:`.correspondence` -- :func:`correspondence_map` -> :class:`CorrespondenceMap` (nearest donor
  vertex, and closest surface point with barycentric weights), :func:`save_map` / :func:`load_map`.
- :mod:`.albedo` -- :func:`transfer_albedo` -> :class:`AlbedoModel` (mean, components, std on the
  model's vertices), :func:`save_albedo` / :func:`load_albedo`, :func:`gram_deviation`.
- :mod:`.segments` -- :func:`transfer_segments` -> :class:`SegmentTransfer` (binary labels and
  heat-smoothed weights, Fig. 5).
- :mod:`.sample` -- :func:`sample_faces` (random identity, expression, albedo; Fig. 3b) and the
  ``femtools sample`` stage.
- :mod:`.stage` -- the ``femtools transfer`` stage; :mod:`.artifacts` -- its file names and
  :func:`read_transfer`, through which other stages read its output.

Every submodule imports only numpy at the top level (open3d, igl, scipy, pyvista load on use).
"""

from .albedo import ALBEDO_FILES, AlbedoModel, gram_deviation, load_albedo, save_albedo, transfer_albedo
from .artifacts import TRANSFER_FILES, TransferOutput, read_transfer
from .correspondence import CorrespondenceMap, correspondence_map, load_map, save_map
from .sample import SampleOptions, SampleResult, sample_faces, sample_parameters, sample_stage
from .segments import SegmentTransfer, heat_smooth, transfer_segments
from .stage import TransferOptions, TransferResult, transfer_stage

__all__ = [
    "ALBEDO_FILES", "AlbedoModel", "gram_deviation", "load_albedo", "save_albedo", "transfer_albedo",
    "CorrespondenceMap", "correspondence_map", "load_map", "save_map",
    "SampleOptions", "SampleResult", "sample_faces", "sample_parameters", "sample_stage",
    "SegmentTransfer", "heat_smooth", "transfer_segments",
    "TRANSFER_FILES", "TransferOutput", "read_transfer", "TransferOptions", "TransferResult", "transfer_stage",
]
