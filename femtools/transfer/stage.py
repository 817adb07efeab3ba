"""The ``transfer`` stage: registered model mesh + donor -> albedo model and segments (II-B, II-C).

Reads the registered model mesh (after step 3) through
:func:`femtools.registration.artifacts.read_register`, the model faces from the bundle (the
``bundle_dir`` argument, or the bundle the registration records) and the donor, and writes, as
one directory swapped in atomically (file names in :data:`TRANSFER_FILES`; reader
:func:`read_transfer`)::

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
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from ..atomic import write_json
from ..errors import InputError, OptionsError
from ..options import opt
from ..stage import StageResult, run_stage
from .artifacts import TRANSFER_FILES, TRANSFER_JSON, write_vertex_arrays

__all__ = ["TransferOptions", "TransferResult", "transfer_stage"]

STEPS = ("read", "correspondence", "albedo", "segments", "write")


@dataclass(frozen=True, kw_only=True)
class TransferOptions:
    """Options of the ``transfer`` stage."""

    mode: Literal["barycentric", "nearest"] = opt(
        "barycentric", "correspondence: closest donor surface point with barycentric interpolation (better) or "
        "nearest donor vertex (the paper's way)")
    max_distance_mm: float = opt(3.0, "warn when registered vertices lie farther than this from the donor surface "
                                     "(the paper's 3 mm outlier threshold)", gt=0)
    max_far_fraction: float = opt(0.05, "warn when more than this fraction of vertices is beyond max_distance_mm", min=0, max=1)
    segments: Literal["auto", "require", "skip"] = opt(
        "auto", "transfer the donor's segments when it has them (auto), fail if it has none (require), or skip")
    donor_segment_names: tuple[str, ...] = opt(
        (), "names of the donor's segment columns in column order, when they differ from the documented order "
            "(BFM 2009 segbin: nose,eyes,mouth,rest); check the in-image legend of the segment figure")
    label_rule: Literal["face", "nearest"] = opt(
        "face", "binary segment label: largest barycentric weight among the closest triangle's corners, or the "
        "nearest donor vertex's label")
    smoothing_steps: int = opt(3, "heat-diffusion steps for the smooth segment weights (0: none)", min=0, max=1000)
    smoothing_time: float = opt(2.0, "diffusion time per step in squared mean edge lengths (blur ~ "
                                    "sqrt(2 * steps * time) edges)", min=0)
    qa: bool = opt(True, "write the QA report with figures (needs off-screen OpenGL)")
    image_size: tuple[int, ...] = opt((400, 400), "width,height of one figure panel in pixels", min=16, max=8192)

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
class TransferResult(StageResult):
    """What :func:`transfer_stage` produced (``out_dir``, ``seconds``, ``warnings`` from :class:`StageResult`).

    Attributes
    ----------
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
    """

    paths: dict
    n_vertices: int
    n_donor_vertices: int
    n_components: int
    mode: str
    distance_mm: dict
    far_fraction: float
    gram: dict
    segment_names: tuple

    def summary(self) -> dict:
        return {"components": self.n_components, "mode": self.mode, "distance_mm": self.distance_mm,
                "segments": list(self.segment_names), "warnings": list(self.warnings)}


def _correspondence(V, donor, donor_path, mode: str, saved):
    """The model -> donor map: computed, or a saved one checked against the model and the donor."""
    from .correspondence import correspondence_map, load_map

    if saved is None:
        return correspondence_map(V, donor.shape_mean, donor.F, mode=mode, name=str(donor_path))
    cmap = load_map(saved)
    if cmap.n_vertices != len(V):
        raise InputError(saved, f"map has {cmap.n_vertices} model vertices, the model {len(V)}")
    if cmap.n_donor != donor.n_vertices:
        raise InputError(saved, f"map refers to {cmap.n_donor} donor vertices but {donor_path} has {donor.n_vertices}")
    return cmap.with_mode(mode)


def _segments_meta(seg, options) -> dict:
    counts = np.bincount(seg.labels.astype(np.int64) + 1, minlength=len(seg.names) + 1)
    return {"names": list(seg.names), "label_rule": options.label_rule, "none_label": -1,
            "label_counts": {"none": int(counts[0]), **{nm: int(c) for nm, c in zip(seg.names, counts[1:])}},
            "smoothing_steps": options.smoothing_steps, "smoothing_time": options.smoothing_time}


def _record(run, options, cmap, albedo, gram, donor, seg, *, bundle, donor_path) -> dict:
    """``transfer.json``'s figures; the warnings they call for are added to ``run``."""
    from ..geometry.stats import distance_stats

    surface = cmap.surface_distance
    far = float((surface > options.max_distance_mm).mean())
    if far > options.max_far_fraction:
        run.warnings.append(f"{far:.1%} of model vertices are more than {options.max_distance_mm} mm from the "
                            f"donor surface (max {surface.max():.2f} mm): check the registration")
    if options.segments == "auto" and donor.segments is None:
        run.warnings.append("donor has no segmentation: segments not transferred")
    return {"n_vertices": cmap.n_vertices, "n_donor_vertices": donor.n_vertices, "n_components": albedo.n_components,
            "mode": cmap.mode, "distance_mm": distance_stats(cmap.distance), "surface_distance_mm": distance_stats(surface),
            "vertex_distance_mm": distance_stats(cmap.vertex_distance), "max_distance_mm": options.max_distance_mm,
            "far_fraction": far, "gram": gram, "orthonormalised": False, "albedo_units": albedo.units,
            "bundle_dir": run.record(bundle), "donor": run.record(donor_path), "donor_source": donor.source,
            "warnings": run.warnings, "segments": None if seg is None else list(seg.names)}


