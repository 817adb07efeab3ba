"""``femtools semantics BUNDLE OUT_DIR``: the model's semantic data as versioned JSON (paper II-C)."""

from __future__ import annotations

from pathlib import Path

import click

from cli.errors import handle_errors
from cli.options import dataclass_options, make_options
from cli.progress import progress_bar
from femtools.semantics.stage import SemanticsOptions, semantics_stage


@click.command("semantics")
@click.argument("bundle", type=click.Path(path_type=Path, file_okay=False))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--import", "import_paths", type=click.Path(path_type=Path, dir_okay=False), multiple=True,
              help="user-marked file to import (semantics JSON, 49-landmark JSON, or text/CSV items); "
                   "repeat to merge several files")
@dataclass_options(SemanticsOptions, exclude=("import_path",))
@handle_errors
def command(bundle: Path, out_dir: Path, import_paths: tuple[Path, ...], **kwargs) -> None:
    """Write OUT_DIR/semantics.json for the model BUNDLE, with options.json and qa/index.html.

    The upper-face region, 49 inner landmarks, 17 face-contour lines and segments are generated
    for the synthetic template (--synth-dir), imported (--import), or transferred from a
    reference mesh (--reference, --reference-mesh, --transfer-dir).
    """
    options = make_options(SemanticsOptions, kwargs)
    with progress_bar("semantics") as update:
        r = semantics_stage(bundle, out_dir, options, import_path=list(import_paths) or None, progress=update)
    s = r.summary
    click.echo(f"semantics: {r.source}: {s['n_vertices']} vertices, upper face {s['upper_face_vertices']} "
               f"({s['upper_face_fraction']:.0%}), {s['landmarks']} landmarks, {s['contours']} contours of "
               f"{s['contour_vertices_min']}-{s['contour_vertices_max']} vertices; segments: {s['segments']}")
    for w in r.warnings:
        click.echo(f"semantics: warning: {w}")
    click.echo(f"semantics: {r.paths['semantics']}" + (f", report {r.paths['report']}" if "report" in r.paths else ""))
