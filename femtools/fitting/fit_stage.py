"""``femtools fit BUILD FRAME OUT``: the one-frame fit as a stage (atomic output, report).

The output's files and its reader are :mod:`.artifacts` (:data:`~.artifacts.FIT_FILES`,
:func:`~.artifacts.read_fit`): ``fit.json`` (status, parameters, camera, energies per stage and
level, timings), ``parameters.npz``, the fitted mesh (textured OBJ, or a coloured PLY), the shaded
render and the report in ``qa/``. The render and the report's images are drawn at the image of the
fit's finest level: the frame itself unless it is larger than the schedule's widths (a 12 MP photo
is drawn at 1000x750, in its camera scaled by the pyramid); ``fit.json``'s camera and figures stay
the original image's.

A frame without landmarks, when none are given, gets them from dlib's detector
(``options.detect``, :func:`femtools.rgbd.detect.detect_face`; the ``detect`` extra): they are
written to ``landmarks.csv`` (with the detector's name and versions in its comment lines), and
``fit.json`` records ``"landmarks": {"detected": true, ...}``. Without the extra, or with
``detect.enabled`` off, such a frame is refused as before.

A diverged fit is written all the same (for inspection) with ``"status": "diverged"`` in
``fit.json`` and the result; the CLI then exits with status 4. An unreliable one (a term asked
for dropped out, or the data disagree: :mod:`.checks`) likewise with ``"status": "unreliable"``
and its warnings, and exit status 5.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field, replace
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
#: the landmarks detected on the way (module docstring), written beside the fit
LANDMARKS_FILE = "landmarks.csv"
#: Exit status of ``femtools fit`` for a diverged fit (the record is written, marked diverged).
EXIT_DIVERGED = 4
#: Exit status of ``femtools fit`` for an unreliable fit (written, marked unreliable, with its warnings).
EXIT_UNRELIABLE = 5


@dataclass(frozen=True)
class FitStageResult(StageResult):
    """Result of :func:`fit_stage`: the fit and where its files are."""

    fit: FitResult
    paths: dict
    #: what the input was (``depth``: "none: ..." for a colour-only source; ``camera``: how it was obtained)
    input_notes: dict = field(default_factory=dict)
    landmarks: dict | None = None

    def summary(self) -> dict:
        s = self.fit.summary()
        s.update(self.input_notes)
        if self.landmarks is not None:
            s["landmarks"] = _landmarks_line(self.landmarks)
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
        **({"focal": r.focal.summary()} if r.focal is not None else {}),
        "parameters": {"R": _vec(r.R), "rotvec": _vec(matrix_rotvec(r.R)), "t_mm": _vec(r.t),
                       "alpha": _vec(r.alpha), "beta": _vec(r.beta), "sh": _vec(r.sh),
                       "albedo_coeffs": _vec(r.albedo_coeffs)},
        "landmark_rms_px": r.landmark_rms_px, "depth_rms_mm": r.depth_rms_mm,
        "checks": dict(r.checks), "warnings": list(r.warnings),
        "seconds": r.seconds,
        "levels": [lv.summary() for lv in r.levels],
        "energies": energy_record(r),
    })


def _landmarks_line(rec: dict) -> str:
    """The summary's line on the landmarks: where they came from."""
    if not rec.get("detected"):
        return "given"
    return (f"detected by dlib {rec['dlib']} ({rec['predictor']}) in {rec['seconds']:.2f} s, face box "
            f"{rec['box'][2] - rec['box'][0]:.0f} px: {rec['file']}")


def _detect(f, o: FitOptions, given) -> tuple:
    """``(frame, record)``: the frame with detected landmarks when it has none, none were given,
    detection is on and the extra installed (:func:`femtools.rgbd.detect.detect_missing`); else
    ``(f, None)``, and a frame without landmarks is refused by the fit as before."""
    from ..rgbd.detect import detect_missing

    d = detect_missing([f], o.detect, given=given)
    if d is None:
        return f, None
    found = d.found[f.index]
    return d.frames[0], {**d.record(LANDMARKS_FILE), "box": [round(float(v), 2) for v in found.box],
                         "score": round(found.score, 4), "image_size": [int(f.rgb.shape[1]), int(f.rgb.shape[0])]}


def _write_landmarks(tmp: Path, f, rec: dict) -> None:
    from ..rgbd.detect import write_detected_landmarks

    write_detected_landmarks(tmp / LANDMARKS_FILE, [f], rec)


