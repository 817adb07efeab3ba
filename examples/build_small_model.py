"""Build a bilinear model from the small synthetic preset and use it.

Usage::

    python examples/build_small_model.py [OUT_DIR]

Writes the 20 x 10 synthetic preset, builds the model bundle (paper section II-A), then samples
a random face from the Gaussian priors, writes it as an OBJ, and projects one training mesh back
onto the model (best identity and expression parameters), printing the fitting error.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from femtools.datasets.facewarehouse import read_facewarehouse
from femtools.mesh import write_obj
from femtools.model import BuildModelOptions, build_model_stage, load_bundle
from femtools.synth import preset_options, synthesize


def main(out: Path) -> None:
    data = out / "synthetic"
    synthesize(data, preset_options("small"))
    r = build_model_stage(data / "FaceWarehouse", out / "model", BuildModelOptions(id_dims=10, exp_dims=6))
    print(f"model: {r.n_identities} x {r.n_expressions} -> core {r.id_dims} x {r.exp_dims}, "
          f"training error mean {r.recon_mean_mm:.3f} mm, max {r.recon_max_mm:.3f} mm")

    m = load_bundle(out / "model")
    rng = np.random.default_rng(0)
    alpha = m.mu_alpha + rng.normal(size=m.id_dims) * m.sigma_alpha
    beta = m.mu_beta + rng.normal(size=m.exp_dims) * m.sigma_beta
    V = m.synthesize(alpha, beta)
    write_obj(out / "random_face.obj", V, m.faces)
    print(f"random face: {len(V)} vertices, spans {np.ptp(V, axis=0).round(1).tolist()} mm "
          f"-> {out / 'random_face.obj'}")

    T = read_facewarehouse(data / "FaceWarehouse").tensor
    fit = m.project(T[5, 3].astype(np.float64))
    print(f"projection of tester 6, expression 3: rms {fit.rms_mm:.3f} mm after {fit.iterations} iterations"
          f" (converged: {fit.converged})")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out/examples/small_model"))
