"""``femtools fit BUILD FRAME OUT``: one RGB-D (or RGB) frame, coarse-to-fine over the pyramid (issue 9)."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.fitting.fit import FitOptions
from femtools.fitting.fit_stage import EXIT_DIVERGED, EXIT_UNRELIABLE, fit_stage
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result


@click.command("fit")
@click.argument("build_dir", type=click.Path(path_type=Path, file_okay=False))
@click.argument("frame", type=click.Path(path_type=Path))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--landmarks", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="Landmark file (.pts, .csv, .json) replacing the frame's own (ibug68 or inner49_contour17).")
@click.option("--frame-index", type=int, default=None,
              help="Frame number within FRAME when it is a sequence (default: its first frame).")
@dataclass_options(FitOptions)
@handle_errors
def command(build_dir: Path, frame: Path, out_dir: Path, landmarks: Path | None, frame_index: int | None,
            **kwargs) -> None:
    """Fit the model of the finished build in BUILD_DIR to one frame of FRAME.

    FRAME is a generic RGB-D folder (intrinsics.json, color/, depth/), a Biwi sequence folder or
    a FaceWarehouse .poses file. Without depth (or with --no-use-depth) the fit uses landmarks,
    contours, priors and colour only. Writes OUT_DIR/fit.json, parameters.npz, the textured mesh
    fit.obj (+ .mtl, .png), shaded.png, options.json and the report OUT_DIR/qa/index.html. A
    diverged fit is written, marked "diverged", and the command exits with status 4; an unreliable
    one (a term asked for dropped out, or the data disagree) is marked "unreliable", with its
    warnings, and the command exits with status 5.
    """
    options = make_options(FitOptions, kwargs)
    with progress_bar("fit") as update:
        r = fit_stage(build_dir, frame, out_dir, options, frame_index=frame_index, landmarks=landmarks,
                      progress=update)
    echo_result("fit", r, report=r.paths.get("report"))
    if r.fit.diverged:
        click.echo(f"fit: error: the fit diverged ({r.fit.reason}); see {r.paths['record']}", err=True)
        raise SystemExit(EXIT_DIVERGED)
    if r.fit.unreliable:
        click.echo(f"fit: error: the fit is unreliable ({len(r.fit.warnings)} warning"
                   f"{'s' if len(r.fit.warnings) != 1 else ''} above); see {r.paths['record']}", err=True)
        raise SystemExit(EXIT_UNRELIABLE)
