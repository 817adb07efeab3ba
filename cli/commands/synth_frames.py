"""``femtools synth-frames BUILD OUT``: synthetic Kinect v1 frames and sequences with truth (issue 8.4)."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.rgbd.synth_frames import PRESETS, SynthFramesOptions, preset_options, synth_frames_stage
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result


@click.command("synth-frames")
@click.argument("build_dir", type=click.Path(path_type=Path, file_okay=False))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--preset", type=click.Choice(sorted(PRESETS)), default="default", show_default=True,
              help="Base option set (small = one sequence of 4 frames at 160x120, for tests); options given "
                   "explicitly override it.")
@dataclass_options(SynthFramesOptions)
@handle_errors
def command(build_dir: Path, out_dir: Path, preset: str, **kwargs) -> None:
    """Render Kinect-like RGB-D frames with known truth from the finished build in BUILD_DIR.

    Writes OUT_DIR/seq_NNN/ (generic RGB-D folders: colour, depth in the depth camera; --format
    jpeg, tum or mp4 for JPEG colour, the TUM RGB-D layout or an MP4 with its sidecars;
    landmarks.csv in the inner49_contour17 scheme), OUT_DIR/biwi/NN/ (with --biwi),
    OUT_DIR/truth/seq_NNN/{parameters.npz, parameters.json, vertices.npy}, OUT_DIR/synth_frames.json,
    OUT_DIR/options.json and the QA report OUT_DIR/qa/index.html.
    """
    options = make_options(SynthFramesOptions, kwargs, base=preset_options(preset))
    with progress_bar("synth-frames") as update:
        r = synth_frames_stage(build_dir, out_dir, options, progress=update)
    echo_result("synth-frames", r, report=r.paths.get("report"))
