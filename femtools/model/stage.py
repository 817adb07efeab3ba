"""The ``build-model`` stage: FaceWarehouse-layout dataset -> bilinear model bundle + QA report.

``out_dir`` becomes the bundle (``bilinear.json``, arrays, ``options.json``; format in
``docs/bundle.md``) with the QA report in ``out_dir/qa/`` (``index.html``, figures,
``recon_qa.json``, ``per_vertex_error_mm.npy``); file names in
:data:`~femtools.model.artifacts.MODEL_FILES`, reader :func:`~femtools.model.artifacts.read_model`.
The directory is built aside and swapped in whole (:func:`femtools.stage.run_stage`), so a
failure leaves no partial output and an earlier bundle intact.
"""

from __future__ import annotations

import contextlib
import os
import resource
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, ContextManager, Literal

import numpy as np

from ..atomic import save_npy
from ..errors import OptionsError
from ..options import opt
from ..stage import StageResult, StageRun, run_stage
from .artifacts import MODEL_FILES, MODEL_JSON
from .bilinear import BilinearModel, BuildOptions, hosvd_info, model_from_hosvd
from .bundle import write_bundle_files
from .decomposition import HosvdResult, check_tensor, eigenbasis, mode_grams, mode_product_core
from .recon_qa import ReconQA, ResidualAccumulator, grid_errors, resolve_grid, sample_vertices

__all__ = ["BuildModelOptions", "BuildModelResult", "build_model_stage", "build_from_tensor", "write_stage_output"]

#: the steps of a build (paper II-A: mode Gram matrices and their eigenvectors, then the core)
STEPS = ("read", "gram_eigen", "core", "qa_grid", "write")


@dataclass(frozen=True, kw_only=True)
class BuildModelOptions:
    """Options of the ``build-model`` stage (defaults from the paper: 50 / 25 dims)."""

    id_dims: int = opt(50, "identity dimensions kept (paper: 50); clipped to the number of identities", min=1)
    exp_dims: int = opt(25, "expression dimensions kept (paper: 25); clipped to the number of expressions", min=1)
    n_identities: int = opt(0, "use the first N testers (0: all)", min=0)
    n_expressions: int = opt(0, "use the first N expressions, neutral first (0: all the first tester has)", min=0)
    source: Literal["auto", "bs", "obj"] = opt("auto", "read shape.bs or the OBJs (auto: shape.bs where present)")
    units: Literal["auto", "mm", "cm", "dm", "m", "um"] = opt(
        "auto", "unit of the dataset files (auto: inferred from head size)")
    qa: bool = opt(True, "write the reconstruction QA (exact error at the chosen dims, error grid, spectra)")
    qa_id_dims: tuple[int, ...] = opt(
        (5, 10, 20, 30, 40, 50, 100), "identity dims of the QA error grid (values above the identity count are "
                                      "dropped; full rank and the model's dims are always added)", min=1)
    qa_exp_dims: tuple[int, ...] = opt(
        (5, 10, 15, 20, 25, 35), "expression dims of the QA error grid (full rank and the model's dims are always "
                                 "added)", min=1)
    qa_vertices: int = opt(200, "vertices in the seeded sample the QA grid is evaluated on (0: all; the chosen dims "
                                "always use all)", min=0)
    qa_seed: int = opt(0, "seed of the QA vertex sample", min=0)
    chunk_mib: int = opt(64, "size of one float64 vertex slab in MiB (memory / speed trade-off)", min=1)

    def __post_init__(self):
        for name in ("id_dims", "exp_dims", "chunk_mib"):
            if getattr(self, name) < 1:
                raise OptionsError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("n_identities", "n_expressions", "qa_vertices"):
            if getattr(self, name) < 0:
                raise OptionsError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("qa_id_dims", "qa_exp_dims"):
            if any(int(v) < 1 for v in getattr(self, name)):
                raise OptionsError(f"{name} values must be >= 1, got {getattr(self, name)}")

    def build_options(self) -> BuildOptions:
        return BuildOptions(id_dims=self.id_dims, exp_dims=self.exp_dims, chunk_mib=self.chunk_mib)


@dataclass(frozen=True)
class BuildModelResult(StageResult):
    """What :func:`build_model_stage` produced (``out_dir`` is the bundle; ``seconds``, ``warnings``
    from :class:`~femtools.stage.StageResult`).

    Attributes
    ----------
    paths : dict of str -> Path
        Files written (keys of :data:`MODEL_FILES`; the QA files only when QA is on).
    id_dims, exp_dims : int
        Dims used (after clipping); ``*_requested`` as asked.
    n_identities, n_expressions, n_vertices : int
    recon_mean_mm, recon_max_mm, recon_rms_mm : float or None
        Exact training reconstruction error at the chosen dims (None when QA is off).
    tensor_bytes : int
        Size of the float32 training tensor.
    peak_rss_bytes : int
        Process peak resident set size when the stage finished (``ru_maxrss``).
    """

    paths: dict
    id_dims: int
    exp_dims: int
    id_dims_requested: int
    exp_dims_requested: int
    n_identities: int
    n_expressions: int
    n_vertices: int
    recon_mean_mm: float | None
    recon_max_mm: float | None
    recon_rms_mm: float | None
    tensor_bytes: int
    peak_rss_bytes: int

    @property
    def bilinear_json(self) -> Path:
        return self.paths["meta"]

    @property
    def report_html(self) -> Path | None:
        """``qa/index.html`` (None when QA is off)."""
        return self.paths.get("report")

    def summary(self) -> dict:
        return {"identities": self.n_identities, "expressions": self.n_expressions, "vertices": self.n_vertices,
                "id_dims": self.id_dims, "exp_dims": self.exp_dims, "recon_mean_mm": self.recon_mean_mm,
                "recon_max_mm": self.recon_max_mm}


