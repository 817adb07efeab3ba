"""``femtools export-rig BUILD OUT.glb [--level K]``: the model as an animatable glTF rig."""

from __future__ import annotations

from pathlib import Path

import click

from femtools_cli.errors import handle_errors


@click.command("export-rig")
@click.argument("build", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--level", default="full", show_default=True,
              help="Which resolution to export: full, or a pyramid level's target vertex count (2000 or 2k).")
@handle_errors
def command(build: Path, out: Path, level: str) -> None:
    """Write the model of BUILD to OUT (binary glTF 2.0, metres): the mean identity at the mean
    expression, one exact morph target per expression dimension, the mean albedo map as its
    texture. Blender: File > Import > glTF 2.0; the targets are its shape keys.
    """
    from femtools.fitting.rig_export import export_rig

    r = export_rig(build, out, level=level)
    click.echo(f"export-rig: level {r.level}: {r.n_model_vertices} model vertices ({r.n_split} split at UV seams), "
               f"{r.n_faces} faces, {r.n_targets} morph targets, texture {r.texture.name}")
    click.echo(f"export-rig: output {r.path}")
