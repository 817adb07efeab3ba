"""``femtools build-model DATASET OUT_DIR``: the bilinear shape model (paper section II-A)."""

from __future__ import annotations

from pathlib import Path

import click

from cli.errors import handle_errors
from cli.options import dataclass_options, make_options
from cli.progress import progress_bar
from femtools.model.stage import BuildModelOptions, build_model_stage


@click.command("build-model")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@dataclass_options(BuildModelOptions)
@handle_errors
def command(dataset: Path, out_dir: Path, **kwargs) -> None:
    """Build the bilinear model from a FaceWarehouse-layout DATASET into the bundle OUT_DIR.

    HOSVD of the identities x expressions x vertices tensor, truncated (default 50 identity and 25
    expression dims), with Gaussian priors; QA report in OUT_DIR/qa/index.html.
    """
    options = make_options(BuildModelOptions, kwargs)
    with progress_bar("build-model") as update:
        r = build_model_stage(dataset, out_dir, options, progress=update)
    clip = ""
    if (r.id_dims, r.exp_dims) != (r.id_dims_requested, r.exp_dims_requested):
        clip = f" (asked {r.id_dims_requested} x {r.exp_dims_requested}, clipped to the data)"
    click.echo(f"build-model: {r.n_identities} identities x {r.n_expressions} expressions x "
               f"{r.n_vertices} vertices -> core {r.id_dims} x {r.exp_dims}{clip}")
    if r.recon_mean_mm is not None:
        click.echo(f"build-model: training reconstruction error mean {r.recon_mean_mm:.3f} mm, "
                   f"max {r.recon_max_mm:.3f} mm")
    click.echo(f"build-model: {r.seconds.get('total', 0.0):.1f} s, peak memory {r.peak_rss_bytes / 2**20:.0f} MiB = "
               f"{r.peak_rss_bytes / max(r.tensor_bytes, 1):.2f} x the float32 tensor")
    click.echo(f"build-model: bundle {r.bundle_dir}" + (f", report {r.report_html}" if r.report_html else ""))