class _SampleGatherer:
    """``mode_grams`` callback copying the QA vertex sample out of each slab (no extra pass)."""

    def __init__(self, I: int, E: int, vertices: np.ndarray):
        self.vertices = vertices
        self.X = np.empty((I, E, 3 * len(vertices)))

    def __call__(self, sl: slice, X: np.ndarray) -> None:
        a, b = np.searchsorted(self.vertices, [sl.start, sl.stop])
        local = self.vertices[a:b] - sl.start
        self.X[:, :, 3 * a : 3 * b] = X[:, :, (3 * local[:, None] + np.arange(3)).ravel()]


def _timed(seconds: dict, step: Callable[[str], ContextManager] | None) -> Callable[[str], ContextManager]:
    """A ``timed(label)`` context recording ``seconds[label]`` inside ``step(label)`` (if given)."""

    @contextlib.contextmanager
    def timed(label: str):
        t = time.perf_counter()
        with step(label) if step is not None else contextlib.nullcontext():
            yield
        seconds[label] = round(time.perf_counter() - t, 3)

    return timed


def build_from_tensor(
    tensor: np.ndarray,
    options: BuildModelOptions,
    *,
    faces: np.ndarray,
    template_faces=None,
    uv=None,
    faces_uv=None,
    tester_names=(),
    extra_info: dict | None = None,
    progress: Callable[..., None] | None = None,
    name: str = "tensor",
    step: Callable[[str], ContextManager] | None = None,
) -> tuple[BilinearModel, ReconQA | None, dict]:
    """Build the model and its reconstruction QA from an in-memory tensor (two slab passes).

    The QA's vertex sample is gathered during the Gram pass and the exact chosen-dims errors
    during the core pass, so the tensor is read twice.

    Parameters
    ----------
    tensor : (I, E, n, 3) float32, mm
    options : BuildModelOptions
    faces : (m, 3) int64
    step : callable(label) -> context manager, optional
        Wraps the steps ``gram_eigen``, ``core`` and ``qa_grid`` (the stage passes ``run.step``).

    Returns
    -------
    (model, qa, seconds)
        ``qa`` is None when ``options.qa`` is off; ``seconds`` per step.
    """
    seconds: dict = {}
    timed = _timed(seconds, step)
    T = check_tensor(tensor, name)
    I, E, n, _ = T.shape
    chunk = options.chunk_mib << 20
    K_id, K_exp = min(options.id_dims, I), min(options.exp_dims, E)
    sample = acc = grid = None
    with timed("gram_eigen"):
        if options.qa:
            verts = sample_vertices(n, options.qa_vertices, options.qa_seed)
            sample = _SampleGatherer(I, E, np.arange(n) if verts is None else verts)
        G_id, G_exp = mode_grams(T, chunk_bytes=chunk, progress=progress, name=name, on_slab=sample)
        U_id, sv_id = eigenbasis(G_id)
        U_exp, sv_exp = eigenbasis(G_exp)
    with timed("core"):
        # with QA on, the same pass accumulates the exact training error at the chosen dims
        acc = ResidualAccumulator(U_id[:, :K_id], U_exp[:, :K_exp], n) if options.qa else None
        core = mode_product_core(T, U_id[:, :K_id], U_exp[:, :K_exp], chunk_bytes=chunk,
                                 progress=progress, name=name, on_slab=acc)
        h = HosvdResult(core, U_id, U_exp, sv_id, sv_exp, K_id, K_exp)
        info = {**hosvd_info(h, options.build_options(), I, E), **(extra_info or {})}
        model = model_from_hosvd(h, faces, template_faces=template_faces, uv=uv, faces_uv=faces_uv,
                                 tester_names=tester_names, build_info=info)
    with timed("qa_grid"):
        if options.qa:
            grid = grid_errors(sample.X, U_id, U_exp, resolve_grid(options.qa_id_dims, I, (K_id,)),
                               resolve_grid(options.qa_exp_dims, E, (K_exp,)),
                               vertices=None if len(sample.vertices) == n else sample.vertices,
                               n_vertices=n, seed=options.qa_seed)
    qa = ReconQA(acc.result(), grid, dict(seconds)) if options.qa else None
    return model, qa, seconds


