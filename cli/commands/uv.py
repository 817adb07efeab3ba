"""``femtools uv DONOR TRANSFER_DIR OUT_DIR``: donor UV atlas, texture maps, model UVs (paper II-B, Fig. 4)."""

from __future__ import annotations

from pathlib import Path

import click

from femtools.uv.stage import UVOptions, uv_stage
from femtools_cli.errors import handle_errors
from femtools_cli.options import dataclass_options, make_options
from femtools_cli.progress import progress_bar
from femtools_cli.summary import echo_result


@click.command("uv")
@click.argument("donor", type=click.Path(path_type=Path, dir_okay=False))
@click.argument("transfer_dir", type=click.Path(path_type=Path, file_okay=False))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--bundle", "bundle", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="model bundle (default: the one the transfer in TRANSFER_DIR records)")
@dataclass_options(UVOptions)
@handle_errors
def command(donor: Path, transfer_dir: Path, out_dir: Path, bundle: Path | None, **kwargs) -> None:
    """Unwrap DONOR, bake its albedo mean and components into texture maps, and give the model
    (through the transfer's correspondence map) UV coordinates.

    Writes OUT_DIR/{donor_uv.npy, model_uv.npy, texture_mean.png, texture_mean.npy,
    texture_pc_000.npy..., texture_std.npy, texture_mask.png, uv.json, options.json} and the QA
    report OUT_DIR/qa/index.html.
    """
    options = make_options(UVOptions, kwargs)
    with progress_bar("uv") as update:
        r = uv_stage(donor, transfer_dir, out_dir, options, bundle_dir=bundle, progress=update)
    echo_result("uv", r, report=r.paths.get("report"))
