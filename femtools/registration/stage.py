"""The ``register`` stage: bilinear model bundle + albedo donor -> registered meshes + QA (II-B).

Runs the paper's three steps -- landmark fit, dense parametric fit, non-rigid Laplacian
deformation -- and writes one directory artifact, atomically (nothing half-written on failure; file names and
the reader :func:`~femtools.registration.artifacts.read_register` in ``artifacts.py``)::

    out_dir/step{1,2,3}_vertices.npy     (n, 3) float64, registered model vertices, donor frame
    out_dir/step{1,2,3}.obj              the same on the model's topology (template polygons, uv)
    out_dir/step{1,2,3}_distance_mm.npy  (n,) float64, each vertex's distance to the donor surface
    out_dir/registration.json            per step: iterations, convergence, energies, statistics,
                                         timings (with a known truth: correspondence error);
                                         rigid pose, alpha, beta; inputs
    out_dir/options.json                 resolved options, femtools version, input checksums
    out_dir/qa/index.html                overlays, shared-scale heat maps, tables (Fig. 2)
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import InputError
from ..options import opt
from ..stage import StageResult, run_stage
from .artifacts import REGISTRATION_JSON, STEP_NAMES, step_files
from .dense import DenseFitOptions
from .landmarks import LandmarkFitOptions
from .laplacian import LaplacianOptions
from .results import StepResult

__all__ = ["RegisterOptions", "RegisterResult", "register_stage", "default_landmark_paths"]

_SCHEMA = {"schema": "femtools.registration", "version": 1}
STEPS = ("read", "landmarks", "dense", "laplacian", "write")


@dataclass(frozen=True, kw_only=True)
class RegisterOptions:
    """Options of the ``register`` stage: one nested options dataclass per paper step.

    On the command line and in ``--set`` the step options are flattened with the field name as
    prefix (``landmark_scale``, ``dense_max_distance_mm``, ``laplacian_stiffness``).
    """

    landmark: LandmarkFitOptions = opt(LandmarkFitOptions(), "step 1: landmark fit (eq. 4)")
    dense: DenseFitOptions = opt(DenseFitOptions(), "step 2: dense parametric fit with outlier rejection")
    laplacian: LaplacianOptions = opt(LaplacianOptions(), "step 3: Laplacian surface editing")
    render: bool = opt(True, "render the overlay and heat-map figures of the QA report (needs an off-screen "
                             "pyvista backend)")


@dataclass(frozen=True)
class RegisterResult(StageResult):
    """What :func:`register_stage` wrote (``out_dir``, ``seconds``, ``warnings`` from :class:`StageResult`).

    Attributes
    ----------
    report_html : Path
    steps : dict of step name -> StepResult
        ``landmarks``, ``dense``, ``laplacian`` (vertices in the frame the steps ran in: the
        donor's, rescaled to mm when ``donor_unit_scale != 1``).
    distance_stats : dict of step name -> dict
        mean / median / p95 / max / rms (mm) of the distance to the donor surface, all vertices.
    counterpart_stats : dict of step name -> dict
        The same over the vertices with a counterpart on the donor (those the heat maps colour),
        with ``no_counterpart`` (how many have none) and ``within_mm``
        (:func:`~femtools.registration.figures.counterpart_stats`): what :meth:`summary` prints.
    donor_unit_scale : float
        Donor units per millimetre (1.0 unless the landmark fit estimated a scale).
    correspondence : dict of step name -> CorrespondenceQuality, or None
        Error against ``truth_vertices`` when they were given (known-truth testing only).

    The files are read back with :func:`~femtools.registration.artifacts.read_register`.
    """

    report_html: Path
    steps: dict
    distance_stats: dict
    donor_unit_scale: float
    correspondence: dict | None = None
    counterpart_stats: dict | None = None

    @property
    def step1(self) -> StepResult:
        return self.steps["landmarks"]

    @property
    def step2(self) -> StepResult:
        return self.steps["dense"]

    @property
    def step3(self) -> StepResult:
        return self.steps["laplacian"]

    def summary(self) -> dict:
        # Over the vertices with a counterpart, as the heat maps: a donor covering less than the
        # model leaves the rest far away by design, and a mean over all of them hides the fit.
        stats = self.counterpart_stats or self.distance_stats
        out = {"distances": "mm to the donor surface, over the model vertices with a counterpart on it"}
        for step, s in stats.items():
            out[step] = {**{k: s[k] for k in ("mean", "median", "p95", "max")},
                         "vertices": s.get("n"), "no counterpart": s.get("no_counterpart", 0)}
        if self.warnings:
            out["warnings"] = list(self.warnings)
        return out


def default_landmark_paths(donor_path: str | os.PathLike, landmarks_model=None, landmarks_donor=None) -> tuple[Path, Path]:
    """The landmark files to use: as given, else those of the synth output the donor belongs to.

    The default serves the synthetic donor (``femtools synth`` writes the landmark files of its
    template and donor, read through :func:`femtools.synth.artifacts.find_synth_output`); for
    any other donor both files must be given.

    Raises
    ------
    InputError
        Naming the donor when a file is not given and there is no default.
    """
    from ..synth.artifacts import find_synth_output

    donor_path = Path(donor_path)
    if landmarks_model is not None and landmarks_donor is not None:
        return Path(landmarks_model), Path(landmarks_donor)
    synth = find_synth_output(donor_path)
    out = []
    for given, kind in ((landmarks_model, "model"), (landmarks_donor, "donor")):
        if given is not None:
            out.append(Path(given))
        elif synth is None:
            raise InputError(donor_path, f"no {kind} landmark file given and the donor is not a `femtools synth` "
                                         f"output's; pass --landmarks-{kind} FILE (schema in docs/landmarks.md)")
        else:
            out.append(getattr(synth, f"landmarks_{kind}"))
    return out[0], out[1]


def _pair_landmarks(lm_model, lm_donor, path_model: Path, path_donor: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """Model and donor vertex indices of corresponding landmarks, paired by name if possible."""
    if set(lm_model.names) == set(lm_donor.names):
        order = np.array([lm_donor.index(n) for n in lm_model.names], dtype=np.int64)
        return lm_model.vertices, lm_donor.vertices[order], "by name"
    if len(lm_model) != len(lm_donor):
        raise InputError(path_donor, f"{len(lm_donor)} landmarks, but the model's file {path_model} has "
                                     f"{len(lm_model)}, and their names differ: the files must list the same landmarks")
    return lm_model.vertices, lm_donor.vertices, "by order (names differ)"


def _check_units(V_model: np.ndarray, V_donor: np.ndarray, donor_path: Path, options) -> float:
    """Detect a donor in other units by its size against the model's (both should be mm)."""
    def diag(V):
        return float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))

    ratio = diag(V_donor) / max(diag(V_model), 1e-300)
    limit = options.landmark.max_unit_ratio
    if not options.landmark.scale and not (1 / limit <= ratio <= limit):
        guess = {1e-3: " (metres?)", 1e-2: " (centimetres?)", 1e3: " (micrometres?)"}
        hint = next((g for k, g in guess.items() if 0.3 * k <= ratio <= 3 * k), "")
        raise InputError(donor_path, f"donor extent {diag(V_donor):.4g} against the model's {diag(V_model):.4g} mm "
                                     f"(ratio {ratio:.3g}): the donor seems to be in other units{hint}; convert it "
                                     "to mm or pass --landmark-scale to estimate the scale")
    return ratio


