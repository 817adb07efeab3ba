"""The ``build-model`` stage: FaceWarehouse-layout dataset -> bilinear model bundle + QA report.

``out_dir`` becomes the bundle (``bilinear.json``, arrays, ``options.json``) with the QA
report in ``out_dir/qa/`` (``index.html``, figures, ``recon_qa.json``,
``per_vertex_error_mm.npy``). Everything is built in a temporary sibling directory and
swapped in at the end, so a failure leaves no partial output and an earlier bundle intact.
"""

from __future__ import annotations

import os
import resource
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from ..atomic import atomic_directory, check_replaceable
from ..errors import OptionsError
from .bilinear import BilinearModel, BuildOptions, hosvd_info, model_from_hosvd
from .bundle import META, write_bundle_files
from .decomposition import HosvdResult, check_tensor, eigenbasis, mode_grams, mode_product_core
from .recon_qa import ReconQA, ResidualAccumulator, grid_errors, resolve_grid, sample_vertices
from ..options import opt

__all__ = ["BuildModelOptions", "BuildModelResult", "build_model_stage", "build_from_tensor", "write_stage_output"]




@dataclass(frozen=True, kw_only=True)
class BuildModelOptions:
    """Options of the ``build-model`` stage (defaults from the paper: 50 / 25 dims)."""

    id_dims: int = opt(50, "identity dimensions kept (paper: 50); clipped to the number of identities")
    exp_dims: int = opt(25, "expression dimensions kept (paper: 25); clipped to the number of expressions")
    n_identities: int = opt(0, "use the first N testers (0: all)")
    n_expressions: int = opt(0, "use the first N expressions, neutral first (0: all the first tester has)")
    source: Literal["auto", "bs", "obj"] = opt("auto", "read shape.bs or the OBJs (auto: shape.bs where present)")
    units: Literal["auto", "mm", "cm", "dm", "m", "um"] = opt("auto", "unit of the dataset files (auto: inferred from head size)")
    qa: bool = opt(True, "write the reconstruction QA (exact error at the chosen dims, error grid, spectra)")
    qa_id_dims: tuple[int, ...] = opt((5, 10, 20, 30, 40, 50, 100),
                                     "identity dims of the QA error grid (values above the identity count are dropped; full rank and the model's dims are always added)")
    qa_exp_dims: tuple[int, ...] = opt((5, 10, 15, 20, 25, 35),
                                      "expression dims of the QA error grid (full rank and the model's dims are always added)")
    qa_vertices: int = opt(200, "vertices in the seeded sample the QA grid is evaluated on (0: all; the chosen dims always use all)")
    qa_seed: int = opt(0, "seed of the QA vertex sample")
    chunk_mib: int = opt(64, "size of one float64 vertex slab in MiB (memory / speed trade-off)")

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
class BuildModelResult:
    """What :func:`build_model_stage` produced.

    Attributes
    ----------
    bundle_dir, bilinear_json, report_html : Path (report None when QA is off)
    id_dims, exp_dims : int
        Dims used (after clipping); ``*_requested`` as asked.
    n_identities, n_expressions, n_vertices : int
    recon_mean_mm, recon_max_mm, recon_rms_mm : float or None
        Exact training reconstruction error at the chosen dims (None when QA is off).
    tensor_bytes : int
        Size of the float32 training tensor.
    peak_rss_bytes : int
        Process peak resident set size when the stage finished (``ru_maxrss``).
    seconds : dict
        Wall time per step and ``total``.
    """

    bundle_dir: Path
    bilinear_json: Path
    report_html: Path | None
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
    seconds: dict


class _SampleGatherer:
    """``mode_grams`` callback copying the QA vertex sample out of each slab (no extra pass)."""

    def __init__(self, I: int, E: int, vertices: np.ndarray):
        self.vertices = vertices
        self.X = np.empty((I, E, 3 * len(vertices)))

    def __call__(self, sl: slice, X: np.ndarray) -> None:
        a, b = np.searchsorted(self.vertices, [sl.start, sl.stop])
        local = self.vertices[a:b] - sl.start
        self.X[:, :, 3 * a : 3 * b] = X[:, :, (3 * local[:, None] + np.arange(3)).ravel()]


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
) -> tuple[BilinearModel, ReconQA | None, dict]:
    """Build the model and its reconstruction QA from an in-memory tensor (two slab passes).

    Returns ``(model, qa, seconds)``; the QA's vertex sample is gathered during the Gram pass
    and the exact chosen-dims errors during the core pass, so the tensor is read twice.
    """
    seconds = {}
    T = check_tensor(tensor, name)
    I, E, n, _ = T.shape
    chunk = options.chunk_mib << 20
    t = time.perf_counter()
    sample = None
    if options.qa:
        verts = sample_vertices(n, options.qa_vertices, options.qa_seed)
        sample = _SampleGatherer(I, E, np.arange(n) if verts is None else verts)
    G_id, G_exp = mode_grams(T, chunk_bytes=chunk, progress=progress, name=name, on_slab=sample)
    U_id, sv_id = eigenbasis(G_id)
    U_exp, sv_exp = eigenbasis(G_exp)
    K_id, K_exp = min(options.id_dims, I), min(options.exp_dims, E)
    seconds["gram_eigen"] = time.perf_counter() - t
    t = time.perf_counter()
    acc = ResidualAccumulator(U_id[:, :K_id], U_exp[:, :K_exp], n) if options.qa else None
    core = mode_product_core(T, U_id[:, :K_id], U_exp[:, :K_exp], chunk_bytes=chunk,
                             progress=progress, name=name, on_slab=acc)
    seconds["core" + ("_and_exact_error" if options.qa else "")] = time.perf_counter() - t
    h = HosvdResult(core, U_id, U_exp, sv_id, sv_exp, K_id, K_exp)
    info = {**hosvd_info(h, options.build_options(), I, E), **(extra_info or {})}
    model = model_from_hosvd(h, faces, template_faces=template_faces, uv=uv, faces_uv=faces_uv,
                             tester_names=tester_names, build_info=info)
    qa = None
    if options.qa:
        t = time.perf_counter()
        grid = grid_errors(sample.X, U_id, U_exp, resolve_grid(options.qa_id_dims, I, (K_id,)),
                           resolve_grid(options.qa_exp_dims, E, (K_exp,)),
                           vertices=None if len(sample.vertices) == n else sample.vertices,
                           n_vertices=n, seed=options.qa_seed)
        seconds["qa_grid"] = time.perf_counter() - t
        qa = ReconQA(acc.result(), grid, dict(seconds))
    return model, qa, seconds


