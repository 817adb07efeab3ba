"""``femtools build``: the whole model construction as one resumable command.

:func:`run_pipeline` runs synth (unless real data are given) -> build-model -> register ->
transfer -> uv -> sample -> semantics -> decimate into one build folder with one QA report
(:mod:`.report`); see :mod:`.runner` for how unchanged stages are skipped.
"""

from .options import PipelineOptions, apply_overrides
from .runner import PipelineResult, StageRun, run_pipeline
from .stages import STAGES

__all__ = ["PipelineOptions", "PipelineResult", "StageRun", "STAGES", "apply_overrides", "run_pipeline"]