def _in_mm_frame(step: StepResult, unit: float) -> StepResult:
    """Step 1 re-expressed in the donor frame rescaled to mm (``unit`` donor units per mm)."""
    if unit == 1.0:
        return step
    return dataclasses.replace(step, V=step.V / unit, t=None if step.t is None else step.t / unit,
                               s=None if step.s is None else step.s / unit,
                               per_vertex_distance_mm=None if step.per_vertex_distance_mm is None
                               else step.per_vertex_distance_mm / unit)


@dataclass(frozen=True, eq=False)
class _Inputs:
    model: object
    donor: object
    donor_path: Path
    landmarks_model: Path
    landmarks_donor: Path
    idx_model: np.ndarray
    idx_donor: np.ndarray
    pairing: str
    unit_ratio: float
    truth: np.ndarray | None
    warnings: tuple = ()


def _read_inputs(bundle_dir, donor_path, landmarks_model, landmarks_donor, options, truth_vertices) -> _Inputs:
    """The bundle, the donor and the paired landmarks, checked (units, counts, the optional truth)."""
    from ..datasets.bfm import read_donor
    from ..geometry.orientation import orientation_warnings
    from ..landmarks import read_landmarks
    from ..model import load_bundle
    from .quality import check_truth

    donor_path = Path(donor_path)
    if not donor_path.is_file():
        raise InputError(donor_path, "donor is not a file" if donor_path.exists() else "donor file not found")
    path_lm_model, path_lm_donor = default_landmark_paths(donor_path, landmarks_model, landmarks_donor)
    model = load_bundle(bundle_dir)
    with orientation_warnings() as donor_warnings:  # a donor wound inward, reversed: the user is told
        donor = read_donor(donor_path)
    lm_model = read_landmarks(path_lm_model, n_vertices=model.n_vertices)
    lm_donor = read_landmarks(path_lm_donor, n_vertices=donor.shape_mean.shape[0])
    idx_model, idx_donor, pairing = _pair_landmarks(lm_model, lm_donor, path_lm_model, path_lm_donor)
    unit_ratio = _check_units(model.synthesize(model.mu_alpha, model.mu_beta), donor.shape_mean, donor_path, options)
    truth = None if truth_vertices is None else check_truth(truth_vertices, model.n_vertices)
    return _Inputs(model, donor, donor_path, path_lm_model, path_lm_donor, idx_model, idx_donor, pairing, unit_ratio,
                   truth, tuple(donor_warnings))