def _open_inputs(build, frame, frame_index, landmarks, camera=None):
    from ..rgbd.frame import Frame
    from ..rgbd.open import open_frame
    from .build import FitBuild, load_fit_build

    b = build if isinstance(build, FitBuild) else load_fit_build(build)
    # the fit checks the landmarks of its own frame (check_frame: >= 6 valid, on the image); open_frame
    # accepts any fraction missing, as the readers' 25 % limit would refuse a whole sequence for one
    # poor frame elsewhere in it
    f = frame if isinstance(frame, Frame) else open_frame(frame, index=frame_index, landmarks=landmarks, camera=camera)
    if isinstance(frame, Frame) and camera is not None:
        from ..rgbd.camera_options import CameraOverride

        f = CameraOverride.of(camera).apply(f)
    if isinstance(frame, Frame) and landmarks is not None:
        from ..rgbd.landmarks2d import read_landmarks2d

        track = read_landmarks2d(landmarks, max_missing=1.0)
        L = track.for_frame(f.index)
        if L is None:
            raise InputError(landmarks, f"has no landmarks for frame {f.index}")
        f = f.with_landmarks(L, track.scheme, track.contour)
    return b, f


def fit_stage(build, frame, out_dir: str | os.PathLike, options: FitOptions | None = None, *,
              frame_index: int | None = None, landmarks: str | os.PathLike | None = None,
              camera=None, progress: Callable[..., None] | None = None) -> FitStageResult:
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
        A landmark file (``.pts``, ``.csv``, ``.json``) replacing the frame's own; without one, a
        frame that has none gets them from the detector (module docstring).
    camera : Camera or CameraOverride, optional
        The colour camera replacing the source's (:mod:`femtools.rgbd.camera_options`).
    progress : callable(done, total, label), optional

    Raises
    ------
    InputError
        A build without pyramid or semantics (naming what to run), a frame without landmarks (with
        the detector's install hint), too few valid landmarks, a face outside the image; no face
        found, or one too small (naming the image). Nothing is written then.
    """
    with run_stage("fit", out_dir, options, FitOptions, marker=FIT_JSON, what="fit output", steps=STEPS,
                   progress=progress) as run:
        o = run.options
        with run.step("load"):
            from .build import FitBuild, load_fit_build

            b = build if isinstance(build, FitBuild) else load_fit_build(build)
        with run.step("read"):
            b, f = _open_inputs(b, frame, frame_index, landmarks, camera)
            run.inputs.update(build=b.directory)
            _check_texture(b, o)
            if isinstance(frame, (str, os.PathLike)):
                run.inputs.update(frame=frame)
            f, detected = _detect(f, o, landmarks)
        notes = _input_notes(f, camera)
        if detected is not None:
            run.seconds["detect"] = detected["seconds"]
            _write_landmarks(run.tmp, f, detected)
        with run.step("fit"):
            # a photo or video has no depth to ask for: its depth term is not one that "dropped out"
            r = fit_frame(b, f, replace(o, use_depth=False) if getattr(f, "color_only", False) else o)
        if r.diverged:
            run.warnings.append(f"the fit diverged: {r.reason}")
        run.warnings.extend(r.warnings)
        if r.focal is not None and r.focal.used:  # the mesh's render and the report in the estimated camera
            same = f.depth_camera == f.color_camera  # a colour-only frame's all-NaN depth is in its colour camera
            f = replace(f, color_camera=r.camera, depth_camera=r.camera if same else f.depth_camera)
        view = _finest_image(f, r)
        with run.step("mesh"):
            paths = _write_mesh(run.tmp, b, r, view, o)
            paths.update(_write_glb(run.tmp, b, r, run.tmp / paths["texture"] if "texture" in paths else None))
        with run.step("report"):
            from .fit_report import fit_report

            run.write_report(fit_report(b, view, r, texture=run.tmp / paths["texture"] if "texture" in paths else None))
        _write_record(run, b, r, f, notes, detected)
    out = {k: run.final(v) for k, v in paths.items()}
    out.update(record=run.final(FIT_JSON), parameters=run.final(FIT_FILES["parameters"]),
               report=run.final(FIT_FILES["report"]))
    if detected is not None:
        out["landmarks"] = run.final(LANDMARKS_FILE)
    return FitStageResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings), fit=r, paths=out,
                          input_notes=notes, landmarks=detected)


def _write_record(run, b, r: FitResult, f, notes: dict, detected: dict | None) -> None:
    """``parameters.npz`` and ``fit.json`` into the stage's temporary output."""
    from ..atomic import write_bytes, write_json

    buf = io.BytesIO()
    arrays = {k: getattr(r, k) for k in PARAMETER_KEYS}
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items() if v is not None})
    write_bytes(run.tmp / FIT_FILES["parameters"], buf.getvalue())
    rec = fit_record(r, f, run.record(b.directory))
    rec.update(_texture_record(run))
    rec["warnings"] = list(run.warnings)
    rec["frame"].update({k: v for k, v in notes.items() if k == "camera"})
    rec["seconds_stage"] = dict(run.seconds)
    rec["landmarks"] = detected if detected is not None else {"detected": False}
    write_json(run.tmp / FIT_JSON, rec)


