"""``femtools semantics BUNDLE OUT_DIR``: the model's semantic data as versioned JSON (paper II-C)."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.semantics.stage import SemanticsInputs, SemanticsOptions, semantics_stage
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result


@click.command("semantics")
@click.argument("bundle", type=click.Path(path_type=Path, file_okay=False))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--import", "import_paths", type=click.Path(path_type=Path, dir_okay=False), multiple=True,
              help="user-marked file to import (semantics JSON, 49-landmark JSON, or text/CSV items); "
                   "repeat to merge several files")
@click.option("--synth-dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="output of `femtools synth` (its template regenerates the synthetic semantics)")
@click.option("--transfer-dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="output of `femtools transfer`: its segments are attached, and its correspondence map carries "
                   "the reference's semantics for --source transfer")
@click.option("--reference", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="semantics JSON marked on the reference mesh (--source transfer)")
@click.option("--reference-mesh", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="the mesh that JSON indexes: the donor (.mat/.h5) or a .obj/.ply with its vertices")
@dataclass_options(SemanticsOptions)
@handle_errors
def command(bundle: Path, out_dir: Path, import_paths: tuple[Path, ...], synth_dir, transfer_dir, reference,
            reference_mesh, **kwargs) -> None:
    """Write OUT_DIR/semantics.json for the model BUNDLE, with options.json and qa/index.html.

    The upper-face region, 49 inner landmarks, 17 face-contour lines and segments are generated
    for the synthetic template (--synth-dir), imported (--import), or transferred from a
    reference mesh (--reference, --reference-mesh, --transfer-dir).
    """
    options = make_options(SemanticsOptions, kwargs)
    inputs = SemanticsInputs(synth_dir=synth_dir, transfer_dir=transfer_dir, import_paths=tuple(import_paths),
                             reference=reference, reference_mesh=reference_mesh)
    with progress_bar("semantics") as update:
        r = semantics_stage(bundle, out_dir, options, inputs, progress=update)
    echo_result("semantics", r, report=r.paths.get("report"))
