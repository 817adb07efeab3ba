"""``femtools register BUNDLE DONOR OUT_DIR``: the bilinear model onto the albedo donor (paper II-B)."""

from __future__ import annotations

from pathlib import Path

import click

from cli.errors import handle_errors
from cli.options import dataclass_options, make_options
from cli.progress import progress_bar
from femtools.registration.stage import RegisterOptions, register_stage


@click.command("register")
@click.argument("bundle", type=click.Path(path_type=Path))
@click.argument("donor", type=click.Path(path_type=Path))
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False))
@click.option("--landmarks-model", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="landmark file of the model (default: DONOR/../../semantics/landmarks26_model.json, the synth layout)")
@click.option("--landmarks-donor", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="landmark file of the donor (default: DONOR/../../semantics/landmarks26_donor.json)")
@dataclass_options(RegisterOptions)
@handle_errors
def command(bundle: Path, donor: Path, out_dir: Path, landmarks_model: Path | None,
            landmarks_donor: Path | None, **kwargs) -> None:
    """Register the model BUNDLE to the DONOR (BFM .mat / .h5) in three steps into OUT_DIR.

    Step 1 fits pose and identity to the landmarks, step 2 to dense closest-point pairs, step 3
    deforms the mesh non-rigidly (Laplacian editing); QA report in OUT_DIR/qa/index.html.
    """
    options = make_options(RegisterOptions, kwargs)
    with progress_bar("register") as update:
        r = register_stage(bundle, donor, out_dir, options, landmarks_model=landmarks_model,
                           landmarks_donor=landmarks_donor, progress=update)
    click.echo(f"{'step':<12}{'iters':>6}{'conv':>6}{'mean':>9}{'median':>9}{'p95':>9}{'max':>9}  (mm to donor)")
    for k, (name, step) in enumerate(r.steps.items(), start=1):
        s = r.distance_stats[name]
        click.echo(f"{k} {name:<10}{step.iterations:>6}{'yes' if step.converged else 'no':>6}"
                   f"{s['mean']:>9.3f}{s['median']:>9.3f}{s['p95']:>9.3f}{s['max']:>9.3f}")
    sec = r.seconds
    click.echo(f"register: steps {sec.get('steps_total', 0.0):.1f} s, total {sec.get('total', 0.0):.1f} s"
               + (f", donor units per mm {r.donor_unit_scale:.4g}" if r.donor_unit_scale != 1.0 else ""))
    click.echo(f"register: output {r.out_dir}, report {r.report_html}")
