"""The ``semantics`` stage: the model's semantic data as one versioned JSON file (paper II-C).

Writes, as one directory swapped in atomically::

    out_dir/semantics.json      schema femtools.semantics v1 (docs/semantics.md)
    out_dir/options.json        provenance (options, version, input checksums)
    out_dir/qa/index.html       mean shape with upper face, 49 landmarks, 17 contours; segments

Sources (``SemanticsOptions.source``): ``synthetic`` regenerates the synthetic template from
the synth directory's ``options.json`` and derives the semantics from its parametric
coordinates; ``import`` reads user-marked files; ``transfer`` carries semantics marked on a
reference mesh (the donor the model was registered to) through the transfer stage's
correspondence map; ``auto`` picks import, then transfer, then synthetic, by what is given.
The transfer stage's segments are attached whenever a transfer directory is given.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from ..atomic import atomic_directory, check_replaceable
from ..errors import InputError, OptionsError
from ..options import opt
from .carry import carry_semantics
from .schema import Semantics

__all__ = ["SemanticsOptions", "SemanticsResult", "semantics_stage", "carry_semantics", "SEMANTICS_FILE",
           "load_synthetic_template"]

SEMANTICS_FILE = "semantics.json"


@dataclass(frozen=True, kw_only=True)
class SemanticsOptions:
    """Options of the ``semantics`` stage."""

    source: Literal["auto", "synthetic", "import", "transfer"] = opt(
        "auto", "where the semantics come from: generated for the synthetic template, imported from user-marked "
        "files, transferred from a reference mesh, or auto (import, else transfer, else synthetic)")
    synth_dir: str = opt("", "output of `femtools synth` (its options.json regenerates the template)")
    transfer_dir: str = opt("", "output of `femtools transfer`: its segments are attached, and its "
                                "correspondence.npz maps the model onto the reference for source=transfer")
    import_path: str = opt("", "user-marked file to import: a femtools.semantics JSON, a femtools.landmarks JSON "
                               "(49 inner landmarks) or a text/CSV item file")
    reference: str = opt("", "semantics JSON marked on the reference mesh (source=transfer)")
    reference_mesh: str = opt("", "the reference mesh that JSON indexes: the donor (.mat/.h5) or a .obj/.ply "
                                  "with the donor's vertices")
    segments: Literal["auto", "skip"] = opt("auto", "attach the transfer stage's segments when available, or skip")
    render: bool = opt(True, "write the QA report with figures (needs off-screen OpenGL)")
    image_size: tuple[int, ...] = opt((400, 400), "width,height of one figure panel in pixels")

    def __post_init__(self):
        if self.source not in ("auto", "synthetic", "import", "transfer"):
            raise OptionsError(f"source must be auto, synthetic, import or transfer, got {self.source!r}")
        if self.segments not in ("auto", "skip"):
            raise OptionsError(f"segments must be auto or skip, got {self.segments!r}")
        if len(self.image_size) != 2 or min(self.image_size) < 16:
            raise OptionsError(f"image_size must be width,height >= 16 pixels, got {self.image_size}")


@dataclass(frozen=True)
class SemanticsResult:
    """What :func:`semantics_stage` produced.

    Attributes
    ----------
    out_dir : Path
    paths : dict of str -> Path
        ``semantics``, ``options`` and (when rendered) ``report``.
    semantics : Semantics
    source : str
        The source used (``auto`` resolved).
    summary : dict
        Counts written to the report: upper-face size, contour lengths, segments.
    warnings : tuple of str
    seconds : dict
    """

    out_dir: Path
    paths: dict
    semantics: Semantics
    source: str
    summary: dict
    warnings: tuple
    seconds: dict


def load_synthetic_template(synth_dir: str | os.PathLike):
    """The synthetic template of a ``femtools synth`` output, regenerated from its options.json."""
    from ..synth.template import build_template

    p = Path(synth_dir) / "options.json"
    try:
        meta = json.loads(p.read_text(encoding="utf-8"))
        n = meta["options"]["template_vertices"]
    except FileNotFoundError:
        raise InputError(p, "missing: not a `femtools synth` output directory") from None
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise InputError(p, f"does not record options.template_vertices ({exc})") from None
    if meta.get("stage") != "synth" or not isinstance(n, int) or isinstance(n, bool) or n < 200:
        raise InputError(p, "not the options.json of a `femtools synth` run")
    return build_template(n)


def _synthetic(model, synth_dir: Path) -> Semantics:
    from .synthetic import synthetic_semantics

    template = load_synthetic_template(synth_dir)
    p = synth_dir / "options.json"
    if template.n_vertices != model.n_vertices:
        raise InputError(p, f"the synthetic template has {template.n_vertices} vertices but the model "
                            f"{model.n_vertices}: the bundle was not built from this synth output")
    tf = model.template_faces
    if tf is not None and (tf.shape != template.quads.shape or not np.array_equal(tf, template.quads)):
        raise InputError(p, "the synthetic template's quads differ from the bundle's template faces: "
                            "the bundle was not built from this synth output")
    return synthetic_semantics(template, np.asarray(model.faces), mesh=f"model bundle ({model.n_vertices} vertices)")


def _reference_vertices(path: Path) -> np.ndarray:
    if path.suffix.lower() in (".mat", ".h5", ".hdf5"):
        from ..transfer.stage import read_donor

        return np.asarray(read_donor(path).shape_mean, dtype=np.float64)
    from ..mesh import read_mesh

    if not path.is_file():
        raise InputError(path, "reference mesh does not exist")
    return np.asarray(read_mesh(path).V, dtype=np.float64)


def _transferred(model, reference: Path, reference_mesh: Path, transfer_dir: Path) -> Semantics:
    from ..transfer.correspondence import load_map
    from .io import read_semantics
    from .transfer import transfer_through_map

    V_ref = _reference_vertices(reference_mesh)
    ref = read_semantics(reference, n_vertices=len(V_ref))
    cmap_path = transfer_dir / "correspondence.npz"
    cmap = load_map(cmap_path)
    if cmap.n_vertices != model.n_vertices:
        raise InputError(cmap_path, f"map has {cmap.n_vertices} model vertices, the bundle {model.n_vertices}")
    if cmap.n_donor != len(V_ref):
        raise InputError(cmap_path, f"map refers to {cmap.n_donor} reference vertices but {reference_mesh} has "
                                    f"{len(V_ref)}: it was not registered to this reference")
    return transfer_through_map(ref, V_ref, cmap, np.asarray(model.faces),
                                mesh=f"model bundle ({model.n_vertices} vertices)",
                                provenance={"reference": str(reference), "reference_mesh": str(reference_mesh),
                                            "correspondence": str(cmap_path)})


def read_transfer_segments(transfer_dir: Path, n: int) -> dict | None:
    """Segments written by ``femtools transfer`` as Semantics fields, or None if it wrote none."""
    meta_p, lab_p, w_p = (transfer_dir / f for f in ("segments.json", "segments_labels.npy", "segments_weights.npy"))
    if not meta_p.is_file():
        return None
    try:
        names = json.loads(meta_p.read_text(encoding="utf-8"))["names"]
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise InputError(meta_p, f"cannot read the segment names ({exc})") from None
    out = {"segment_names": tuple(names)}
    for key, p in (("segment_labels", lab_p), ("segment_weights", w_p)):
        if p.is_file():
            try:
                a = np.load(p, allow_pickle=False)
            except (OSError, ValueError, EOFError) as exc:
                raise InputError(p, f"not a readable .npy array ({exc})") from None
            if len(a) != n:
                raise InputError(p, f"{len(a)} rows but the model has {n} vertices")
            out[key] = a
    return out


def _check_destination(out_dir: Path) -> None:
    check_replaceable(out_dir, SEMANTICS_FILE, "semantics output")


def _resolve_source(options: SemanticsOptions, synth_dir, transfer_dir, import_path, reference) -> str:
    src = options.source
    if src == "auto":
        src = "import" if import_path else "transfer" if reference else "synthetic" if synth_dir else ""
        if not src:
            raise OptionsError("nothing to make semantics from: give a synth directory, a file to import, or a "
                               "reference with its mesh and a transfer directory")
    need = {"synthetic": [("synth_dir", synth_dir)], "import": [("import_path", import_path)],
            "transfer": [("reference", reference), ("reference_mesh", options.reference_mesh),
                         ("transfer_dir", transfer_dir)]}[src]
    missing = [k for k, v in need if not v]
    if missing:
        raise OptionsError(f"source={src} needs {', '.join(missing)}")
    return src


def semantics_stage(bundle_dir: str | os.PathLike, out_dir: str | os.PathLike,
                    options: SemanticsOptions | None = None, *, synth_dir: str | os.PathLike | None = None,
                    transfer_dir: str | os.PathLike | None = None, import_path=None,
                    reference: str | os.PathLike | None = None,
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
    synth_dir, transfer_dir, reference : path-like, optional
        Override the options' fields of the same name.
    import_path : path-like or sequence of path-like, optional
        Overrides ``options.import_path``; several files are merged item by item.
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
    from ..provenance import write_options
    from .io import import_semantics, write_semantics
    from .paths import check_on_mesh

    options = options or SemanticsOptions()
    if not isinstance(options, SemanticsOptions):
        raise OptionsError(f"options must be SemanticsOptions, got {type(options).__name__}")
    t0 = time.perf_counter()
    synth_dir = synth_dir if synth_dir is not None else (options.synth_dir or None)
    transfer_dir = transfer_dir if transfer_dir is not None else (options.transfer_dir or None)
    import_path = import_path if import_path is not None else (options.import_path or None)
    reference = reference if reference is not None else (options.reference or None)
    src = _resolve_source(options, synth_dir, transfer_dir, import_path, reference)
    bundle_dir, out_dir = Path(bundle_dir), Path(out_dir)
    _check_destination(out_dir)
    model = load_bundle(bundle_dir, mmap=True)
    F = np.asarray(model.faces)
    n = model.n_vertices
    mesh = f"model bundle ({n} vertices)"
    if src == "synthetic":
        sem = _synthetic(model, Path(synth_dir))
    elif src == "import":
        sem = import_semantics(import_path if not isinstance(import_path, (str, os.PathLike)) else [import_path],
                               n_vertices=n, faces=F, mesh=mesh)
    else:
        sem = _transferred(model, Path(reference), Path(options.reference_mesh), Path(transfer_dir))
    seconds = {"make": round(time.perf_counter() - t0, 3)}
    if progress is not None:
        progress(1, 3, src)

    warnings = []
    if transfer_dir is not None and options.segments == "auto":
        seg = read_transfer_segments(Path(transfer_dir), n)
        if seg is None:
            warnings.append(f"{transfer_dir} holds no segments; segments kept from the {src} semantics")
        else:
            sem = sem.replace(segment_labels=None, segment_weights=None, segment_names=())
            sem = sem.replace(**seg, provenance={**sem.provenance, "segments": f"transferred ({transfer_dir})"})
    elif options.segments == "skip" and sem.has_segments:
        sem = sem.replace(segment_labels=None, segment_weights=None, segment_names=(),
                          provenance={**sem.provenance, "segments": None})
    check_on_mesh(sem, F, name=f"{src} semantics for {bundle_dir}")

    lengths = [len(c) for c in sem.contours]
    summary = {"source": sem.source, "n_vertices": n, "upper_face_vertices": int(len(sem.upper_face)),
               "upper_face_fraction": round(len(sem.upper_face) / n, 4), "landmarks": len(sem.landmarks),
               "distinct_landmark_vertices": int(len(np.unique(sem.landmarks))), "contours": len(lengths),
               "contour_vertices_min": min(lengths), "contour_vertices_max": max(lengths),
               "segments": ", ".join(sem.segment_names) or "none", "bundle": str(bundle_dir)}
    inputs = {"bundle": bundle_dir / "bilinear.json"}
    for key, p in (("synth_dir", synth_dir), ("transfer_dir", transfer_dir), ("reference", reference),
                   ("reference_mesh", options.reference_mesh or None)):
        if p is not None and src != "import":
            inputs[key] = p
    if import_path is not None and src == "import":
        files = [import_path] if isinstance(import_path, (str, os.PathLike)) else list(import_path)
        inputs.update({f"import_{i}": p for i, p in enumerate(files)})
    paths = {"semantics": out_dir / SEMANTICS_FILE, "options": out_dir / "options.json"}
    with atomic_directory(out_dir) as tmp:
        write_semantics(tmp / SEMANTICS_FILE, sem)
        if progress is not None:
            progress(2, 3, "write")
        if options.render:
            from .qa_report import semantics_report

            V = np.asarray(model.synthesize(model.mu_alpha, model.mu_beta), dtype=np.float64)
            (tmp / "qa").mkdir()
            semantics_report(V, F, sem, summary, size=tuple(options.image_size)).write_contents(tmp / "qa")
            paths["report"] = out_dir / "qa" / "index.html"
        seconds["total"] = round(time.perf_counter() - t0, 3)
        write_options(tmp, "semantics", options, inputs)
    if progress is not None:
        progress(3, 3, "report")
    return SemanticsResult(out_dir=out_dir, paths=paths, semantics=sem, source=src, summary=summary,
                           warnings=tuple(warnings), seconds=seconds)
