"""``femtools qa PATH OUT_DIR``: mesh / dataset / donor QA report."""

from __future__ import annotations

from pathlib import Path

import click

from cli.errors import handle_errors
from cli.options import dataclass_options, make_options
from femtools.qa.stage import QAOptions, qa_stage


@click.command("qa")
@click.argument("path", type=click.Path(path_type=Path))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@dataclass_options(QAOptions)
@handle_errors
def command(path: Path, out_dir: Path, **kwargs) -> None:
    """QA of a mesh (.obj/.ply), a FaceWarehouse-layout directory or a BFM donor (.mat/.h5).

    Writes OUT_DIR/qa.json, OUT_DIR/index.html with figures, and OUT_DIR/options.json.
    """
    options = make_options(QAOptions, kwargs)
    r = qa_stage(path, out_dir, options)
    s = r.stats
    click.echo(f"qa: {r.kind} {path}: {s.n_vertices} vertices, {s.n_faces} faces, "
               f"{s.n_boundary_loops} boundary loops, {s.n_nonmanifold_edges} non-manifold edges")
    for w in r.warnings:
        click.echo(f"qa: warning: {w}")
    click.echo(f"qa: report {r.report_path}")