def _check_destination(out_dir: Path) -> None:
    check_replaceable(out_dir, META, "model bundle")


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
    """Write bundle + QA report as one directory artifact, atomically; returns ``bilinear.json``.

    ``seconds`` is updated in place with ``write_bundle``, ``write_report`` and ``total``
    (from ``t0``, a ``time.perf_counter()`` stamp).
    """
    out_dir = Path(out_dir)
    _check_destination(out_dir)
    t0 = time.perf_counter() if t0 is None else t0
    with atomic_directory(out_dir) as tmp:
        t = time.perf_counter()
        meta_path = write_bundle_files(tmp, model, options=options, inputs=inputs)
        seconds["write_bundle"] = time.perf_counter() - t
        if qa is not None:
            from .qa_report import build_model_report

            t = time.perf_counter()
            qa_dir = tmp / "qa"
            qa_dir.mkdir()
            # (n, 2): mean and max over the training meshes, per vertex, mm
            np.save(qa_dir / "per_vertex_error_mm.npy", np.stack(
                [qa.chosen.per_vertex_mean_mm, qa.chosen.per_vertex_max_mm], axis=1), allow_pickle=False)
            report = build_model_report(model, qa, seconds={**seconds, "total_before_report": time.perf_counter() - t0},
                                        source=source)
            report.write_contents(qa_dir)
            seconds["write_report"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t0
    return out_dir / meta_path.name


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
        Bad destination or tensor.
    """
    from ..datasets.facewarehouse import read_facewarehouse

    options = options or BuildModelOptions()
    dataset_root, out_dir = Path(dataset_root), Path(out_dir)
    _check_destination(out_dir)
    t0 = time.perf_counter()
    reader_progress = None if progress is None else (lambda d, n: progress(d, n, "reading testers"))
    data = read_facewarehouse(dataset_root, testers=options.n_identities or None,
                              n_expressions=options.n_expressions or None, source=options.source,
                              units=options.units, progress=reader_progress, lazy=True)
    seconds = {"read": time.perf_counter() - t0}
    tmpl = data.template
    tri = tmpl.triangulated()
    uniform = tmpl.is_uniform
    model, qa, s = build_from_tensor(
        data.tensor, options, faces=tri.F, template_faces=tmpl.faces if uniform else None,
        uv=tmpl.uv if uniform and tmpl.uv is not None else None,
        faces_uv=tmpl.faces_uv if uniform and tmpl.uv is not None else None,
        tester_names=data.tester_names, progress=progress, name=str(dataset_root),
        extra_info={"source": dict(data.source), "template_polygons":
                    "stored" if uniform else "mixed polygon sizes: only the triangulation is stored"})
    seconds.update(s)
    meta_path = write_stage_output(out_dir, model, qa, options, {"dataset": dataset_root}, seconds,
                                   source=data.source, t0=t0)
    return BuildModelResult(
        bundle_dir=out_dir, bilinear_json=meta_path,
        report_html=(out_dir / "qa" / "index.html") if qa is not None else None,
        id_dims=model.id_dims, exp_dims=model.exp_dims,
        id_dims_requested=options.id_dims, exp_dims_requested=options.exp_dims,
        n_identities=model.n_identities, n_expressions=model.n_expressions, n_vertices=model.n_vertices,
        recon_mean_mm=None if qa is None else qa.chosen.mean_mm,
        recon_max_mm=None if qa is None else qa.chosen.max_mm,
        recon_rms_mm=None if qa is None else qa.chosen.rms_mm,
        tensor_bytes=int(data.tensor.nbytes),
        peak_rss_bytes=int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024,
        seconds=seconds,
    )