def _write_outputs(run: StageRun, model: BilinearModel, qa: ReconQA | None, source: dict | None) -> dict:
    """Write the bundle (with its options.json) and the QA report into ``run.tmp``; final paths."""
    write_bundle_files(run.tmp, model, options=run.options, inputs=run.inputs)
    keys = ("meta", "options") + (("report", "recon_qa", "per_vertex_error") if qa is not None else ())
    if qa is not None:
        from .qa_report import build_model_report

        (run.tmp / "qa").mkdir()
        save_npy(run.tmp / MODEL_FILES["per_vertex_error"],
                 np.stack([qa.chosen.per_vertex_mean_mm, qa.chosen.per_vertex_max_mm], axis=1))
        run.write_report(build_model_report(model, qa, seconds={**run.seconds, "total_before_report": run.elapsed()},
                                            source=source))
    return {k: run.final(MODEL_FILES[k]) for k in keys}


def write_stage_output(
    out_dir: str | os.PathLike,
    model: BilinearModel,
    qa: ReconQA | None,
    options: BuildModelOptions,
    inputs: dict | None,
    seconds: dict,
    *,
    source: dict | None = None,
    t0: float | None = None,
) -> Path:
    """Write a model built in memory (:func:`build_from_tensor`) as ``build-model`` does.

    The bundle and its QA report, swapped in whole; returns ``bilinear.json``. ``seconds`` is
    updated in place with ``write`` and ``total`` (from ``t0``, a ``time.perf_counter()`` stamp).
    """
    t0 = time.perf_counter() if t0 is None else t0
    with run_stage("build-model", out_dir, options, BuildModelOptions, marker=MODEL_JSON, what="model bundle",
                   steps=("write",), inputs=inputs, write_provenance=False) as run:
        run.seconds.update(seconds)
        with run.step("write"):
            paths = _write_outputs(run, model, qa, source)
    seconds.update(write=run.seconds["write"], total=round(time.perf_counter() - t0, 3))
    return paths["meta"]


def build_model_stage(
    dataset_root: str | os.PathLike,
    out_dir: str | os.PathLike,
    options: BuildModelOptions | None = None,
    progress: Callable[..., None] | None = None,
) -> BuildModelResult:
    """Run ``build-model``: read a FaceWarehouse-layout dataset, build, write bundle + QA.

    Parameters
    ----------
    dataset_root : path-like
        Folder of ``Tester_<k>/Blendshape`` folders (see :func:`femtools.datasets.facewarehouse.read_facewarehouse`).
    out_dir : path-like
        Bundle directory to create or replace (a non-empty non-bundle directory is refused).
    options : BuildModelOptions or None
    progress : callable(done, total, label) or None

    Returns
    -------
    BuildModelResult

    Raises
    ------
    DatasetError, MeshFormatError
        From the reader, naming the file.
    InputError
        Bad destination or tensor. Nothing is written on failure.
    """
    from ..datasets.facewarehouse import read_facewarehouse
    from ..geometry.orientation import orientation_warnings

    with run_stage("build-model", out_dir, options, BuildModelOptions, marker=MODEL_JSON, what="model bundle",
                   steps=STEPS, progress=progress, write_provenance=False) as run:
        options = run.options  # the bundle writer records them (and run.inputs) in options.json
        with run.step("read"), orientation_warnings() as flipped:  # a template wound inward: the user is told
            data = read_facewarehouse(dataset_root, testers=options.n_identities or None,
                                      n_expressions=options.n_expressions or None, source=options.source,
                                      units=options.units, lazy=True,
                                      progress=None if progress is None else
                                      (lambda d, n: progress(d, n, "reading testers")))
            run.inputs.update(dataset=dataset_root)
        run.warnings.extend(flipped)
        tmpl = data.template
        uniform, with_uv = tmpl.is_uniform, tmpl.is_uniform and tmpl.uv is not None
        model, qa, _ = build_from_tensor(
            data.tensor, options, faces=tmpl.triangulated().F, template_faces=tmpl.faces if uniform else None,
            uv=tmpl.uv if with_uv else None, faces_uv=tmpl.faces_uv if with_uv else None,
            tester_names=data.tester_names, progress=progress, name=str(dataset_root), step=run.step,
            extra_info={"source": dict(data.source), "template_polygons":
                        "stored" if uniform else "mixed polygon sizes: only the triangulation is stored"})
        if (model.id_dims, model.exp_dims) != (options.id_dims, options.exp_dims):
            run.warnings.append(f"asked for {options.id_dims} x {options.exp_dims} identity x expression dims, "
                                f"clipped to the data's {model.id_dims} x {model.exp_dims}")
        with run.step("write"):
            paths = _write_outputs(run, model, qa, data.source)
    return BuildModelResult(
        out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings), paths=paths,
        id_dims=model.id_dims, exp_dims=model.exp_dims,
        id_dims_requested=options.id_dims, exp_dims_requested=options.exp_dims,
        n_identities=model.n_identities, n_expressions=model.n_expressions, n_vertices=model.n_vertices,
        recon_mean_mm=None if qa is None else qa.chosen.mean_mm,
        recon_max_mm=None if qa is None else qa.chosen.max_mm,
        recon_rms_mm=None if qa is None else qa.chosen.rms_mm,
        tensor_bytes=int(data.tensor.nbytes),
        peak_rss_bytes=int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024,
    )