def transfer_stage(register_dir: str | os.PathLike, donor_path: str | os.PathLike, out_dir: str | os.PathLike,
                   options: TransferOptions | None = None, *, bundle_dir: str | os.PathLike | None = None,
                   correspondence: str | os.PathLike | None = None,
                   progress: Callable[..., None] | None = None) -> TransferResult:
    """Run ``femtools transfer``: correspondence map, albedo model, segments, QA report.

    Parameters
    ----------
    register_dir : path-like
        Output of ``femtools register`` (read through :func:`~femtools.registration.read_register`).
    donor_path : path-like
        The donor the model was registered to (BFM 2009 ``.mat`` / 2017 ``.h5``).
    out_dir : path-like
        Created or replaced as a whole; a non-empty directory that is not a transfer output is
        refused.
    options : TransferOptions, optional
    bundle_dir : path-like, optional
        Model bundle (for the faces); default: the one the registration records.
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
    from ..datasets.bfm import read_donor
    from ..model import load_bundle
    from ..registration.artifacts import read_register
    from .albedo import gram_deviation, transfer_albedo
    from .correspondence import save_map
    from .segments import transfer_segments

    with run_stage("transfer", out_dir, options, TransferOptions, marker=TRANSFER_JSON, what="transfer output",
                   steps=STEPS, progress=progress) as run:
        options = run.options
        with run.step("read"):
            reg = read_register(register_dir)
            bundle = Path(bundle_dir) if bundle_dir is not None else reg.bundle_dir
            if bundle is None:
                raise InputError(reg.directory, "the registration does not record the model bundle; pass it "
                                                "explicitly (--bundle)")
            model = load_bundle(bundle, mmap=True)
            V = reg.registered_vertices(model.n_vertices)
            F = np.asarray(model.faces)
            donor = read_donor(donor_path, segment_names=options.donor_segment_names or None)
            if reg.donor_vertices is not None and reg.donor_vertices != donor.n_vertices:
                raise InputError(donor_path, f"donor has {donor.n_vertices} vertices but the registration in "
                                 f"{register_dir} was made against a donor with {reg.donor_vertices}")
            run.inputs.update(register_dir=reg.registered_path, donor=donor_path, bundle=bundle)
        with run.step("correspondence"):
            cmap = _correspondence(V, donor, donor_path, options.mode, correspondence)
        with run.step("albedo"):
            albedo = transfer_albedo(cmap, donor)
            gram = gram_deviation(albedo.basis, np.sqrt(len(V) / donor.n_vertices))
        with run.step("segments"):
            seg = None
            if options.segments == "require" or (options.segments == "auto" and donor.segments is not None):
                seg = transfer_segments(cmap, donor, V, F, label_rule=options.label_rule,
                                        smoothing_steps=options.smoothing_steps,
                                        smoothing_time=options.smoothing_time)
        summary = _record(run, options, cmap, albedo, gram, donor, seg, bundle=bundle, donor_path=donor_path)
        with run.step("write"):
            tmp = run.tmp
            save_map(tmp / TRANSFER_FILES["correspondence"], cmap)
            write_vertex_arrays(tmp, albedo=albedo, segment_labels=None if seg is None else seg.labels,
                                segment_weights=None if seg is None else seg.weights,
                                segments_meta=None if seg is None else _segments_meta(seg, options))
            if options.qa:
                from .qa_report import transfer_report

                run.write_report(transfer_report(model, V, donor, cmap, albedo, seg, summary,
                                                 size=options.image_size))
            write_json(tmp / TRANSFER_JSON, {**summary, "seconds": {**run.seconds, "total": run.elapsed()}})
        paths = {key: run.final(f) for key, f in TRANSFER_FILES.items() if (tmp / f).is_file() or key == "options"}
    return TransferResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings), paths=paths,
                          n_vertices=len(V), n_donor_vertices=donor.n_vertices, n_components=albedo.n_components,
                          mode=cmap.mode, distance_mm=summary["distance_mm"], far_fraction=summary["far_fraction"],
                          gram=gram, segment_names=() if seg is None else seg.names)
