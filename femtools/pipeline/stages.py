"""The model-construction stages as the pipeline runs them: where each reads and writes.

Each :class:`StageSpec` names its output folder under the build directory, the stages it reads
from, the external files it reads (fingerprinted for resumability), its default options and a
``run`` function that calls the stage's library entry point and returns a small JSON summary.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from ..stage import BUILD_DIRS
from .options import PipelineOptions


@dataclass(frozen=True)
class Context:
    """Paths of one build: ``out`` is the build directory."""

    out: Path
    options: PipelineOptions

    def dir(self, stage: str) -> Path:
        return self.out / STAGES[stage].directory

    def synth(self):
        """The synthetic default this build made (:func:`femtools.synth.artifacts.read_synth`)."""
        from ..synth.artifacts import read_synth

        return read_synth(self.dir("synth"))

    @property
    def facewarehouse(self) -> Path:
        o = self.options
        return Path(o.facewarehouse) if o.facewarehouse else self.synth().facewarehouse

    @property
    def donor(self) -> Path:
        o = self.options
        return Path(o.donor) if o.donor else self.synth().donor

    @property
    def landmarks(self) -> tuple[Path, Path]:
        o = self.options
        if o.landmarks_model:
            return Path(o.landmarks_model), Path(o.landmarks_donor)
        s = self.synth()
        return s.landmarks_model, s.landmarks_donor


@dataclass(frozen=True)
class StageSpec:
    """One stage of ``femtools build``.

    Attributes
    ----------
    name : str
        CLI name (``build-model``); also the key of ``--set`` overrides.
    directory : str
        Output folder under the build directory.
    upstream : tuple of str
        Stages whose outputs it reads (their keys enter this stage's key).
    external : callable(Context) -> dict of str -> Path
        Files outside the build it reads (fingerprinted).
    default_options : callable(PipelineOptions) -> options dataclass
    run : callable(Context, options, out_dir, progress) -> dict
        Runs the stage into ``out_dir`` and returns a JSON summary.
    report : str
        Path of the stage's HTML report relative to its folder ('' if none).
    """

    name: str
    directory: str
    upstream: tuple
    external: Callable[[Context], dict]
    default_options: Callable[[PipelineOptions], Any]
    run: Callable[..., dict]
    report: str = "qa/index.html"
    applies: Callable[[PipelineOptions], bool] = lambda o: True


# -- run functions: thin calls into the stage libraries, imported when the stage runs ----------

def _synth(ctx, opts, out, progress):
    from ..synth import synthesize

    return synthesize(out, opts, progress=progress).summary()


def _synth_options(o: PipelineOptions):
    from ..synth import preset_options

    return preset_options(o.preset, seed=o.seed)


def _build_model(ctx, opts, out, progress):
    from ..model.stage import build_model_stage

    return build_model_stage(ctx.facewarehouse, out, opts, progress=progress).summary()


def _build_model_options(o):
    from ..model.stage import BuildModelOptions

    return BuildModelOptions()


def _register(ctx, opts, out, progress):
    from ..registration.stage import register_stage

    lm_model, lm_donor = ctx.landmarks
    return register_stage(ctx.dir("build-model"), ctx.donor, out, opts, landmarks_model=lm_model,
                          landmarks_donor=lm_donor, progress=progress).summary()


def _register_options(o):
    from ..registration.stage import RegisterOptions

    return RegisterOptions()


def _transfer(ctx, opts, out, progress):
    from ..transfer.stage import transfer_stage

    return transfer_stage(ctx.dir("register"), ctx.donor, out, opts, bundle_dir=ctx.dir("build-model"),
                          progress=progress).summary()


def _transfer_options(o):
    from ..transfer.stage import TransferOptions

    return TransferOptions()


def _sample(ctx, opts, out, progress):
    from ..transfer.sample import sample_stage

    return sample_stage(ctx.dir("build-model"), ctx.dir("transfer"), out, opts, uv_dir=ctx.dir("uv"),
                        progress=progress).summary()


def _sample_options(o):
    from ..transfer.sample import SampleOptions

    return SampleOptions()


def _uv(ctx, opts, out, progress):
    from ..uv.stage import uv_stage

    return uv_stage(ctx.donor, ctx.dir("transfer"), out, opts, bundle_dir=ctx.dir("build-model"),
                    progress=progress).summary()


def _uv_options(o):
    from ..uv.stage import UVOptions

    return UVOptions()


def _semantics(ctx, opts, out, progress):
    from ..semantics.stage import SemanticsInputs, semantics_stage

    o = ctx.options
    inputs = SemanticsInputs(synth_dir=ctx.dir("synth") if o.synthetic else None, transfer_dir=ctx.dir("transfer"),
                             import_paths=(o.semantics,) if o.semantics else ())
    return semantics_stage(ctx.dir("build-model"), out, opts, inputs, progress=progress).summary()


def _semantics_options(o):
    from ..semantics.stage import SemanticsOptions

    return SemanticsOptions()


def _decimate(ctx, opts, out, progress):
    from ..pyramid.stage import decimate_stage

    use_sem = STAGES["semantics"].applies(ctx.options)
    return decimate_stage(ctx.dir("build-model"), out, opts, transfer_dir=ctx.dir("transfer"), uv_dir=ctx.dir("uv"),
                          semantics_dir=ctx.dir("semantics") if use_sem else None, progress=progress).summary()


def _decimate_options(o):
    from ..pyramid.stage import DecimateOptions

    # the small synthetic template has 3K vertices: the paper's 8K/4K/2K levels do not fit it
    return DecimateOptions(levels=(2000, 1000, 500)) if o.synthetic and o.preset == "small" else DecimateOptions()


def _real(*names: str) -> Callable[[Context], dict]:
    """The real-data files a stage reads (none for the synthetic default, whose files are the
    synth stage's output and enter through its key)."""

    def external(ctx: Context) -> dict:
        if ctx.options.synthetic:
            return {}
        lm_model, lm_donor = ctx.landmarks
        files = {"facewarehouse": ctx.facewarehouse, "donor": ctx.donor, "landmarks_model": lm_model,
                 "landmarks_donor": lm_donor}
        return {k: files[k] for k in names}

    return external


def _none(ctx: Context) -> dict:
    return {}


STAGES: dict[str, StageSpec] = {}


def register_spec(spec: StageSpec) -> StageSpec:
    """Add a stage (in pipeline order) to :data:`STAGES`."""
    STAGES[spec.name] = spec
    return spec


register_spec(StageSpec("synth", BUILD_DIRS["synth"], (), _none, _synth_options, _synth, report="",
                        applies=lambda o: o.synthetic))
register_spec(StageSpec("build-model", BUILD_DIRS["build-model"], ("synth",), _real("facewarehouse"), _build_model_options,
                        _build_model))
register_spec(StageSpec("register", BUILD_DIRS["register"], ("build-model", "synth"),
                        _real("donor", "landmarks_model", "landmarks_donor"), _register_options, _register))
register_spec(StageSpec("transfer", BUILD_DIRS["transfer"], ("register",), _real("donor"), _transfer_options, _transfer))
register_spec(StageSpec("uv", BUILD_DIRS["uv"], ("transfer",), _real("donor"), _uv_options, _uv))
# after uv: each random face is also written as a textured OBJ baked from the uv stage's maps
register_spec(StageSpec("sample", BUILD_DIRS["sample"], ("transfer", "uv"), _none, _sample_options, _sample, report=""))
register_spec(StageSpec("semantics", BUILD_DIRS["semantics"], ("build-model", "transfer", "synth"),
                        lambda ctx: {"semantics": Path(ctx.options.semantics)} if ctx.options.semantics else {},
                        _semantics_options, _semantics,
                        applies=lambda o: o.synthetic or bool(o.semantics)))
register_spec(StageSpec("decimate", BUILD_DIRS["decimate"], ("build-model", "transfer", "uv", "semantics"), _none,
                        _decimate_options, _decimate))
