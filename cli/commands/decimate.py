"""``femtools decimate BUNDLE OUT_DIR``: the QSlim pyramid with correspondence maps (paper II-C, Fig. 6)."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.pyramid.stage import DecimateOptions, decimate_stage
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result


@click.command("decimate")
@click.argument("bundle", type=click.Path(path_type=Path, file_okay=False))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--transfer-dir", "transfer_dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="a `femtools transfer` output whose albedo and segments are carried to every level")
@click.option("--uv-dir", "uv_dir", type=click.Path(path_type=Path), default=None,
              help="a `femtools uv` output whose per-vertex model UVs are carried")
@click.option("--semantics", "semantics_dir", type=click.Path(path_type=Path), default=None,
              help="a `femtools semantics` output (or its semantics.json) moved to surviving vertices at every level")
@dataclass_options(DecimateOptions)
@handle_errors
def command(bundle: Path, out_dir: Path, transfer_dir: Path | None, uv_dir: Path | None,
            semantics_dir: Path | None, **kwargs) -> None:
    """Decimate the model in BUNDLE to a pyramid of levels with maps, written to OUT_DIR.

    Writes OUT_DIR/level_<k>/ (model bundle, maps.npz, carried arrays), maps_between.npz,
    pyramid.json, options.json and the QA report OUT_DIR/qa/index.html.
    """
    options = make_options(DecimateOptions, kwargs)
    with progress_bar("decimate") as update:
        r = decimate_stage(bundle, out_dir, options, transfer_dir=transfer_dir, uv_dir=uv_dir,
                           semantics_dir=semantics_dir, progress=update)
    echo_result("decimate", r, report=r.out_dir / "qa" / "index.html" if options.render else None)
