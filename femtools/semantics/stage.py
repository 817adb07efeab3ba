"""The ``semantics`` stage: the model's semantic data as one versioned JSON file (paper II-C).

Writes, as one directory swapped in atomically::

    out_dir/semantics.json      schema femtools.semantics v1 (docs/semantics.md)
    out_dir/options.json        provenance (options, version, input checksums)
    out_dir/qa/index.html       mean shape with upper face, 49 landmarks, 17 contours; segments

Sources (``SemanticsOptions.source``): ``synthetic`` regenerates the synthetic template of
the synth output and derives the semantics from its parametric
coordinates; ``import`` reads user-marked files; ``transfer`` carries semantics marked on a
reference mesh (the donor the model was registered to) through the transfer stage's
correspondence map; ``auto`` picks import, then transfer, then synthetic, by what is given.
The transfer stage's segments are attached whenever a transfer directory is given.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from ..errors import InputError, OptionsError
from ..options import opt
from ..stage import StageResult, run_stage
from .artifacts import SEMANTICS_FILE
from .schema import Semantics

__all__ = ["SemanticsOptions", "SemanticsResult", "SemanticsInputs", "semantics_stage"]

STEPS = ("make", "check", "write")


@dataclass(frozen=True, kw_only=True)
class SemanticsOptions:
    """Options of the ``semantics`` stage (its input files are arguments: :class:`SemanticsInputs`)."""

    source: Literal["auto", "synthetic", "import", "transfer"] = opt(
        "auto", "where the semantics come from: generated for the synthetic template, imported from user-marked "
        "files, transferred from a reference mesh, or auto (import, else transfer, else synthetic)")
    segments: Literal["auto", "skip"] = opt("auto", "attach the transfer stage's segments when available, or skip")
    render: bool = opt(True, "write the QA report with figures (needs off-screen OpenGL)")
    image_size: tuple[int, ...] = opt((400, 400), "width,height of one figure panel in pixels", min=16, max=8192)

    def __post_init__(self):
        if self.source not in ("auto", "synthetic", "import", "transfer"):
            raise OptionsError(f"source must be auto, synthetic, import or transfer, got {self.source!r}")
        if self.segments not in ("auto", "skip"):
            raise OptionsError(f"segments must be auto or skip, got {self.segments!r}")
        if len(self.image_size) != 2 or min(self.image_size) < 16:
            raise OptionsError(f"image_size must be width,height >= 16 pixels, got {self.image_size}")


@dataclass(frozen=True, kw_only=True)
class SemanticsInputs:
    """The files the semantics come from (each optional; the source decides which are needed).

    Attributes
    ----------
    synth_dir : path or None
        Output of ``femtools synth`` (its template regenerates the synthetic semantics).
    transfer_dir : path or None
        Output of ``femtools transfer``: its segments are attached, and its correspondence map
        carries the reference's semantics for ``source=transfer``.
    import_paths : tuple of path
        User-marked files to import (semantics JSON, 49-landmark JSON, text/CSV items), merged.
    reference : path or None
        Semantics JSON marked on the reference mesh (``source=transfer``).
    reference_mesh : path or None
        The mesh that JSON indexes: the donor (``.mat`` / ``.h5``) or an ``.obj`` / ``.ply``.
    """

    synth_dir: str | os.PathLike | None = None
    transfer_dir: str | os.PathLike | None = None
    import_paths: tuple = ()
    reference: str | os.PathLike | None = None
    reference_mesh: str | os.PathLike | None = None

    def resolve_source(self, source: str) -> str:
        """The source ``auto`` stands for, checked to have its inputs."""
        src = source
        if src == "auto":
            src = "import" if self.import_paths else "transfer" if self.reference else \
                "synthetic" if self.synth_dir else ""
            if not src:
                raise OptionsError("nothing to make semantics from: give a synth directory, a file to import, or a "
                                   "reference with its mesh and a transfer directory")
        need = {"synthetic": [("synth_dir", self.synth_dir)], "import": [("import", self.import_paths)],
                "transfer": [("reference", self.reference), ("reference_mesh", self.reference_mesh),
                             ("transfer_dir", self.transfer_dir)]}[src]
        missing = [k for k, v in need if not v]
        if missing:
            raise OptionsError(f"source={src} needs {', '.join(missing)}")
        return src

    def fingerprinted(self, source: str) -> dict:
        """The inputs this source reads, for ``options.json``."""
        if source == "import":
            return {f"import_{i}": p for i, p in enumerate(self.import_paths)}
        out = {k: getattr(self, k) for k in ("synth_dir", "transfer_dir", "reference", "reference_mesh")}
        return {k: v for k, v in out.items() if v is not None}


@dataclass(frozen=True)
class SemanticsResult(StageResult):
    """What :func:`semantics_stage` produced (``out_dir``, ``seconds``, ``warnings`` from :class:`StageResult`).

    Attributes
    ----------
    paths : dict of str -> Path
        ``semantics``, ``options`` and (when rendered) ``report``.
    semantics : Semantics
    source : str
        The source used (``auto`` resolved).
    counts : dict
        Written to the report: upper-face size, contour lengths, segments.
    """

    paths: dict
    semantics: Semantics
    source: str
    counts: dict

    def summary(self) -> dict:
        s = self.semantics
        return {"source": s.source, "upper_face_vertices": int(len(s.upper_face)), "landmarks": int(len(s.landmarks)),
                "contours": len(s.contours), "segments": list(s.segment_names)}


def _synthetic(model, synth_dir: Path) -> Semantics:
    from ..synth.artifacts import read_synth
    from .synthetic import synthetic_semantics

    synth = read_synth(synth_dir)
    template = synth.template()
    if template.n_vertices != model.n_vertices:
        raise InputError(synth.record, f"the synthetic template has {template.n_vertices} vertices but the model "
                                       f"{model.n_vertices}: the bundle was not built from this synth output")
    tf = model.template_faces
    if tf is not None and (tf.shape != template.quads.shape or not np.array_equal(tf, template.quads)):
        raise InputError(synth.record, "the synthetic template's quads differ from the bundle's template faces: "
                                       "the bundle was not built from this synth output")
    return synthetic_semantics(template, np.asarray(model.faces), mesh=f"model bundle ({model.n_vertices} vertices)")


def _reference_vertices(path: Path) -> np.ndarray:
    if path.suffix.lower() in (".mat", ".h5", ".hdf5"):
        from ..datasets.bfm import read_donor

        return np.asarray(read_donor(path).shape_mean, dtype=np.float64)
    from ..mesh import read_mesh

    if not path.is_file():
        raise InputError(path, "reference mesh does not exist")
    return np.asarray(read_mesh(path).V, dtype=np.float64)


def _transferred(model, reference: Path, reference_mesh: Path, transfer_dir: Path) -> Semantics:
    from .io import read_semantics
    from .transfer import transfer_through_map

    V_ref = _reference_vertices(reference_mesh)
    ref = read_semantics(reference, n_vertices=len(V_ref))
    from ..transfer.artifacts import read_transfer

    tr = read_transfer(transfer_dir, n_vertices=model.n_vertices)
    cmap_path = tr.path("correspondence")
    cmap = tr.cmap
    if cmap.n_donor != len(V_ref):
        raise InputError(cmap_path, f"map refers to {cmap.n_donor} reference vertices but {reference_mesh} has "
                                    f"{len(V_ref)}: it was not registered to this reference")
    return transfer_through_map(ref, V_ref, cmap, np.asarray(model.faces),
                                mesh=f"model bundle ({model.n_vertices} vertices)",
                                provenance={"reference": str(reference), "reference_mesh": str(reference_mesh),
                                            "correspondence": str(cmap_path)})


def read_transfer_segments(transfer_dir: Path, n: int) -> dict | None:
    """Segments written by ``femtools transfer`` as Semantics fields, or None if it wrote none."""
    from ..transfer.artifacts import read_transfer

    tr = read_transfer(transfer_dir, n_vertices=n, correspondence=False)
    if not tr.segment_names:
        return None
    out = {"segment_names": tr.segment_names}
    if tr.segment_labels is not None:
        out["segment_labels"] = tr.segment_labels
    if tr.segment_weights is not None:
        out["segment_weights"] = tr.segment_weights
    return out


def semantics_stage(bundle_dir: str | os.PathLike, out_dir: str | os.PathLike,
                    options: SemanticsOptions | None = None, inputs: SemanticsInputs | None = None, *,
                    progress: Callable[..., None] | None = None) -> SemanticsResult:
    """Run ``femtools semantics``: make, check and write the model's semantics with a QA report.

    Parameters
    ----------
    bundle_dir : path-like
        The model bundle (vertex count, faces, mean shape for the figures).
    out_dir : path-like
        Created or replaced as a whole; a non-empty directory that is not a semantics output is
        refused.
    options : SemanticsOptions, optional
    inputs : SemanticsInputs
        The synth output, transfer output, files to import or reference to use.
    progress : callable(done, total, label), optional

    Raises
    ------
    InputError
        Naming the file: a bad bundle, synth directory, import file, reference or map; semantics
        not on the model's surface or contours not along its edges. Nothing is written on failure.
    OptionsError
        The chosen source lacks an input.
    """
    from ..model import load_bundle
    from .io import import_semantics, write_semantics
    from .paths import check_on_mesh

    inputs = inputs or SemanticsInputs()
    with run_stage("semantics", out_dir, options, SemanticsOptions, marker=SEMANTICS_FILE, what="semantics output",
                   steps=STEPS, progress=progress) as run:
        options = run.options
        src = inputs.resolve_source(options.source)
        with run.step("make"):
            bundle_dir = Path(bundle_dir)
            model = load_bundle(bundle_dir, mmap=True)
            F, n = np.asarray(model.faces), model.n_vertices
            if src == "synthetic":
                sem = _synthetic(model, Path(inputs.synth_dir))
            elif src == "import":
                sem = import_semantics(list(inputs.import_paths), n_vertices=n, faces=F,
                                       mesh=f"model bundle ({n} vertices)")
            else:
                sem = _transferred(model, Path(inputs.reference), Path(inputs.reference_mesh),
                                   Path(inputs.transfer_dir))
            run.inputs.update(bundle=bundle_dir, **inputs.fingerprinted(src))
        with run.step("check"):
            if inputs.transfer_dir is not None and options.segments == "auto":
                seg = read_transfer_segments(Path(inputs.transfer_dir), n)
                if seg is None:
                    run.warnings.append(f"{inputs.transfer_dir} holds no segments; segments kept from the {src} "
                                        "semantics")
                else:
                    sem = sem.replace(segment_labels=None, segment_weights=None, segment_names=())
                    sem = sem.replace(**seg, provenance={**sem.provenance,
                                                          "segments": f"transferred ({inputs.transfer_dir})"})
            elif options.segments == "skip" and sem.has_segments:
                sem = sem.replace(segment_labels=None, segment_weights=None, segment_names=(),
                                  provenance={**sem.provenance, "segments": None})
            check_on_mesh(sem, F, name=f"{src} semantics for {bundle_dir}")
        lengths = [len(c) for c in sem.contours]
        counts = {"source": sem.source, "n_vertices": n, "upper_face_vertices": int(len(sem.upper_face)),
                  "upper_face_fraction": round(len(sem.upper_face) / n, 4), "landmarks": len(sem.landmarks),
                  "distinct_landmark_vertices": int(len(np.unique(sem.landmarks))), "contours": len(lengths),
                  "contour_vertices_min": min(lengths), "contour_vertices_max": max(lengths),
                  "segments": ", ".join(sem.segment_names) or "none", "bundle": str(bundle_dir)}
        paths = {"semantics": run.final(SEMANTICS_FILE), "options": run.final("options.json")}
        with run.step("write"):
            write_semantics(run.tmp / SEMANTICS_FILE, sem)
            if options.render:
                from .qa_report import semantics_report

                V = np.asarray(model.synthesize(model.mu_alpha, model.mu_beta), dtype=np.float64)
                paths["report"] = run.write_report(semantics_report(V, F, sem, counts,
                                                                    size=tuple(options.image_size)))
    return SemanticsResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings), paths=paths,
                           semantics=sem, source=src, counts=counts)
