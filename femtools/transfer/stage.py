"""The ``transfer`` stage: registered model mesh + donor -> albedo model and segments (II-B, II-C).

Reads ``register_dir/step3_vertices.npy`` (:data:`REGISTERED_VERTICES`, the model mesh after
registration step 3) and the model faces from the bundle (``bundle_dir`` argument, or the
bundle path recorded in ``register_dir/registration.json`` as ``model.bundle``), and writes, as one directory
swapped in atomically::

    out_dir/correspondence.npz      the model -> donor map (femtools.transfer.save_map)
    out_dir/albedo_mean.npy         (n, 3) float64 RGB in [0, 1]
    out_dir/albedo_basis.npy        (3n, M) float32
    out_dir/albedo_std.npy          (M,) float64
    out_dir/segments_labels.npy     (n,) int8, -1 = none        (when the donor has segments)
    out_dir/segments_weights.npy    (n, S) float64, rows sum 1
    out_dir/segments.json           segment names, label counts
    out_dir/transfer.json           distance stats, Gram deviation, warnings, timings
    out_dir/options.json            provenance
    out_dir/qa/index.html           Fig. 3a / Fig. 5 / distance figures
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from ..atomic import atomic_directory, check_replaceable, read_json, save_npy, write_json
from ..errors import InputError, OptionsError
from ..options import opt
from ..datasets.bfm import read_donor  # re-exported: the stages' one donor reader
from ..progress import step_timer

__all__ = ["TransferOptions", "TransferResult", "transfer_stage", "read_donor", "REGISTERED_VERTICES",
           "REGISTRATION_JSON", "TRANSFER_FILES"]

#: the registered model mesh the registration stage writes into its output directory
REGISTERED_VERTICES = "step3_vertices.npy"
#: the registration record: ``model.bundle`` names the bundle, ``donor.n_vertices`` is checked
REGISTRATION_JSON = "registration.json"
#: artifact name -> file name inside the transfer directory
TRANSFER_FILES = {
    "correspondence": "correspondence.npz",
    "albedo_mean": "albedo_mean.npy",
    "albedo_basis": "albedo_basis.npy",
    "albedo_std": "albedo_std.npy",
    "segments_labels": "segments_labels.npy",
    "segments_weights": "segments_weights.npy",
    "segments": "segments.json",
    "transfer": "transfer.json",
    "options": "options.json",
    "report": "qa/index.html",
}




@dataclass(frozen=True, kw_only=True)
class TransferOptions:
    """Options of the ``transfer`` stage."""

    mode: Literal["barycentric", "nearest"] = opt(
        "barycentric", "correspondence: closest donor surface point with barycentric interpolation (better) or "
        "nearest donor vertex (the paper's way)")
    max_distance_mm: float = opt(3.0, "warn when registered vertices lie farther than this from the donor surface "
                                     "(the paper's 3 mm outlier threshold)")
    max_far_fraction: float = opt(0.05, "warn when more than this fraction of vertices is beyond max_distance_mm")
    segments: Literal["auto", "require", "skip"] = opt(
        "auto", "transfer the donor's segments when it has them (auto), fail if it has none (require), or skip")
    label_rule: Literal["face", "nearest"] = opt(
        "face", "binary segment label: largest barycentric weight among the closest triangle's corners, or the "
        "nearest donor vertex's label")
    smoothing_steps: int = opt(3, "heat-diffusion steps for the smooth segment weights (0: none)")
    smoothing_time: float = opt(2.0, "diffusion time per step in squared mean edge lengths (blur ~ "
                                    "sqrt(2 * steps * time) edges)")
    qa: bool = opt(True, "write the QA report with figures (needs off-screen OpenGL)")
    image_size: tuple[int, ...] = opt((400, 400), "width,height of one figure panel in pixels")

    def __post_init__(self):
        if self.mode not in ("barycentric", "nearest"):
            raise OptionsError(f"mode must be barycentric or nearest, got {self.mode!r}")
        if not self.max_distance_mm > 0:
            raise OptionsError(f"max_distance_mm must be > 0, got {self.max_distance_mm}")
        if not 0 <= self.max_far_fraction <= 1:
            raise OptionsError(f"max_far_fraction must be in [0, 1], got {self.max_far_fraction}")
        if self.segments not in ("auto", "require", "skip"):
            raise OptionsError(f"segments must be auto, require or skip, got {self.segments!r}")
        if self.label_rule not in ("face", "nearest"):
            raise OptionsError(f"label_rule must be face or nearest, got {self.label_rule!r}")
        if self.smoothing_steps < 0 or not self.smoothing_time >= 0:
            raise OptionsError("smoothing_steps and smoothing_time must be >= 0")
        if len(self.image_size) != 2 or min(self.image_size) < 16:
            raise OptionsError(f"image_size must be width,height >= 16 pixels, got {self.image_size}")


@dataclass(frozen=True)
class TransferResult:
    """What :func:`transfer_stage` produced.

    Attributes
    ----------
    out_dir : Path
    paths : dict of str -> Path
        Files written (keys of :data:`TRANSFER_FILES`; segments/report only when written).
    n_vertices, n_donor_vertices, n_components : int
    mode : str
    distance_mm : dict
        ``mean, median, p95, max, rms, n`` of the correspondence distance (mm).
    far_fraction : float
        Fraction of model vertices beyond ``max_distance_mm`` from the donor surface.
    gram : dict
        :func:`~femtools.transfer.albedo.gram_deviation` of the transferred basis.
    segment_names : tuple of str
        Empty when segments were not transferred.
    warnings : tuple of str
    seconds : dict
    """

    out_dir: Path
    paths: dict
    n_vertices: int
    n_donor_vertices: int
    n_components: int
    mode: str
    distance_mm: dict
    far_fraction: float
    gram: dict
    segment_names: tuple
    warnings: tuple
    seconds: dict



def _read_registration(register_dir: Path) -> dict | None:
    rj = register_dir / REGISTRATION_JSON
    if not rj.is_file():
        return None
    meta = read_json(rj)
    if not isinstance(meta, dict):
        raise InputError(rj, "is not a JSON object")
    return meta


def _bundle_from_registration(register_dir: Path, meta: dict | None) -> Path:
    rj = register_dir / REGISTRATION_JSON
    if meta is None:
        raise InputError(register_dir, f"no {REGISTRATION_JSON} to name the model bundle; pass the bundle explicitly")
    model = meta.get("model")
    v = model.get("bundle") if isinstance(model, dict) else None
    if not isinstance(v, str) or not v:
        raise InputError(rj, "does not record the model bundle (model.bundle); pass the bundle explicitly")
    p = Path(v)
    # recorded as given to `femtools register`: relative to where that ran, else to register_dir
    if not p.is_absolute() and not p.is_dir() and (register_dir / p).is_dir():
        p = register_dir / p
    return p


def _read_registered(register_dir: Path, n_model: int) -> np.ndarray:
    p = register_dir / REGISTERED_VERTICES
    if not p.is_file():
        raise InputError(p, "missing: run `femtools register` first (the registered model mesh, step 3)")
    try:
        V = np.load(p, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(p, f"not a readable .npy array ({exc})") from None
    if V.ndim != 2 or V.shape[1] != 3 or not np.issubdtype(V.dtype, np.number):
        raise InputError(p, f"expected (n, 3) vertices, got shape {V.shape} dtype {V.dtype}")
    if len(V) != n_model:
        raise InputError(p, f"{len(V)} registered vertices but the model bundle has {n_model}")
    if not np.isfinite(V).all():
        raise InputError(p, "registered vertices hold NaN or infinite values")
    return V.astype(np.float64)


def _check_destination(out_dir: Path) -> None:
    check_replaceable(out_dir, TRANSFER_FILES["transfer"], "transfer output")


def transfer_stage(register_dir: str | os.PathLike, donor_path: str | os.PathLike, out_dir: str | os.PathLike,
                   options: TransferOptions | None = None, *, bundle_dir: str | os.PathLike | None = None,
                   correspondence: str | os.PathLike | None = None,
                   progress: Callable[..., None] | None = None) -> TransferResult:
    """Run ``femtools transfer``: correspondence map, albedo model, segments, QA report.

    Parameters
    ----------
    register_dir : path-like
        Output of ``femtools register`` (holds :data:`REGISTERED_VERTICES`).
    donor_path : path-like
        The donor the model was registered to (BFM 2009 ``.mat`` / 2017 ``.h5``).
    out_dir : path-like
        Created or replaced as a whole; a non-empty directory that is not a transfer output is
        refused.
    options : TransferOptions, optional
    bundle_dir : path-like, optional
        Model bundle (for the faces); default: the one ``registration.json`` records.
    correspondence : path-like, optional
        Reuse a saved map (``correspondence.npz``) instead of computing one; it must match the
        model's and the donor's vertex counts.
    progress : callable(done, total, label), optional

    Raises
    ------
    InputError
        Naming the file: missing or bad registered mesh, bundle, donor, map; a donor without
        segments with ``segments="require"``; a destination that is not a transfer output.
        Nothing is written on failure.
    """
    from ..model import load_bundle
    from ..provenance import write_options
    from ..geometry.stats import distance_stats
    from .albedo import gram_deviation, save_albedo, transfer_albedo
    from .correspondence import correspondence_map, load_map, save_map
    from .segments import transfer_segments

    options = options or TransferOptions()
    if not isinstance(options, TransferOptions):
        raise OptionsError(f"options must be TransferOptions, got {type(options).__name__}")
    t0 = time.perf_counter()
    seconds: dict = {}
    steps = 5

    step = step_timer(seconds, steps, progress)

    register_dir, donor_path, out_dir = Path(register_dir), Path(donor_path), Path(out_dir)
    _check_destination(out_dir)
    if not register_dir.is_dir():
        raise InputError(register_dir, "registration directory does not exist")
    meta = _read_registration(register_dir)
    bundle = Path(bundle_dir) if bundle_dir is not None else _bundle_from_registration(register_dir, meta)
    model = load_bundle(bundle, mmap=True)
    V = _read_registered(register_dir, model.n_vertices)
    F = np.asarray(model.faces)
    donor = read_donor(donor_path)
    recorded = (meta or {}).get("donor", {}).get("n_vertices") if isinstance((meta or {}).get("donor"), dict) else None
    if recorded is not None and int(recorded) != donor.n_vertices:
        raise InputError(donor_path, f"donor has {donor.n_vertices} vertices but the registration in {register_dir} "
                         f"was made against a donor with {recorded}")
    t = step(1, "read", t0)

    if correspondence is not None:
        cmap = load_map(correspondence)
        if cmap.n_vertices != len(V):
            raise InputError(correspondence, f"map has {cmap.n_vertices} model vertices, the model {len(V)}")
        if cmap.n_donor != donor.n_vertices:
            raise InputError(correspondence, f"map refers to {cmap.n_donor} donor vertices but {donor_path} has "
                             f"{donor.n_vertices}")
        cmap = cmap.with_mode(options.mode)
    else:
        cmap = correspondence_map(V, donor.shape_mean, donor.F, mode=options.mode, name=str(donor_path))
    t = step(2, "correspondence", t)

    albedo = transfer_albedo(cmap, donor)
    gram = gram_deviation(albedo.basis, np.sqrt(len(V) / donor.n_vertices))
    t = step(3, "albedo", t)

    seg = None
    if options.segments == "require" or (options.segments == "auto" and donor.segments is not None):
        seg = transfer_segments(cmap, donor, V, F, label_rule=options.label_rule,
                                smoothing_steps=options.smoothing_steps, smoothing_time=options.smoothing_time)
    t = step(4, "segments", t)

    stats = distance_stats(cmap.distance)
    surface = cmap.surface_distance
    far = float((surface > options.max_distance_mm).mean())
    warnings = []
    if far > options.max_far_fraction:
        warnings.append(f"{far:.1%} of model vertices are more than {options.max_distance_mm} mm from the donor "
                        f"surface (max {surface.max():.2f} mm): check the registration")
    if options.segments == "auto" and donor.segments is None:
        warnings.append("donor has no segmentation: segments not transferred")
    summary = {
        "n_vertices": len(V), "n_donor_vertices": donor.n_vertices, "n_components": albedo.n_components,
        "mode": cmap.mode, "distance_mm": stats, "surface_distance_mm": distance_stats(surface),
        "vertex_distance_mm": distance_stats(cmap.vertex_distance),
        "max_distance_mm": options.max_distance_mm, "far_fraction": far, "gram": gram,
        "orthonormalised": False, "albedo_units": albedo.units, "bundle_dir": str(bundle),
        "donor": str(donor_path), "donor_source": donor.source, "warnings": warnings,
        "segments": None if seg is None else list(seg.names),
    }
    paths = {}
    with atomic_directory(out_dir) as tmp:
        save_map(tmp / TRANSFER_FILES["correspondence"], cmap)
        save_albedo(tmp, albedo)
        if seg is not None:
            save_npy(tmp / TRANSFER_FILES["segments_labels"], seg.labels)
            save_npy(tmp / TRANSFER_FILES["segments_weights"], seg.weights)
            counts = np.bincount(seg.labels.astype(np.int64) + 1, minlength=len(seg.names) + 1)
            write_json(tmp / TRANSFER_FILES["segments"], {
                "names": list(seg.names), "label_rule": options.label_rule, "none_label": -1,
                "label_counts": {"none": int(counts[0]), **{nm: int(c) for nm, c in zip(seg.names, counts[1:])}},
                "smoothing_steps": options.smoothing_steps, "smoothing_time": options.smoothing_time})
        if options.qa:
            from .qa_report import transfer_report

            qa_dir = tmp / "qa"
            qa_dir.mkdir()
            report = transfer_report(model, V, donor, cmap, albedo, seg, summary, size=options.image_size)
            report.write_contents(qa_dir)
        seconds["qa"] = round(time.perf_counter() - t, 3)
        seconds["total"] = round(time.perf_counter() - t0, 3)
        write_json(tmp / TRANSFER_FILES["transfer"], {**summary, "seconds": seconds})
        write_options(tmp, "transfer", options, {"register_dir": register_dir / REGISTERED_VERTICES,
                                                 "donor": donor_path, "bundle": bundle})
        for key, fname in TRANSFER_FILES.items():
            if (tmp / fname).is_file():
                paths[key] = out_dir / fname
    if progress is not None:
        progress(steps, steps, "write")
    return TransferResult(out_dir=out_dir, paths=paths, n_vertices=len(V), n_donor_vertices=donor.n_vertices,
                          n_components=albedo.n_components, mode=cmap.mode, distance_mm=stats, far_fraction=far,
                          gram=gram, segment_names=() if seg is None else seg.names, warnings=tuple(warnings),
                          seconds=seconds)
