"""``femtools fit BUILD FRAME OUT``: one RGB-D (or RGB) frame, coarse-to-fine over the pyramid (issue 9)."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.fitting.fit import FitOptions
from femtools.fitting.fit_stage import EXIT_DIVERGED, EXIT_UNRELIABLE, fit_stage
from femtools_cli.errors import handle_errors
from femtools_cli.options import OptionsCommand, camera_options, dataclass_options, set_options, stage_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result

#: The options shown as flags: the schedule and its budgets, the terms' noise and gate, which
#: stages run, which contour rule and the divergence verdict. The rest: --set NAME=VALUE.
FLAGS = ("level_schedule", "image_widths", "rounds", "iterations_per_round", "use_depth", "estimate_focal",
         "terms_landmark_sigma_px",
         "terms_depth_sigma_mm", "terms_depth_max_distance_mm", "terms_use_contours", "appearance_levels",
         "appearance_order", "photometric_levels", "photometric_without_depth", "terms_contour_mode", "max_landmark_rms_px",
         "max_depth_rms_mm")


@click.command("fit", cls=OptionsCommand, options_class=FitOptions)
@click.argument("build_dir", type=click.Path(path_type=Path, file_okay=False), required=False)
@click.argument("frame", type=click.Path(path_type=Path), required=False)
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False), required=False)
@click.option("--landmarks", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Landmark file (.pts, .csv, .json) replacing the frame's own (ibug68 or inner49_contour17).")
@click.option("--frame-index", type=int, default=None,
              help="Frame number within FRAME when it is a sequence (default: its first frame).")
@camera_options
@dataclass_options(FitOptions, flags=FLAGS)
@set_options(FitOptions, flags=FLAGS)
@handle_errors
def command(build_dir: Path | None, frame: Path | None, out_dir: Path | None, landmarks: Path | None,
            frame_index: int | None, overrides: tuple, show_options: bool, camera=None, **kwargs) -> None:
    """Fit the model of the finished build in BUILD_DIR to one frame of FRAME.

    FRAME is an RGB-D source (a frame folder, Biwi, TUM RGB-D, a RealSense .bag, a .poses file), a
    photo or a video (colour only), or a folder of photos: without --frame-index, all of them are
    fitted jointly (one identity and albedo). docs/inputs.md. Writes OUT_DIR/fit.json,
    parameters.npz, fit.obj (+ .mtl, .png), shaded.png, options.json and the report
    OUT_DIR/qa/index.html. Exit status 4: the fit diverged; 5: it is unreliable (a term asked for
    dropped out, or the data disagree). Other options: --set NAME=VALUE (--help-options);
    defaults: docs/fit_defaults.md.
    """
    options = stage_options(FitOptions, kwargs, overrides, show=show_options, out_dir=out_dir,
                            usage="femtools fit needs BUILD_DIR FRAME OUT_DIR (or --show-options)")
    if options is None:
        return
    from femtools.rgbd.photos import is_image_folder

    if frame_index is None and frame is not None and is_image_folder(frame):
        return _fit_photos(build_dir, frame, out_dir, options, landmarks, camera)
    with progress_bar("fit") as update:
        r = fit_stage(build_dir, frame, out_dir, options, frame_index=frame_index, landmarks=landmarks,
                      camera=camera, progress=update)
    echo_result("fit", r, report=r.paths.get("report"))
    if r.fit.diverged:
        click.echo(f"fit: error: the fit diverged ({r.fit.reason}); see {r.paths['record']}", err=True)
        raise SystemExit(EXIT_DIVERGED)
    if r.fit.unreliable:
        click.echo(f"fit: error: the fit is unreliable ({len(r.fit.warnings)} warning"
                   f"{'s' if len(r.fit.warnings) != 1 else ''} above); see {r.paths['record']}", err=True)
        raise SystemExit(EXIT_UNRELIABLE)


def _fit_photos(build_dir: Path, photos: Path, out_dir: Path, options: FitOptions, landmarks: Path | None,
                camera) -> None:
    """Every photo of the folder jointly (:func:`femtools.tracking.photos_stage.fit_photos_stage`)."""
    from femtools.tracking.photos import photos_options_from_fit
    from femtools.tracking.photos_stage import EXIT_DIVERGED as PHOTOS_DIVERGED
    from femtools.tracking.photos_stage import fit_photos_stage

    with progress_bar("fit") as update:
        r = fit_photos_stage(build_dir, photos, out_dir, photos_options_from_fit(options), landmarks=landmarks,
                             camera=camera, progress=update)
    echo_result("fit", r, report=r.paths.get("report"))
    if r.status == "diverged":
        click.echo(f"fit: error: the joint fit of the photos diverged; see {r.paths['record']}", err=True)
        raise SystemExit(PHOTOS_DIVERGED)
