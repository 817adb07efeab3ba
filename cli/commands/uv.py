"""``femtools uv DONOR TRANSFER_DIR OUT_DIR``: donor UV atlas, texture maps, model UVs (paper II-B, Fig. 4)."""

from __future__ import annotations

from pathlib import Path

import click

from cli.errors import handle_errors
from cli.options import dataclass_options, make_options
from cli.progress import progress_bar
from femtools.uv.stage import UVOptions, uv_stage


@click.command("uv")
@click.argument("donor", type=click.Path(path_type=Path, dir_okay=False))
@click.argument("transfer_dir", type=click.Path(path_type=Path, file_okay=False))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--bundle", "bundle", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="model bundle (default: the one TRANSFER_DIR/transfer.json records)")
@dataclass_options(UVOptions)
@handle_errors
def command(donor: Path, transfer_dir: Path, out_dir: Path, bundle: Path | None, **kwargs) -> None:
    """Unwrap DONOR, bake its albedo mean and components into texture maps, and give the model
    (through TRANSFER_DIR/correspondence.npz) UV coordinates.

    Writes OUT_DIR/{donor_uv.npy, model_uv.npy, texture_mean.png, texture_mean.npy,
    texture_pc_000.npy..., texture_std.npy, texture_mask.png, uv.json, options.json} and the QA
    report OUT_DIR/qa/index.html.
    """
    options = make_options(UVOptions, kwargs)
    with progress_bar("uv") as update:
        r = uv_stage(donor, transfer_dir, out_dir, options, bundle_dir=bundle, progress=update)
    lay = r.layout
    d = lay.distortion
    click.echo(f"uv: donor {lay.method}, {lay.n_charts} chart(s), {lay.n_flipped} flipped, "
               f"{'bijective' if lay.bijective else 'NOT bijective'}; conformal s1/s2 median "
               f"{d['conformal']['median']:.3f}, p95 {d['conformal']['p95']:.3f}")
    click.echo(f"uv: model {r.model['n_flipped']} flipped / {r.model['n_faces']} faces, {r.model['n_seam_faces']} "
               f"seam faces; texture round trip p99 {r.roundtrip['p99']:.4f}; {r.n_components} component maps, "
               f"coverage {r.coverage:.1%}, {r.seconds['total']:.1f} s")
    for w in r.warnings:
        click.echo(f"uv: warning: {w}")
    click.echo(f"uv: {r.out_dir}" + (f", report {r.paths['report']}" if "report" in r.paths else ""))