def _write_steps(tmp: Path, model, steps: dict, distances: dict, unit: float) -> None:
    """Each step's vertices (donor units), distances and OBJ on the model's polygons."""
    from ..atomic import save_npy
    from ..mesh import write_obj

    faces = model.template_faces if model.template_faces is not None else model.faces
    has_uv = model.template_faces is not None and model.uv is not None and model.faces_uv is not None
    for k, name in enumerate(STEP_NAMES, start=1):
        files = step_files(k)
        V_out = steps[name].V * unit
        save_npy(tmp / files["vertices"], V_out)
        save_npy(tmp / files["distance"], distances[name])
        write_obj(tmp / files["obj"], V_out, faces, uv=model.uv if has_uv else None,
                  faces_uv=model.faces_uv if has_uv else None)


def _record(run, inp: _Inputs, steps: dict, stats: dict, quality, *, unit: float, bundle_dir, steps_total: float,
            counterpart: dict) -> dict:
    """``registration.json``: per step its summary, distances (and correspondence), pose, inputs."""
    step1, step2 = steps["landmarks"], steps["dense"]
    pose = step2 if step2.R is not None else step1
    return {
        **_SCHEMA,
        "model": {"bundle": run.record(bundle_dir), "n_vertices": inp.model.n_vertices,
                  "n_faces": int(len(inp.model.faces))},
        "donor": {"path": run.record(inp.donor_path), "n_vertices": int(len(inp.donor.shape_mean)),
                  "n_faces": int(len(inp.donor.F)), "unit_scale": unit, "extent_ratio_to_model": inp.unit_ratio},
        "landmarks": {"model": run.record(inp.landmarks_model), "donor": run.record(inp.landmarks_donor),
                      "n": int(len(inp.idx_model)), "pairing": inp.pairing},
        "frame": "donor (vertices in donor units; distances in mm)",
        "steps": {name: {**steps[name].summary(), "distance_to_donor_mm": stats[name],
                         "distance_to_donor_with_counterpart_mm": counterpart[name],
                         **({} if quality is None else {"correspondence_mm": quality[name].summary()})}
                  for name in STEP_NAMES},
        "rigid": {"R": pose.R, "t": None if pose.t is None else pose.t * unit,
                  "s": (pose.s if pose.s is not None else 1.0) * unit},
        "alpha": pose.alpha, "beta": pose.beta,
        "seconds": {**run.seconds, "steps_total": steps_total},
        "warnings": list(run.warnings),
    }


