"""``femtools fit BUILD FRAME OUT``: the one-frame fit as a stage (atomic output, report).

The output's files and its reader are :mod:`.artifacts` (:data:`~.artifacts.FIT_FILES`,
:func:`~.artifacts.read_fit`): ``fit.json`` (status, parameters, camera, energies per stage and
level, timings), ``parameters.npz``, the fitted mesh (textured OBJ, or a coloured PLY), the shaded
render and the report in ``qa/``.

A diverged fit is written all the same (for inspection) with ``"status": "diverged"`` in
``fit.json`` and the result; the CLI then exits with status 4. An unreliable one (a term asked
for dropped out, or the data disagree: :mod:`.checks`) likewise with ``"status": "unreliable"``
and its warnings, and exit status 5.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import InputError
from ..geometry.rotations import matrix_rotvec
from ..stage import StageResult, run_stage
from .artifacts import FIT_FILES, FIT_JSON, PARAMETER_KEYS
from .fit import FitOptions, FitResult, fit_frame

__all__ = ["FitStageResult", "fit_stage", "fit_record", "fit_job", "EXIT_DIVERGED", "EXIT_UNRELIABLE"]

STEPS = ("load", "read", "fit", "mesh", "report")
#: Exit status of ``femtools fit`` for a diverged fit (the record is written, marked diverged).
EXIT_DIVERGED = 4
#: Exit status of ``femtools fit`` for an unreliable fit (written, marked unreliable, with its warnings).
EXIT_UNRELIABLE = 5


@dataclass(frozen=True)
class FitStageResult(StageResult):
    """Result of :func:`fit_stage`: the fit and where its files are."""

    fit: FitResult
    paths: dict

    def summary(self) -> dict:
        s = self.fit.summary()
        s["timings_s"] = {lv.level: round(sum(lv.timings.values()), 4) for lv in self.fit.levels}
        if self.warnings:
            s["warnings"] = list(self.warnings)
        return s


def _vec(a) -> list | None:
    return None if a is None else np.asarray(a, dtype=np.float64).tolist()


def fit_record(r: FitResult, frame, build_dir: str) -> dict:
    """``fit.json`` of a fit, strict JSON (a figure without its term, as ``depth_rms_mm`` of a fit
    without depth, is null, not NaN)."""
    from ..atomic import json_ready
    from .fit_report import energy_record

    return json_ready({
        "status": r.status, "reason": r.reason, "active_terms": list(r.active_terms),
        "frame": {"source": frame.source, "index": frame.index, "landmark_scheme": frame.landmark_scheme,
                  "has_depth": bool(np.isfinite(frame.depth).any())},
        "build_dir": build_dir,
        "camera": r.camera.to_json(),
        "parameters": {"R": _vec(r.R), "rotvec": _vec(matrix_rotvec(r.R)), "t_mm": _vec(r.t),
                       "alpha": _vec(r.alpha), "beta": _vec(r.beta), "sh": _vec(r.sh),
                       "albedo_coeffs": _vec(r.albedo_coeffs)},
        "landmark_rms_px": r.landmark_rms_px, "depth_rms_mm": r.depth_rms_mm,
        "checks": dict(r.checks), "warnings": list(r.warnings),
        "seconds": r.seconds,
        "levels": [lv.summary() for lv in r.levels],
        "energies": energy_record(r),
    })


def _open_inputs(build, frame, frame_index, landmarks):
    from ..rgbd.frame import Frame
    from ..rgbd.open import open_frame
    from .build import FitBuild, load_fit_build

    b = build if isinstance(build, FitBuild) else load_fit_build(build)
    # the fit checks the landmarks of its own frame (check_frame: >= 6 valid, on the image); open_frame
    # accepts any fraction missing, as the readers' 25 % limit would refuse a whole sequence for one
    # poor frame elsewhere in it
    f = frame if isinstance(frame, Frame) else open_frame(frame, index=frame_index, landmarks=landmarks)
    if isinstance(frame, Frame) and landmarks is not None:
        from ..rgbd.landmarks2d import read_landmarks2d

        track = read_landmarks2d(landmarks, max_missing=1.0)
        L = track.for_frame(f.index)
        if L is None:
            raise InputError(landmarks, f"has no landmarks for frame {f.index}")
        f = f.with_landmarks(L, track.scheme)
    return b, f


def fit_stage(build, frame, out_dir: str | os.PathLike, options: FitOptions | None = None, *,
              frame_index: int | None = None, landmarks: str | os.PathLike | None = None,
              progress: Callable[..., None] | None = None) -> FitStageResult:
    """Run ``femtools fit``: fit one frame and write the outputs (module docstring).

    Parameters
    ----------
    build : path-like or FitBuild
        A ``femtools build`` folder (model, transfer, uv, semantics, pyramid), or one already
        opened (:func:`~femtools.fitting.build.load_fit_build`; a batch shares one).
    frame : path-like or Frame
        Any source :func:`femtools.rgbd.open.open_frame` reads (generic folder, Biwi sequence,
        ``.poses`` file), or a Frame.
    out_dir : path-like
        Created or replaced as a whole; a non-empty folder that is not a fit output is refused.
    options : FitOptions, optional
    frame_index : int, optional
        Frame number within the source (default: its first frame).
    landmarks : path-like, optional
        A landmark file (``.pts``, ``.csv``, ``.json``) replacing the frame's own.
    progress : callable(done, total, label), optional

    Raises
    ------
    InputError
        A build without pyramid or semantics (naming what to run), a frame without landmarks (with
        the detector's install hint), too few valid landmarks, a face outside the image. Nothing
        is written then.
    """
    with run_stage("fit", out_dir, options, FitOptions, marker=FIT_JSON, what="fit output", steps=STEPS,
                   progress=progress) as run:
        o = run.options
        with run.step("load"):
            from .build import FitBuild, load_fit_build

            b = build if isinstance(build, FitBuild) else load_fit_build(build)
        with run.step("read"):
            b, f = _open_inputs(b, frame, frame_index, landmarks)
            run.inputs.update(build=b.directory)
            if isinstance(frame, (str, os.PathLike)):
                run.inputs.update(frame=frame)
        with run.step("fit"):
            r = fit_frame(b, f, o)
        if r.diverged:
            run.warnings.append(f"the fit diverged: {r.reason}")
        run.warnings.extend(r.warnings)
        with run.step("mesh"):
            paths = _write_mesh(run.tmp, b, r, f)
        with run.step("report"):
            from .fit_report import fit_report

            run.write_report(fit_report(b, f, r))
        from ..atomic import write_bytes, write_json

        buf = io.BytesIO()
        arrays = {k: getattr(r, k) for k in PARAMETER_KEYS}
        np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items() if v is not None})
        write_bytes(run.tmp / FIT_FILES["parameters"], buf.getvalue())
        rec = fit_record(r, f, run.record(b.directory))
        rec["warnings"] = list(run.warnings)
        rec["seconds_stage"] = dict(run.seconds)
        write_json(run.tmp / FIT_JSON, rec)
    out = {k: run.final(v) for k, v in paths.items()}
    out.update(record=run.final(FIT_JSON), parameters=run.final(FIT_FILES["parameters"]),
               report=run.final(FIT_FILES["report"]))
    return FitStageResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings), fit=r, paths=out)


def _write_mesh(tmp: Path, b, r: FitResult, frame) -> dict:
    """The full-resolution fitted mesh (textured OBJ, or a coloured PLY) and the shaded render."""
    from ..geometry.raycast import Renderer
    from ..mesh.export import write_colored_ply, write_textured_obj
    from ..uv.bake import write_png

    full = b.full
    V = r.vertices(full.model)
    paths = {}
    albedo = r.albedo(full.albedo) if full.albedo is not None else None
    if b.texture_dir is not None and full.uv is not None and r.albedo_coeffs is not None:
        from ..transfer.sample import albedo_textures
        from ..uv.artifacts import read_uv

        tex = albedo_textures(read_uv(b.texture_dir), r.albedo_coeffs[None])[0]
        files = write_textured_obj(tmp / FIT_FILES["mesh"], V, full.faces, full.uv, full.faces, tex)
        paths.update(mesh=Path(files["obj"]).name, mtl=Path(files["mtl"]).name, texture=Path(files["png"]).name)
    elif albedo is not None:
        write_colored_ply(tmp / FIT_FILES["mesh_ply"], V, full.faces, np.clip(albedo, 0, 1))
        paths["mesh"] = FIT_FILES["mesh_ply"]
    else:
        from ..mesh import write_obj

        write_obj(tmp / FIT_FILES["mesh"], V, full.faces)
        paths["mesh"] = FIT_FILES["mesh"]
    if albedo is not None and r.sh is not None:
        out = Renderer(frame.color_camera, full.faces).render(V, albedo=np.clip(albedo, 0, 1), coeffs=r.sh)
        write_png(tmp / FIT_FILES["shaded"], np.clip(out.color, 0, 1))
        paths["shaded"] = FIT_FILES["shaded"]
    return {k: Path(v) for k, v in paths.items()}


def fit_job(build, job: dict, out_dir: Path) -> dict:
    """A batch job of kind ``fit`` (:mod:`femtools.batch`): ``job["frame"]`` (path), optional
    ``"index"``, ``"landmarks"`` and ``"options"`` (flat option names -> values, as ``--set``).

    Returns the result's summary (with ``"status"``)."""
    from ..options import build_options

    if "frame" not in job:
        raise InputError(job.get("id", "job"), "a fit job needs 'frame'")
    o = build_options(FitOptions, dict(job.get("options") or {}))
    r = fit_stage(build, job["frame"], out_dir, o, frame_index=job.get("index"), landmarks=job.get("landmarks"))
    return r.summary()
