"""``femtools landmarks``: landmark files from MeshLab PickPoints, 2-D landmarks from frames."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.landmarks_pp import DEFAULT_MAX_SNAP_MM
from femtools_cli.errors import handle_errors
from femtools_cli.progress import progress_bar


def _finite(param, value: float) -> float:
    # click's FloatRange lets NaN through (every comparison with it is false)
    if value != value:
        raise click.BadParameter("must be a number, got nan", param=param)
    return value


@click.group("landmarks")
def command() -> None:
    """Landmark files: import points picked in MeshLab; detect 2-D landmarks in RGB frames."""


@command.command("import-pp")
@click.argument("pp", type=click.Path(path_type=Path, dir_okay=False))
@click.argument("mesh", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--max-snap-mm", type=click.FloatRange(min=0.0, max=1e6), default=DEFAULT_MAX_SNAP_MM,
              show_default=True, callback=lambda ctx, param, v: _finite(param, v),
              help="Warn about points farther than this from the vertex they snap to.")
@click.option("--other-names", is_flag=True, default=False,
              help="Accept names other than the paper's 26 beside them (the other mesh's file uses the same names); "
                   "without it such a mix is refused as a misspelling.")
@handle_errors
def import_pp(pp: Path, mesh: Path, out: Path, max_snap_mm: float, other_names: bool) -> None:
    """Turn the MeshLab PickPoints file PP into the landmark file OUT (.json, docs/landmarks.md).

    MESH is the mesh the points were picked on: the .ply / .obj `femtools export-mesh` wrote, or
    its source (a donor .mat / .h5, a FaceWarehouse root, a model bundle). Each point is snapped
    to its nearest vertex; the snap distances are printed. The names are checked against the
    paper's 26: unknown or missing names are warnings; fewer than 3 points, points on one line,
    or the paper's names mixed with others are refused.
    """
    import warnings

    from femtools.datasets.export import read_source_mesh
    from femtools.errors import InputError
    from femtools.landmarks import write_landmarks
    from femtools.landmarks_pp import PickPointsWarning, import_pickpoints

    if out.suffix.lower() != ".json":
        raise InputError(out, "the landmark file is JSON: give an OUT ending in .json")
    src = read_source_mesh(mesh, mesh_files=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PickPointsWarning)
        lm, snap = import_pickpoints(pp, src.V, mesh=src.description, max_snap_mm=max_snap_mm,
                                     other_names=other_names)
    write_landmarks(out, lm)
    width = max(len(n) for n in lm.names)
    for name, v, d in zip(lm.names, lm.vertices, snap):
        flag = f"   > {max_snap_mm:g} mm" if d > max_snap_mm else ""
        click.echo(f"landmarks: {name:<{width}}  vertex {int(v):>7d}  snap {d:7.3f} mm{flag}")
    click.echo(f"landmarks: {len(lm)} landmarks on {src.description}; snap mean {snap.mean():.3f} mm, "
               f"max {snap.max():.3f} mm")
    for w in caught:
        if issubclass(w.category, PickPointsWarning):
            click.echo(f"landmarks: warning: {w.message}")
    click.echo(f"landmarks: output {out}")


@command.command("template")
@click.argument("out", type=click.Path(path_type=Path, dir_okay=False))
@handle_errors
def template(out: Path) -> None:
    """Write OUT (.pptpl), a MeshLab PickPoints template of the paper's 26 landmark names.

    In MeshLab: Edit > PickPoints, Load Template OUT, then right-click each landmark in turn.
    """
    from femtools.landmarks_pp import paper_landmark_names, write_pickpoints_template

    write_pickpoints_template(out)
    click.echo(f"landmarks: {len(paper_landmark_names())} names; output {out}")


@command.command("detect")
@click.argument("frames", type=click.Path(path_type=Path, file_okay=False))
@click.argument("out", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--upsample", type=click.IntRange(min=0, max=4), default=1, show_default=True,
              help="Times each image is upsampled before face detection (finds smaller faces; slower).")
@handle_errors
def detect(frames: Path, out: Path, upsample: int) -> None:
    """Detect iBUG-68 landmarks in every colour frame of FRAMES; write OUT (.csv or .json).

    Needs the optional detector: pip install 'femtools[detect]' (dlib; its trained model is not
    free for commercial use).
    """
    from femtools.rgbd.detect import detect_folder

    with progress_bar("landmarks detect") as update:
        r = detect_folder(frames, out, upsample=upsample, progress=update)
    click.echo(f"landmarks detect: a face in {r.n_detected} of {r.n_frames} frames")
    if r.missing:
        click.echo(f"landmarks detect: warning: no face in frame(s) {', '.join(str(n) for n in r.missing)}")
    click.echo(f"landmarks detect: output {r.path}")
