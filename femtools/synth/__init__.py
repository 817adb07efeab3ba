"""Procedural synthetic default data: femtools ships no licensed data, so ``femtools synth``
generates a FaceWarehouse-layout dataset (150 testers x 47 expressions on an 11.5K-vertex quad
template with eye and mouth holes) and a BFM 2009-layout albedo donor (a denser, differently
meshed disc of the same face with shape and albedo PCA, segments and 26 landmarks), and writes
them in the real formats, so the whole pipeline runs on a fresh machine.

Modules: :mod:`.head` (the parametric surface), :mod:`.identity`, :mod:`.expressions`,
:mod:`.template`, :mod:`.donor`, :mod:`.albedo`, :mod:`.semantics`, :mod:`.stage`; :mod:`.artifacts`
holds the output's file names and :func:`read_synth`, through which other stages read it.
"""

from .artifacts import SYNTH_FILES, SynthOutput, read_synth, synthetic_template
from .stage import PRESETS, SynthOptions, SynthResult, preset_options, synthesize

__all__ = ["PRESETS", "SynthOptions", "SynthResult", "preset_options", "synthesize", "SYNTH_FILES", "SynthOutput",
           "read_synth", "synthetic_template"]
