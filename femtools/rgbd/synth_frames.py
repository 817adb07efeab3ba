"""``femtools synth-frames BUILD OUT``: synthetic Kinect v1 frames and sequences with truth (issue 8.4).

Frames are rendered from a finished ``femtools build`` (model, transferred albedo, pyramid,
semantics; read only through the stages' readers) with the ray-cast renderer, so that any
fitter, ours or a peer's, can be scored against known parameters and vertices.

Per sequence (``motion="smooth"``): one person (identity ``alpha``, albedo coefficients) under
one light, with smooth pose and expression trajectories; with ``motion="independent"`` every
frame is a new draw of everything. Draws are described in :mod:`.synth_frames_sample`, the
sensor in :mod:`.synth_frames_sensor`, the files in :mod:`.synth_frames_artifacts`.

Cameras
    Colour: Kinect v1 (``fx = fy = 525``, 640x480) scaled by ``scale``. Depth: the IR camera,
    ``fx = fy = depth.focal_px`` (580) at 640x480, same principal point, scaled alike, placed by
    ``depth_to_color`` (``X_color = R X_depth + t``; ``R`` from ``depth.to_color_deg`` as a
    rotation vector, ``t = depth.to_color_mm``). Depth images are in the depth camera, as a
    Kinect delivers them; :func:`femtools.rgbd.frame.register_depth_to_color` brings them into
    the colour camera. Truth poses and vertices are in the **colour camera** frame.
Landmarks
    Scheme ``inner49_contour17``: the semantics' 49 inner landmark vertices, then the 17
    contour points picked by :func:`femtools.geometry.silhouette.silhouette_vertices` on the
    rendered mesh, projected into the colour image, plus Gaussian pixel noise. Points whose
    vertex the colour camera does not see, that fall outside the image, or (with
    ``occluder.hides_landmarks``) that lie behind the occluder are NaN.
Occluder
    A flat rectangle ``occluder.gap_mm`` in front of the centre of the mouth landmarks,
    perpendicular to the ray through it, rendered into both cameras with the face (the depth
    sees it nearer; the colour its albedo under the same light).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..atomic import json_ready, write_bytes, write_json
from ..errors import InputError
from ..stage import StageResult, run_stage
from .synth_frames_artifacts import SYNTH_FRAMES_JSON, TRUTH_FILES, biwi_dirname, sequence_dirname, truth_dirname
from .synth_frames_options import PRESETS, SynthFramesOptions, preset_options
from .synth_frames_render import SCHEME, FrameSynthesizer, sequence_parameters

__all__ = ["SynthFramesOptions", "SynthFramesResult", "synth_frames_stage", "read_build", "BuildInputs",
           "FrameSynthesizer", "sequence_parameters", "PRESETS", "preset_options"]

STEPS = ("read", "sample", "render", "biwi", "report")


@dataclass(frozen=True, eq=False)
class BuildInputs:
    """What synth-frames reads from a build.

    Attributes
    ----------
    directory : Path
    model : BilinearModel
        The full-resolution model (truth vertices).
    F : (m, 3) int64
        Faces of the rendered mesh (full resolution or the pyramid level).
    albedo : AlbedoModel
        On the rendered mesh's vertices.
    semantics : Semantics
        On the rendered mesh's vertices.
    level_to_full : (k,) int64 or None
        Full vertex of each rendered vertex (None at full resolution).
    level : int
        0 or the pyramid level's target.
    pyramid_levels : tuple of int
    folders : dict of str -> Path
        The stage folders read (fingerprinted into ``options.json``).
    contour_fixed : (17,) int64
        The fixed jaw vertex of each contour line on the rendered mesh, by the fitter's rule
        (:func:`femtools.geometry.silhouette.pyramid_fixed_contours`, as
        :func:`femtools.fitting.build.load_fit_build`), for ``landmarks.contour = "fixed"``.
    """

    directory: Path
    model: object
    F: np.ndarray
    albedo: object
    semantics: object
    level_to_full: np.ndarray | None
    level: int
    pyramid_levels: tuple
    folders: dict
    contour_fixed: np.ndarray | None = None

    @property
    def n_render(self) -> int:
        """Vertices of the rendered mesh."""
        return int(self.model.n_vertices) if self.level_to_full is None else len(self.level_to_full)


def read_build(build_dir: str | os.PathLike, level: int = 0) -> BuildInputs:
    """Read the model, albedo, pyramid and semantics of a finished ``femtools build``.

    Raises
    ------
    InputError
        Naming the missing folder and what to run, or (through the stage readers) the bad file.
    """
    from ..model.artifacts import read_model
    from ..pyramid.artifacts import read_pyramid
    from ..semantics.artifacts import read_semantics_output
    from ..stage import BUILD_DIRS
    from ..transfer.artifacts import read_transfer

    d = Path(build_dir)
    if not d.is_dir():
        raise InputError(d, "build folder does not exist: run `femtools build BUILD` first")
    folders = {name: d / BUILD_DIRS[name] for name in ("build-model", "transfer", "semantics", "decimate")}
    for name, f in folders.items():
        if not f.is_dir():
            raise InputError(f, f"missing: synth-frames renders from a finished build; run `femtools build {d}` "
                                f"(it runs `femtools {name}`)")
    from ..geometry.silhouette import pyramid_fixed_contours

    model = read_model(folders["build-model"])
    pyramid = read_pyramid(folders["decimate"])
    full_sem = read_semantics_output(folders["semantics"], n_vertices=model.n_vertices)
    fixed = pyramid_fixed_contours(model.synthesize(model.mu_alpha, model.mu_beta), model.faces, full_sem.contours,
                                   {str(int(k)): lvl.level_map().level_to_full for k, lvl in pyramid.levels.items()})
    if level == 0:
        albedo = read_transfer(folders["transfer"], n_vertices=model.n_vertices, correspondence=False).albedo
        sem = full_sem
        F, to_full = np.asarray(model.faces, dtype=np.int64), None
    else:
        lvl = pyramid.level(level)
        if not (lvl.has("albedo") and lvl.has("semantics")):
            raise InputError(lvl.directory, "carries no albedo or semantics: rerun `femtools decimate` with the "
                                            "transfer and semantics outputs")
        albedo, sem = lvl.transfer().albedo, lvl.semantics()
        F = np.asarray(lvl.model().faces, dtype=np.int64)
        to_full = np.asarray(lvl.level_map().level_to_full, dtype=np.int64)
    return BuildInputs(directory=d, model=model, F=F, albedo=albedo, semantics=sem, level_to_full=to_full,
                       level=int(level), pyramid_levels=tuple(pyramid.levels),
                       folders={BUILD_DIRS[k]: f for k, f in folders.items()},
                       contour_fixed=fixed["full" if level == 0 else str(int(level))])


@dataclass(frozen=True)
class SynthFramesResult(StageResult):
    """What :func:`synth_frames_stage` wrote (``out_dir``, ``seconds``, ``warnings`` from the base).

    Attributes
    ----------
    paths : dict of str -> Path
        ``record``, ``options``, ``report`` (when written), ``sequences`` (list of frame folders),
        ``biwi`` (list, empty unless asked), ``truth`` (list of truth folders).
    n_sequences, n_frames : int
        ``n_frames`` in all.
    image_size : tuple of int
        ``(width, height)`` of the colour (and depth) images.
    n_vertices : int
        Vertices of the rendered mesh.
    level : int
        0 (full resolution) or the pyramid level.
    depth_kept : float
        Mean fraction of the depth camera's mesh pixels that kept a measurement.
    landmarks_missing_max : int
        Most landmarks missing in one frame.
    frames_per_second : float
        Frames rendered (and written) per second in the ``render`` step.
    """

    paths: dict
    n_sequences: int
    n_frames: int
    image_size: tuple
    n_vertices: int
    level: int
    depth_kept: float
    landmarks_missing_max: int
    frames_per_second: float

    def summary(self) -> dict:
        return {"sequences": self.n_sequences, "frames": self.n_frames,
                "image": f"{self.image_size[0]}x{self.image_size[1]}", "model_vertices": self.n_vertices,
                "level": self.level or "full", "depth_kept": round(self.depth_kept, 4),
                "landmarks_missing_max": self.landmarks_missing_max,
                "frames_per_second": round(self.frames_per_second, 2), "warnings": list(self.warnings)}


def _write_truth(tdir: Path, rows: list[dict], constants: dict) -> None:
    import io

    arrays = {k: np.stack([r[k] for r in rows]) for k in rows[0]}
    arrays.update(constants)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_bytes(tdir / TRUTH_FILES["parameters"], buf.getvalue())
    write_json(tdir / TRUTH_FILES["parameters_json"],
               json_ready({**constants, "frames": [{k: r[k] for k in r} for r in rows]}))


def _render_sequence(root: Path, k: int, plist: list[dict], synth: FrameSynthesizer, rngs: dict,
                     options: SynthFramesOptions, constants: dict, snapshots: list) -> tuple[list, list, dict]:
    """Render sequence ``k`` into ``root`` (the stage's temporary folder): frames, truth.

    Frames are streamed: each is rendered, written and dropped, and the truth vertices go
    straight into a memory-mapped ``.npy`` inside the (atomically swapped) output folder, so a
    long sequence never sits in memory. Returns the truth rows, per-frame stats and the record.
    """
    from numpy.lib.format import open_memmap

    from .synth_frames_formats import frames_path, write_sequence

    name, rows, stats = sequence_dirname(k), [], []
    V_all = synth.inputs.model.synthesize(np.stack([p["alpha"] for p in plist]), np.stack([p["beta"] for p in plist]))
    tdir = root / truth_dirname(k)
    tdir.mkdir(parents=True)
    verts = open_memmap(tdir / TRUTH_FILES["vertices"], mode="w+", dtype=np.float32, shape=V_all.shape)
    n = len(plist)
    shown = set(np.linspace(0, n - 1, min(options.qa_frames, n)).round().astype(int).tolist()) if options.qa else ()

    def frames():
        for i, p in enumerate(plist):
            out = synth.render(V_all[i], p, rngs, index=i, timestamp=i / options.fps, source=f"{name} frame {i}")
            rows.append({"frame": i, "timestamp": i / options.fps, **out["truth"]})
            verts[i] = out["vertices"]
            stats.append(out["stats"])
            if i in shown:
                pitch, yaw, _ = p["angles_deg"]
                snapshots.append({"name": f"{name}_frame_{i:05d}", "frame": out["frame"], "mask": out["mask"],
                                  "caption": f"{name} frame {i}: yaw {yaw:+.0f}, pitch {pitch:+.0f} deg, "
                                             f"{p['head_centre_cam'][2]:.0f} mm"})
            yield out["frame"]

    write_sequence(root, name, frames(), options.format, fps=options.fps)
    verts.flush()
    _write_truth(tdir, rows, constants)
    yaw = [r["angles_deg"][1] for r in rows]
    record = {"name": name, "frames": frames_path(name, options.format), "format": options.format,
              "truth": truth_dirname(k), "n_frames": n,
              "biwi": biwi_dirname(k) if options.biwi else None,
              "light": plist[0]["light"] if options.motion == "smooth" else None,
              "depth_kept": float(np.mean([s["depth_kept"] for s in stats])),
              "missing_landmarks": [s["landmarks_missing"] for s in stats],
              "yaw_range_deg": [float(min(yaw)), float(max(yaw))]}
    return rows, stats, record


def _layout_warnings(o: SynthFramesOptions) -> list[str]:
    """What the chosen layouts lose of the landmarks: Biwi's .pts have no header, and the TUM
    layout's writer keeps no contour field, so fixed-vertex jaw points read as silhouette ones."""
    if o.landmarks.contour == "fixed" and (o.biwi or o.format == "tum"):
        return ["the Biwi .pts and TUM landmark files do not say their jaw points are fixed vertices: fit those "
                "with --set terms_contour_mode=fixed"]
    return []


def _write_biwi(root: Path, k: int, rows: list[dict], synth: FrameSynthesizer) -> None:
    """Sequence ``k`` again as a Biwi folder; head poses (rotation, head centre) in the depth camera."""
    from .biwi import MODEL_FROM_HEAD, write_biwi
    from .folder import read_folder

    to_depth = synth.depth_to_color.inverse()
    # Biwi's rotation is of its head frame (identity facing the camera), not of the model frame
    heads = {r["frame"]: (to_depth.R @ r["R"] @ MODEL_FROM_HEAD, to_depth.apply(r["head_centre_cam"][None])[0])
             for r in rows}
    write_biwi(root / biwi_dirname(k), read_folder(root / sequence_dirname(k), max_missing=1.0), head_poses=heads)


def synth_frames_stage(build_dir: str | os.PathLike, out_dir: str | os.PathLike,
                       options: SynthFramesOptions | None = None, *,
                       progress: Callable[..., None] | None = None) -> SynthFramesResult:
    """Run ``femtools synth-frames``: Kinect-like frames and sequences with truth (module docstring).

    Parameters
    ----------
    build_dir : path-like
        A finished ``femtools build`` (model, transfer, semantics, pyramid).
    out_dir : path-like
        Created or replaced as a whole (layout in :mod:`.synth_frames_artifacts`); a non-empty
        folder that is not a synth-frames output is refused.
    options : SynthFramesOptions, optional
    progress : callable(done, total, label), optional

    Raises
    ------
    InputError
        A build folder without one of the stages (naming the folder and what to run), a bad
        artifact (naming the file), a pyramid without the requested level. Nothing is written.
    """
    from .synth_frames_report import synth_frames_report
    from .synth_frames_sample import streams

    with run_stage("synth-frames", out_dir, options, SynthFramesOptions, marker=SYNTH_FRAMES_JSON,
                   what="synth-frames output", steps=STEPS, progress=progress) as run:
        o = run.options
        with run.step("read"):
            inp = read_build(build_dir, o.level)
            synth = FrameSynthesizer(inp, o)
            run.inputs.update(inp.folders)
        with run.step("sample"):
            rngs = streams(o.seed, o.n_sequences)
            params = [sequence_parameters(inp.model, inp.albedo.n_components, o, rngs[k], synth.color_camera,
                                          synth.centre_model) for k in range(o.n_sequences)]
        constants = {"K_color": synth.color_camera.K, "K_depth": synth.depth_camera.K,
                     "image_size": np.array(synth.color_camera.shape[::-1]),
                     "depth_to_color": synth.depth_to_color.matrix, "head_centre_model": synth.centre_model}
        truth_rows, stats, records, snapshots = [], [], [], []
        with run.step("render"):
            for k, plist in enumerate(params):
                rows, st, rec = _render_sequence(run.tmp, k, plist, synth, rngs[k], o, constants, snapshots)
                truth_rows.append(rows)
                stats += st
                records.append(rec)
        run.warnings += _layout_warnings(o)
        with run.step("biwi"):
            for k, rows in enumerate(truth_rows if o.biwi else []):
                _write_biwi(run.tmp, k, rows, synth)
        missing = max(s["landmarks_missing"] for s in stats)
        if missing > 0.25 * 66:
            run.warnings.append(f"up to {missing} of 66 landmarks missing in a frame (more than the readers' default "
                                "25%): read such frames with read_folder(..., max_missing=1.0)")
        fields = dict(n_sequences=o.n_sequences, n_frames=len(stats), image_size=synth.color_camera.shape[::-1],
                      n_vertices=inp.n_render, level=inp.level, landmarks_missing_max=missing,
                      depth_kept=float(np.mean([s["depth_kept"] for s in stats])),
                      frames_per_second=len(stats) / max(run.seconds["render"], 1e-9))
        summary = SynthFramesResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings), paths={},
                                    **fields).summary()
        with run.step("report"):
            if o.qa:
                table = [{"sequence": r["name"], "frames": r["n_frames"], "depth kept": r["depth_kept"],
                          "landmarks missing (max)": max(r["missing_landmarks"]),
                          "yaw range (deg)": "{:+.0f} .. {:+.0f}".format(*r["yaw_range_deg"])} for r in records]
                summary_shown = {k: v for k, v in summary.items() if k != "warnings"}
                run.write_report(synth_frames_report(summary_shown, table, snapshots))
        write_json(run.tmp / SYNTH_FRAMES_JSON, json_ready({
            "build_dir": run.record(inp.directory), "level": inp.level, "n_render_vertices": inp.n_render,
            "n_full_vertices": inp.model.n_vertices, "scheme": SCHEME, "motion": o.motion, "fps": o.fps,
            "color_camera": synth.color_camera.to_json(), "depth_camera": synth.depth_camera.to_json(),
            "depth_to_color": synth.depth_to_color.matrix, "head_centre_model": synth.centre_model,
            "pyramid_levels": list(inp.pyramid_levels), "sequences": records, "summary": summary,
            "warnings": run.warnings, "seconds": {**run.seconds, "total": run.elapsed()}}))
    paths = {"record": run.final(SYNTH_FRAMES_JSON), "options": run.final("options.json"),
             "sequences": [run.final(r["frames"]) for r in records], "truth": [run.final(r["truth"]) for r in records],
             "biwi": [run.final(r["biwi"]) for r in records if r["biwi"]]}
    if o.qa:
        paths["report"] = run.final("qa/index.html")
    return SynthFramesResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings), paths=paths,
                             **fields)
