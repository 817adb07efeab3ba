"""``femtools fit BUILD PHOTOS_DIR OUT`` on a folder of photos: one identity and albedo from all of
them (:func:`.photos.fit_photos`), as a stage (atomic output folder, report).

Steps: ``read`` (the build's level, every photo and its landmarks), ``fit``, ``mesh`` and
``report``. Files (:data:`PHOTOS_FILES`), read back by :func:`read_photos`:

- ``photos.json``: the status, the joint solve's convergence, the per-photo figures (camera,
  landmark RMS alone and jointly, pose, ``beta``, lighting);
- ``parameters.npz``: ``alpha``, ``albedo_coeffs``, and per photo ``index``, ``R``, ``t``, ``beta``, ``sh``;
- ``identity.obj``: the identity at the neutral expression, model frame, full resolution (textured,
  ``identity.mtl`` + ``identity.png``, when the build has texture maps: the fused ``texture.png`` when
  one was made, else the PCA albedo; UVs per face corner in the model atlas);
- ``albedo.npy``: the shared albedo per full-resolution vertex, ``(n, 3) float32`` RGB in [0, 1];
- ``meshes/photo_<index>.obj``: each photo's fitted mesh, posed in that photo's camera, mm;
- ``landmarks.csv``: when the photos had no landmarks and none were given, the ones the detector
  found (:mod:`femtools.rgbd.detect`, named with its version in the file's comments), by frame number;
- ``options.json``, and the report ``qa/index.html``.

A joint solve that met a non-finite cost is written all the same, marked ``diverged``; the CLI
then exits with :data:`EXIT_DIVERGED`.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import InputError
from ..stage import StageResult, run_stage
from .photos import PhotosOptions, PhotosResult, fit_photos
from .texture_fuse import photos_texture

__all__ = ["PHOTOS_FILES", "PHOTOS_JSON", "PhotosStageResult", "PhotosOutput", "fit_photos_stage", "read_photos",
           "photo_mesh_name", "EXIT_DIVERGED"]

PHOTOS_FILES = {"record": "photos.json", "parameters": "parameters.npz", "identity": "identity.obj",
                "albedo": "albedo.npy", "meshes": "meshes", "options": "options.json", "report": "qa/index.html",
                "landmarks": "landmarks.csv"}
PHOTOS_JSON = PHOTOS_FILES["record"]
STEPS = ("read", "fit", "mesh", "report")
#: exit status of a diverged joint fit (written, marked diverged), as ``femtools fit``'s
EXIT_DIVERGED = 4


def photos_status(r, o) -> tuple[str, str]:
    """The joint fit's status and why: ``diverged`` (a non-finite cost, or a photo's final landmark RMS
    above ``o.max_landmark_rms_px`` at 640 wide), ``not_converged`` (the last round's LM ran out of
    steps) or ``converged``; ``r`` a :class:`~femtools.tracking.photos.PhotosResult`."""
    if r.convergence.get("reason") == "not_finite" or not np.isfinite(r.alpha).all():
        return "diverged", "a non-finite cost"
    worst = max(r.photos, key=lambda p: p.landmark_rms_px * 640.0 / p.camera.width)
    rms640 = worst.landmark_rms_px * 640.0 / worst.camera.width
    if not rms640 <= o.max_landmark_rms_px:
        return "diverged", (f"photo {worst.index} ({Path(worst.source).name}): landmark RMS {rms640:.1f} px "
                            f"(640-wide) > {o.max_landmark_rms_px}")
    if not r.convergence.get("converged", False):
        return "not_converged", f"the last of {r.convergence.get('rounds')} rounds ran out of steps"
    return "converged", "the last round's steps converged"


def photo_mesh_name(index: int) -> str:
    """``meshes/photo_<index>.obj``: the posed mesh of the photo with frame number ``index``."""
    return f"{PHOTOS_FILES['meshes']}/photo_{int(index):04d}.obj"


@dataclass(frozen=True)
class PhotosStageResult(StageResult):
    """What :func:`fit_photos_stage` wrote (``out_dir``, ``seconds``, ``warnings`` from the base).

    Attributes
    ----------
    result : PhotosResult
    status : str
        ``converged``, ``not_converged`` or ``diverged`` (:func:`photos_status`).
    paths : dict of str -> Path
    landmarks : dict or None
        The detector's record when it found the landmarks (``photos.json`` ``"landmarks"``).
    """

    result: PhotosResult
    status: str
    paths: dict
    landmarks: dict | None = None

    def summary(self) -> dict:
        s = {"status": self.status, **self.result.summary()}
        if self.landmarks is not None:
            s["landmarks"] = (f"detected on {len(self.landmarks['boxes'])} photos by dlib {self.landmarks['dlib']} in "
                              f"{self.landmarks['seconds']:.2f} s: {self.landmarks['file']}")
        return {**s, "warnings": list(self.warnings)}


def _frames(photos, landmarks, camera=None):
    """Every photo as a Frame (decoded now: an unreadable one stops the stage, naming its file)."""
    from ..rgbd.frame import Frame

    if isinstance(photos, (str, os.PathLike)):
        from ..rgbd.open import open_sequence

        seq = open_sequence(photos, landmarks=landmarks, camera=camera)
        if len(seq) == 0:
            raise InputError(photos, "holds no photos")
        return [seq[i] for i in range(len(seq))]
    frames = list(photos)
    if not frames or not all(isinstance(f, Frame) for f in frames):
        raise InputError("photos", "expected a folder of photos or a non-empty list of Frames")
    return frames


def fit_photos_stage(build, photos, out_dir: str | os.PathLike, options: PhotosOptions | None = None, *,
                     landmarks: str | os.PathLike | None = None, camera=None,
                     progress: Callable[..., None] | None = None) -> PhotosStageResult:
    """Fit one identity and albedo to every photo of a folder and write the outputs (module docstring).

    Parameters
    ----------
    build : path-like or FitBuild
    photos : path-like or sequence of Frame
        A folder of photos (any sequence :func:`femtools.rgbd.open.open_sequence` reads, with its
        landmark files: ``landmarks.csv`` by frame number, or one ``.pts`` per image), or the frames.
    out_dir : path-like
        Created or replaced as a whole; a non-empty folder that is not such an output is refused.
    options : PhotosOptions, optional
    landmarks : path-like, optional
        A landmark file (by frame number) replacing the folder's own.
    camera : CameraOverride or Camera, optional
        The photos' camera instead of their EXIF or default one (:func:`femtools.rgbd.open.open_sequence`).
    progress : callable(done, total, label), optional

    Raises
    ------
    InputError
        No photos, an unreadable photo, a photo without landmarks or with fewer than 6 valid inner
        ones (each naming the file). Nothing is written then.
    """
    from ..atomic import json_ready, write_json

    with run_stage("fit-photos", out_dir, options, PhotosOptions, marker=PHOTOS_JSON, what="multi-photo fit output",
                   steps=STEPS, progress=progress) as run:
        o = run.options
        with run.step("read"):
            from ..fitting.build import FULL, load_fit_build

            fb = build if hasattr(build, "levels") else load_fit_build(build, levels=[o.level, FULL])
            frames = _frames(photos, landmarks, camera)
            frames, detected = _detect(frames, o.detect, landmarks)
            run.inputs.update(build=fb.directory)
            if isinstance(photos, (str, os.PathLike)):
                run.inputs.update(photos=photos)
        if detected is not None:
            _write_landmarks(run.tmp, frames, detected)
        with run.step("fit"):
            r = fit_photos(fb, frames, o)
        status, why = photos_status(r, o)
        if status != "converged":
            run.warnings.append(f"the joint fit {status.replace('_', ' ')}: {why}")
        with run.step("mesh"):
            fused = photos_texture(run, fb, frames, r)  # the fused texture (texture_fuse)
            paths = _write_meshes(run.tmp, fb, r, run.tmp / fused["texture"] if "texture" in fused else None)
            paths.update(fused)
            _write_parameters(run.tmp, r)
        with run.step("report"):
            run.write_report(_report(fb, frames, r, status))
        write_json(run.tmp / PHOTOS_JSON, json_ready({
            "status": status, "summary": r.summary(), "convergence": r.convergence, "level": r.level,
            "photos": [p.record() for p in r.photos], "build_dir": run.record(fb.directory),
            "landmarks": detected if detected is not None else {"detected": False},
            "warnings": list(run.warnings), "seconds": {**run.seconds, "elapsed": run.elapsed()}}))
    out = {k: run.final(v) for k, v in paths.items()}
    out.update({k: run.final(PHOTOS_FILES[k]) for k in ("record", "parameters", "albedo", "options", "report")})
    if detected is not None:
        out["landmarks"] = run.final(PHOTOS_FILES["landmarks"])
    return PhotosStageResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings), result=r,
                             status=status, paths=out, landmarks=detected)


def _detect(frames: list, options, given) -> tuple[list, dict | None]:
    """``(frames, record)``: every photo without landmarks given them by the detector, when none
    were given, detection is on and the extra is installed (:func:`femtools.rgbd.detect.detect_missing`);
    else ``(frames, None)`` and a photo without landmarks is refused by the fit as before."""
    from ..rgbd.detect import detect_missing

    d = detect_missing(frames, options, given=given)
    return (frames, None) if d is None else (list(d.frames), d.record(PHOTOS_FILES["landmarks"]))


def _write_landmarks(tmp: Path, frames: list, rec: dict) -> None:
    from ..rgbd.detect import write_detected_landmarks

    write_detected_landmarks(tmp / PHOTOS_FILES["landmarks"], frames, rec)


def _write_parameters(tmp: Path, r: PhotosResult) -> None:
    from ..atomic import write_bytes

    ph = r.photos
    arrays = {"alpha": r.alpha, "index": np.array([p.index for p in ph], np.int64),
              "R": np.stack([p.R for p in ph]), "t": np.stack([p.t for p in ph]), "beta": np.stack([p.beta for p in ph])}
    if r.albedo_coeffs is not None:
        arrays["albedo_coeffs"] = r.albedo_coeffs
    if all(p.sh is not None for p in ph):
        arrays["sh"] = np.stack([p.sh for p in ph])
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_bytes(tmp / PHOTOS_FILES["parameters"], buf.getvalue())


def _write_meshes(tmp: Path, fb, r: PhotosResult, fused_png: Path | None = None) -> dict:
    """The neutral identity (textured when the build has maps: the fused texture ``fused_png`` when one
    was made, else the PCA albedo; per face corner in the model atlas), the albedo, one posed mesh per
    photo."""
    from ..atomic import save_npy
    from ..mesh import write_obj
    from ..mesh.export import write_textured_obj

    full = fb.full
    V = r.neutral_vertices(full.model)
    paths = {"identity": Path(PHOTOS_FILES["identity"])}
    if fb.texture_dir is not None and full.uv is not None and r.albedo_coeffs is not None:
        from ..transfer.sample import albedo_textures
        from ..uv.artifacts import read_uv

        tex = fused_png if fused_png is not None else albedo_textures(read_uv(fb.texture_dir), r.albedo_coeffs[None])[0]
        # the atlas's corner UVs (split at its seams), as fit.obj: per-vertex UVs cross the charts
        uv, faces_uv = (full.atlas.uv, full.atlas.faces_uv) if full.atlas is not None else (full.uv, full.faces)
        files = write_textured_obj(tmp / PHOTOS_FILES["identity"], V, full.faces, uv, faces_uv, tex)
        paths.update(mtl=Path(Path(files["mtl"]).name), texture=Path(Path(files["png"]).name))
    else:
        write_obj(tmp / PHOTOS_FILES["identity"], V, full.faces)
    A = r.albedo(full.albedo)
    A = np.full((full.n_vertices, 3), np.nan, np.float32) if A is None else np.clip(A, 0, 1).astype(np.float32)
    save_npy(tmp / PHOTOS_FILES["albedo"], A)
    (tmp / PHOTOS_FILES["meshes"]).mkdir()
    for p in r.photos:
        write_obj(tmp / photo_mesh_name(p.index), p.vertices(full.model, r.alpha), full.faces)
    paths["meshes"] = Path(PHOTOS_FILES["meshes"])
    return paths


class _Rig:
    """What :func:`~.report.overlay_image` draws a fit with, for one photo at the shared identity."""

    def __init__(self, level, alpha, albedo):
        self.model, self.alpha, self.faces = level.model, alpha, level.model.faces
        self.albedo, self.n = albedo, level.model.n_vertices
        self.landmarks = np.asarray(level.semantics.landmarks, np.int64)

    def shape(self, beta):
        return self.model.synthesize(self.alpha, beta)


@dataclass(frozen=True)
class _Shown:
    R: np.ndarray
    t: np.ndarray
    beta: np.ndarray
    sh: np.ndarray
    status: str = "tracked"
    reason: str = ""
    fitted: bool = True


def _report(fb, frames, r: PhotosResult, status: str):
    """The page: the summary, a table of the photos, the overlay of at most three of them."""
    from ..reporting.report import Report
    from .report import overlay_image, png_of

    rep = Report("One identity from several photos")
    rep.add_paragraph("One identity and one albedo shared by all photos; pose, expression and SH lighting per "
                      "photo, each in its own camera (the joint keyframe fit, K = every photo). Left: the photo "
                      "with its landmarks (yellow) and the fitted ones (red); right: the fit over the photo.")
    rep.add_key_values({"status": status, **r.summary()}, caption="summary")
    rep.add_table([{"photo": p.index, "file": Path(p.source).name, "size": f"{p.camera.width}x{p.camera.height}",
                    "landmarks": p.n_landmarks, "landmark RMS px (joint)": p.landmark_rms_px,
                    "landmark RMS px (alone)": p.start_landmark_rms_px} for p in r.photos], caption="photos")
    level = fb.level(r.level)
    rig = _Rig(level, r.alpha, r.albedo(level.albedo))
    nb = 9 if r.photos[0].sh is None else len(r.photos[0].sh)
    for i in sorted(set(np.linspace(0, len(frames) - 1, min(3, len(frames))).round().astype(int).tolist())):
        p = r.photos[i]
        sh = p.sh if p.sh is not None else np.full((nb, 3), np.nan)
        img = overlay_image(frames[i], _Shown(p.R, p.t, p.beta, sh), rig, crop=True)
        rep.add_image(f"photo_{p.index:04d}", png_of(img), f"photo {p.index} ({Path(p.source).name}): landmark "
                                                          f"RMS {p.landmark_rms_px:.2f} px")
    return rep


@dataclass(frozen=True)
class PhotosOutput:
    """A multi-photo fit output read back (:func:`read_photos`).

    Attributes
    ----------
    directory : Path
    record : dict
        ``photos.json``.
    parameters : dict of str -> ndarray
        ``parameters.npz``.
    albedo : (n, 3) float32
    identity : Path
        The neutral identity's OBJ.
    meshes : tuple of Path
        Each photo's posed mesh, in the photos' order.
    """

    directory: Path
    record: dict
    parameters: dict
    albedo: np.ndarray
    identity: Path
    meshes: tuple


def read_photos(directory: str | os.PathLike) -> PhotosOutput:
    """Read an output of :func:`fit_photos_stage`.

    Raises
    ------
    InputError
        Not such an output, or a file of it missing (naming it).
    """
    import json

    d = Path(directory)
    rec_path = d / PHOTOS_JSON
    if not rec_path.is_file():
        raise InputError(d, f"is not a multi-photo fit output (no {PHOTOS_JSON})")
    record = json.loads(rec_path.read_text(encoding="utf-8"))
    for key in ("parameters", "albedo", "identity"):
        if not (d / PHOTOS_FILES[key]).is_file():
            raise InputError(d / PHOTOS_FILES[key], "missing from the multi-photo fit output")
    with np.load(d / PHOTOS_FILES["parameters"]) as z:
        params = {k: z[k] for k in z.files}
    meshes = tuple(d / photo_mesh_name(int(i)) for i in params["index"])
    for m in meshes:
        if not m.is_file():
            raise InputError(m, "missing from the multi-photo fit output")
    return PhotosOutput(directory=d, record=record, parameters=params, albedo=np.load(d / PHOTOS_FILES["albedo"]),
                        identity=d / PHOTOS_FILES["identity"], meshes=meshes)