def _check_texture(b, o: FitOptions) -> None:
    """Refuse, before any work, a fit asked for a texture on a build without a uv stage (naming what to run)."""
    if o.texture.enabled and o.appearance_levels:
        from .texture import level_atlas_check

        level_atlas_check(b, b.full)


def _texture_record(run) -> dict:
    """``{"texture": texture.json}`` when the mesh step wrote the texture (its warning joins the fit's)."""
    import json

    from .texture import TEXTURE_FILES

    p = run.tmp / TEXTURE_FILES["record"]
    if not p.is_file():
        return {}
    tex = json.loads(p.read_text())
    run.warnings.extend(w for w in tex.get("warnings", ()) if w not in run.warnings)
    return {"texture": tex}


def _finest_image(f, r: FitResult):
    """The frame at the image scale of the fit's finest level: what ``shaded.png`` and the report
    draw. A photo larger than the schedule's widths (a 12 MP one is fitted at 571 px) would
    otherwise be ray-cast and plotted at full resolution, costing many times the fit; a frame the
    finest level saw whole (640x480 by default) is drawn as it is."""
    from .frame_pyramid import downsample_frame

    k = int(round(f.color_camera.width / max(r.levels[-1].image_size[0], 1)))
    return f if k <= 1 else downsample_frame(f, 1.0 / k)


def _input_notes(frame, camera) -> dict:
    """``depth`` (a colour-only source) and ``camera`` (how it was obtained), for the summary and fit.json."""
    out = {}
    if getattr(frame, "color_only", False):
        out["depth"] = "none (a colour-only source): fitted on landmarks, contours, priors and colour"
    how = getattr(frame, "camera_source", "")
    if camera is not None and not how:
        from ..rgbd.camera_options import CameraOverride

        how = CameraOverride.of(camera).describe()
    if how:
        out["camera"] = how
    return out


def _write_mesh(tmp: Path, b, r: FitResult, frame, options: FitOptions | None = None) -> dict:
    """The full-resolution fitted mesh and the shaded render. With the build's uv stage: a textured
    OBJ whose material is the face's own texture (``texture.png``, de-lit and completed:
    :mod:`.texture`, with ``texture_lit.png``, ``texture_confidence.png``, ``albedo_pca.png`` and
    ``texture.json``) when the fit has lighting, else the PCA albedo (``fit.png``); without a uv
    stage a coloured PLY when ``texture_enabled`` is off (an InputError naming `femtools uv` when on)."""
    from ..geometry.raycast import Renderer
    from ..mesh.export import write_colored_ply, write_textured_obj
    from ..uv.bake import write_png

    full = b.full
    Vm = full.model.synthesize(r.alpha, r.beta)  # once: the texture needs the model frame, the mesh the camera's
    V = Vm @ r.R.T + r.t  # as FitResult.vertices
    paths = {}
    albedo = r.albedo(full.albedo) if full.albedo is not None else None
    o = options or FitOptions()
    if o.texture.enabled and r.albedo_coeffs is not None and r.sh is not None:
        paths.update(_write_texture(tmp, b, r, frame, V, Vm, o))
    elif b.texture_dir is not None and full.uv is not None and r.albedo_coeffs is not None:
        from ..transfer.sample import albedo_textures
        from ..uv.artifacts import read_uv

        tex = albedo_textures(read_uv(b.texture_dir), r.albedo_coeffs[None])[0]
        files = write_textured_obj(tmp / FIT_FILES["mesh"], V, full.faces, *_corner_uv(full), tex)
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
        write_png(tmp / FIT_FILES["shaded"], np.clip(out.color, 0, 1), compress_level=1)  # a preview: written fast
        paths["shaded"] = FIT_FILES["shaded"]
    return {k: Path(v) for k, v in paths.items()}


