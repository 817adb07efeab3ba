"""``femtools track BUILD SEQUENCE OUT``: expression tracking over an RGB-D sequence (paper III-B)."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.tracking.options import TrackOptions
from femtools.tracking.stage import EXIT_STATUS, track_stage
from femtools_cli.errors import handle_errors
from femtools_cli.options import OptionsCommand, camera_options, dataclass_options, set_options, stage_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result

#: The options shown as flags: the level, where the identity comes from, the temporal priors, the
#: terms' noise and gate, the colour term, the lighting order, the outputs and the verdicts on
#: bad frames and failed tracks. The rest: --set NAME=VALUE.
FLAGS = ("level", "identity", "keyframes", "identity_source", "smooth_beta", "smooth_pose", "terms_landmark_sigma_px",
         "terms_contour_mode",
         "terms_depth_sigma_mm", "terms_depth_max_distance_mm", "terms_color_weight", "appearance_order", "meshes",
         "video", "min_tracked_fraction", "bad_frames")


@click.command("track", cls=OptionsCommand, options_class=TrackOptions)
@click.argument("build_dir", type=click.Path(path_type=Path, file_okay=False), required=False)
@click.argument("sequence", type=click.Path(path_type=Path), required=False)
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False), required=False)
@click.option("--landmarks", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="2-D landmark file (.csv or .json, a row per frame; a .pts only for a one-frame sequence) "
                   "to use instead of the sequence's own.")
@camera_options
@dataclass_options(TrackOptions, flags=FLAGS)
@set_options(TrackOptions, flags=FLAGS)
@handle_errors
def command(build_dir: Path | None, sequence: Path | None, out_dir: Path | None, landmarks: Path | None,
            overrides: tuple, show_options: bool, camera=None, **kwargs) -> None:
    """Track the expressions of SEQUENCE with the model of the finished build in BUILD_DIR.

    SEQUENCE is a generic RGB-D frame folder, a Biwi sequence folder (with a landmark file),
    a FaceWarehouse .poses file, a one-sequence synth-frames output, a folder of photos or a
    video (docs/inputs.md). Identity and albedo come
    from the first frame (or --identity keyframes); pose, expression and lighting are fitted
    per frame. Writes OUT_DIR/tracks.npz, frames.jsonl, track.json, options.json, the overlay
    video (overlay.mp4 or .gif), meshes/ (with --meshes) and the report OUT_DIR/qa/index.html.
    An unreadable frame is skipped as a gap (--bad-frames stop: the track ends there, the frames
    before it kept, exit 2). Fewer than --min-tracked-fraction of the frames fitted: the output is
    written with status "failed" in track.json and the command exits with status 4 (also when the
    identity's fit diverged); an identity whose fit is unreliable gives status "unreliable", exit 5.
    Options beyond the flags below: --set NAME=VALUE, listed by --help-options; why the
    defaults: docs/fit_defaults.md.
    """
    options = stage_options(TrackOptions, kwargs, overrides, show=show_options, out_dir=out_dir,
                            usage="femtools track needs BUILD_DIR SEQUENCE OUT_DIR (or --show-options)")
    if options is None:
        return
    with progress_bar("track") as update:
        r = track_stage(build_dir, sequence, out_dir, options, landmarks=landmarks, camera=camera,
                        progress=update)
    echo_result("track", r, report=r.paths.get("report"))
    if EXIT_STATUS[r.status]:
        click.echo(f"track: error: track {r.status}: {r.reason}; see {r.paths['record']}", err=True)
        raise SystemExit(EXIT_STATUS[r.status])
