"""``femtools export-mesh SOURCE OUT``: the mesh to mark the registration landmarks on."""

from __future__ import annotations

from pathlib import Path

import click

from femtools_cli.errors import handle_errors


@click.command("export-mesh")
@click.argument("source", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(path_type=Path, dir_okay=False))
@handle_errors
def command(source: Path, out: Path) -> None:
    """Write the mesh of SOURCE to OUT (.ply or .obj) for marking landmarks in MeshLab or Blender.

    SOURCE is a donor (BFM 2009 .mat / BFM 2017 .h5: its mean shape, the mean albedo as vertex
    colours in a PLY), a FaceWarehouse root (the first tester's neutral, in mm) or a model bundle
    (the mean face). Vertex order is the source's: the landmark file made from OUT (`femtools
    landmarks import-pp`) indexes the donor, or the model, as `femtools build` needs.
    """
    from femtools.datasets.export import export_mesh

    r = export_mesh(source, out)
    extras = [what for what, has in (("vertex colours", r.colors), ("uv", r.uv)) if has]
    click.echo(f"export-mesh: {r.description}: {r.n_vertices} vertices, {r.n_faces} faces"
               + (f", {' and '.join(extras)}" if extras else ""))
    for note in r.notes:
        click.echo(f"export-mesh: note: {note}")
    click.echo(f"export-mesh: output {r.path}")