def _corner_uv(level) -> tuple:
    """``(uv (t, 2), faces_uv (m, 3))``: the level's atlas per face corner (charts split at their seams), or
    its per-vertex UVs on the model faces for a level without one."""
    if level.atlas is not None:
        return level.atlas.uv, level.atlas.faces_uv
    return level.uv, level.faces


def _write_glb(tmp: Path, b, r: FitResult, texture_png_path) -> dict:
    """``fit.glb``: the fitted identity's rig in the model's topology (:mod:`femtools.mesh.gltf`,
    metres): exact expression morph targets, the fitted ``beta`` as the default weights (offsets
    from the mean expression), the pose as the node's transform, the colour camera at the origin;
    ``texture_png_path`` as the base colour, else the albedo as vertex colours."""
    from ..mesh.gltf import Pose, model_rig, write_glb

    full = b.full
    tex = texture_png_path if full.uv is not None else None
    colors = r.albedo(full.albedo) if tex is None and full.albedo is not None else None
    uv, faces_uv = _corner_uv(full) if tex else (None, None)
    write_glb(tmp / FIT_FILES["glb"], model_rig(full.model, r.alpha, r.beta), uv=uv, faces_uv=faces_uv,
              texture=tex, colors=colors, pose=Pose(r.R, r.t), camera=r.camera,
              extras={"kind": "fit", "alpha": _vec(r.alpha), "beta": _vec(r.beta), "status": r.status})
    return {"glb": Path(FIT_FILES["glb"])}


def _write_texture(tmp: Path, b, r: FitResult, frame, V, Vm, o) -> dict:
    """The face's own textures (:func:`.texture_fit.fit_textures`) and ``fit.obj`` / ``fit.mtl`` referring to
    ``texture.png``; the coverage and its warning in ``texture.json`` (``_write_record`` takes them into
    ``fit.json``)."""
    from ..atomic import write_text
    from ..mesh.export import write_textured_obj
    from .texture import TEXTURE_FILES
    from .texture_fit import fit_textures, write_fit_textures

    full = b.full
    depth = None
    if np.isfinite(frame.depth).any():
        from .association import DepthMap

        depth = DepthMap.from_frame(frame)
    tex = fit_textures(b, full, Vm, r.R, r.t, r.sh, r.albedo_coeffs,
                       frame.color_camera, frame.rgb, o.texture, shading=o.appearance.shading, depth_map=depth)
    names = write_fit_textures(tmp, tex)
    files = write_textured_obj(tmp / FIT_FILES["mesh"], V, full.faces, *_corner_uv(full),
                               tmp / TEXTURE_FILES["texture"])
    # the writer names the image after the OBJ (fit.png, a copy): the material refers to texture.png instead
    Path(files["png"]).unlink()
    mtl = Path(files["mtl"])
    write_text(mtl, mtl.read_text().replace(f"map_Kd {Path(files['png']).name}", f"map_Kd {TEXTURE_FILES['texture']}"))
    return {"mesh": Path(files["obj"]).name, "mtl": mtl.name, **names}


def fit_job(build, job: dict, out_dir: Path) -> dict:
    """A batch job of kind ``fit`` (:mod:`femtools.batch`): ``job["frame"]`` (path), optional
    ``"index"``, ``"landmarks"``, the camera (``"intrinsics"``, ``"fx"``, ``"fy"``, ``"cx"``, ``"cy"``) and
    ``"options"`` (flat option names -> values, as ``--set``).

    Returns the result's summary (with ``"status"``)."""
    from ..options import build_options

    if "frame" not in job:
        raise InputError(job.get("id", "job"), "a fit job needs 'frame'")
    o = build_options(FitOptions, dict(job.get("options") or {}))
    from ..rgbd.camera_options import CameraOverride

    r = fit_stage(build, job["frame"], out_dir, o, frame_index=job.get("index"), landmarks=job.get("landmarks"),
                  camera=CameraOverride.from_job(job))
    return r.summary()