def register_stage(
    bundle_dir: str | os.PathLike,
    donor_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    options=None,
    *,
    landmarks_model: str | os.PathLike | None = None,
    landmarks_donor: str | os.PathLike | None = None,
    truth_vertices: np.ndarray | None = None,
    progress: Callable[..., None] | None = None,
) -> RegisterResult:
    """Run ``register``: fit the bilinear model to the donor in three steps, write results + QA.

    Parameters
    ----------
    bundle_dir : path-like
        Bilinear model bundle (``femtools build-model``).
    donor_path : path-like
        Donor: BFM 2009 ``.mat`` (or the synthetic one) or BFM 2017 ``.h5``;
        its mean shape is the registration target.
    out_dir : path-like
        Directory to create or replace (a non-empty directory without ``registration.json`` is
        refused).
    options : RegisterOptions or None
    landmarks_model, landmarks_donor : path-like or None
        Landmark files (``docs/landmarks.md``) of the model and the donor; default: those of the
        synth output the donor is part of (:func:`default_landmark_paths`).
    truth_vertices : (n, 3) float64, mm, or None
        **Known-truth testing only** (femtools cannot know the truth on real data): the true
        position of every model vertex on the donor, in the donor's frame as read (mm), NaN rows
        for vertices without a counterpart. Adds the correspondence error per step
        (:mod:`~femtools.registration.quality`) to ``registration.json`` and the QA report.
    progress : callable(done, total, label) or None

    Returns
    -------
    RegisterResult

    Raises
    ------
    InputError
        Naming the file: missing or bad bundle, donor or landmark files, landmark indices out
        of range, a donor in other units (without ``landmark_scale``), no overlap after rejection.
    """
    from ..atomic import write_json
    from ..geometry.stats import distance_stats
    from ..geometry.surface import SurfaceQuery
    from .dense import fit_dense
    from .figures import counterpart_stats, registration_report
    from .landmarks import fit_landmarks
    from .laplacian import deform_nonrigid
    from .quality import step_qualities

    with run_stage("register", out_dir, options, RegisterOptions, marker=REGISTRATION_JSON,
                   what="registration output", steps=STEPS, progress=progress) as run:
        options = run.options
        with run.step("read"):
            inp = _read_inputs(bundle_dir, donor_path, landmarks_model, landmarks_donor, options, truth_vertices)
            model, donor, idx_model, idx_donor = inp.model, inp.donor, inp.idx_model, inp.idx_donor
            donor_path = inp.donor_path
            run.inputs.update(bundle=bundle_dir, donor=donor_path, landmarks_model=inp.landmarks_model,
                              landmarks_donor=inp.landmarks_donor)
            run.warnings.extend(inp.warnings)
        with run.step("landmarks"):
            query = SurfaceQuery(donor.shape_mean, donor.F, name=str(donor_path))
            step1 = fit_landmarks(model, idx_model, donor.shape_mean[idx_donor], options.landmark, query=query,
                                  model_name=str(inp.landmarks_model), donor_name=str(inp.landmarks_donor))
            # With scale estimation the donor is brought to mm (its size relative to the model) for the
            # dense steps, whose thresholds are in mm; results are written back in donor units.
            unit = float(step1.s) if options.landmark.scale and step1.s else 1.0
            if unit != 1.0:
                query = SurfaceQuery(donor.shape_mean / unit, donor.F, name=str(donor_path))
                step1 = _in_mm_frame(step1, unit)
        landmarks = (idx_model, donor.shape_mean[idx_donor] / unit)  # kept as soft constraints in steps 2-3
        with run.step("dense"):
            step2 = fit_dense(model, query, step1, options.dense, landmarks=landmarks)
        with run.step("laplacian"):
            step3 = deform_nonrigid(step2.V, model.faces, query, options.laplacian, landmarks=landmarks)
        steps = {"landmarks": step1, "dense": step2, "laplacian": step3}
        distances = {k: np.asarray(query.closest_points(r.V).distance) for k, r in steps.items()}
        stats = {k: distance_stats(d) for k, d in distances.items()}
        counterpart = {k: counterpart_stats(d, options.laplacian.max_distance_mm) for k, d in distances.items()}
        quality = None if inp.truth is None else step_qualities(steps, inp.truth, model.faces, landmarks=idx_model,
                                                                unit=unit)
        with run.step("write"):
            _write_steps(run.tmp, model, steps, distances, unit)
            steps_total = run.seconds["landmarks"] + run.seconds["dense"] + run.seconds["laplacian"]
            doc = _record(run, inp, steps, stats, quality, unit=unit, bundle_dir=bundle_dir, steps_total=steps_total,
                          counterpart=counterpart)
            write_json(run.tmp / REGISTRATION_JSON, doc)
            info = {"model bundle": str(bundle_dir), "model vertices": model.n_vertices, "donor": str(donor_path),
                    "donor vertices": int(len(donor.shape_mean)), "landmarks": f"{len(idx_model)} ({inp.pairing})",
                    "donor units per mm": unit, "registration seconds (3 steps)": steps_total,
                    **({"warnings": "; ".join(run.warnings)} if run.warnings else {})}
            rep = registration_report(steps, distances, model.faces, query.V, query.F, info=info,
                                      render=options.render, within_mm=options.laplacian.max_distance_mm,
                                      correspondence=quality)
            rep.add_json("registration", doc)
            report_html = run.write_report(rep)
        run.seconds["steps_total"] = steps_total
    return RegisterResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings),
                          report_html=report_html, steps=steps, distance_stats=stats, donor_unit_scale=unit,
                          correspondence=quality, counterpart_stats=counterpart)
