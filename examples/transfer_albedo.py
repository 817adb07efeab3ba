"""Give the bilinear model a generative albedo: register, transfer, sample (paper II-B, Fig. 3, 5).

Usage::

    python examples/transfer_albedo.py [OUT_DIR]

Writes the small synthetic preset, builds a small model, registers it to the synthetic BFM-layout
donor, transfers the donor's PCA albedo and segments onto the model's vertices (barycentric
correspondence), and renders random faces with random identity, expression and albedo
(OUT_DIR/sample/faces.png). Prints the correspondence distance and how far the transferred
albedo basis is from orthonormal.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from femtools.model import BuildModelOptions, build_model_stage
from femtools.registration.stage import register_stage
from femtools.synth import preset_options, synthesize
from femtools.transfer import SampleOptions, TransferOptions, load_albedo, sample_stage, transfer_stage


def main(out: Path) -> None:
    data = out / "synthetic"
    synthesize(data, preset_options("small"))
    build_model_stage(data / "FaceWarehouse", out / "model", BuildModelOptions(id_dims=10, exp_dims=6, qa=False))
    donor = data / "BFM" / "01_MorphableModel.mat"
    register_stage(out / "model", donor, out / "register", landmarks_model=data / "semantics/landmarks26_model.json",
                   landmarks_donor=data / "semantics/landmarks26_donor.json")

    r = transfer_stage(out / "register", donor, out / "transfer", TransferOptions(image_size=(300, 300)))
    d = r.distance_mm
    print(f"transfer: {r.n_vertices} model vertices <- {r.n_donor_vertices} donor vertices, distance to the donor "
          f"surface median {d['median']:.4f} mm, p95 {d['p95']:.3f} mm, max {d['max']:.2f} mm")
    print(f"albedo: {r.n_components} components; column norms / sqrt(n / n_donor) in "
          f"[{r.gram['column_norm_ratio_min']:.3f}, {r.gram['column_norm_ratio_max']:.3f}], largest cosine between "
          f"columns {r.gram['max_offdiag_cosine']:.3f} (kept as is: same samples as the donor)")
    print(f"segments: {', '.join(r.segment_names)}; report {r.paths['report']}")

    alb = load_albedo(out / "transfer")
    print(f"mean albedo range {np.round([alb.mean.min(), alb.mean.max()], 3).tolist()}")
    s = sample_stage(out / "model", out / "transfer", out / "sample", SampleOptions(n=8, seed=0, image_size=(240, 240)))
    print(f"sample: {len(s.objs)} random faces -> {s.grid_png}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out/examples/transfer_albedo"))
