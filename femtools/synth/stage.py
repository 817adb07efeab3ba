"""The ``synth`` stage: write the synthetic FaceWarehouse dataset and BFM 2009 donor to disk.

Output layout (everything in the real formats, through :mod:`femtools.datasets` writers; file
names in :data:`~femtools.synth.artifacts.SYNTH_FILES`, reader
:func:`~femtools.synth.artifacts.read_synth`)::

    out_dir/FaceWarehouse/Tester_<k>/Blendshape/{shape.bs, shape_0.obj, ...}
    out_dir/BFM/01_MorphableModel.mat
    out_dir/semantics/landmarks26_model.json     (template vertex indices)
    out_dir/semantics/landmarks26_donor.json     (donor vertex indices and positions)
    out_dir/synth.json                           where each artifact is, counts, timings
    out_dir/options.json

The directory is built aside and swapped in whole (:func:`femtools.stage.run_stage`); the same
options give the same data.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np

from ..atomic import write_json
from ..errors import OptionsError
from ..landmarks import Landmarks, write_landmarks
from ..options import opt
from ..stage import StageResult, run_stage
from .artifacts import RECORDED, SYNTH_FILES, SYNTH_JSON

__all__ = ["SynthOptions", "SynthResult", "preset_options", "synthesize", "PRESETS"]

STEPS = ("template", "identities", "expressions", "write_facewarehouse", "donor", "write_donor")


@dataclass(frozen=True, kw_only=True)
class SynthOptions:
    """Options of the synthetic-data stage (``femtools synth``)."""

    seed: int = opt(0, "Random seed; the same seed writes the same data.", min=0)
    n_identities: int = opt(150, "Number of synthetic testers (FaceWarehouse has 150).", min=2, max=5000)
    n_expressions: int = opt(47, "Expressions per tester, 1..47 (0 is neutral; FaceWarehouse has 47).", min=1, max=47)
    template_vertices: int = opt(11_510, "Approximate vertex count of the FaceWarehouse-layout template.", min=1000, max=1_000_000)
    donor_vertices: int = opt(50_000, "Approximate vertex count of the BFM-layout donor mesh.", min=2000, max=1_000_000)
    n_shape_components: int = opt(15, "Shape principal components of the donor model.", min=1, max=40)
    n_albedo_components: int = opt(40, "Albedo principal components of the donor model (at least 20).", min=20, max=199)
    objs: Literal["neutral", "all", "none"] = opt(
        "neutral", "Which OBJ files to write next to shape.bs: neutral only, all expressions, or none.")

    def __post_init__(self):
        checks = [
            (self.n_identities >= 2, f"n_identities must be at least 2, got {self.n_identities}"),
            (1 <= self.n_expressions <= 47, f"n_expressions must be in 1..47, got {self.n_expressions}"),
            (self.template_vertices >= 1000, f"template_vertices must be at least 1000, got {self.template_vertices}"),
            (self.donor_vertices >= 2000, f"donor_vertices must be at least 2000, got {self.donor_vertices}"),
            (1 <= self.n_shape_components <= 40,
             f"n_shape_components must be in 1..40, got {self.n_shape_components}"),
            (20 <= self.n_albedo_components <= 199,
             f"n_albedo_components must be in 20..199, got {self.n_albedo_components}"),
            (self.objs in ("neutral", "all", "none"), f"objs must be neutral, all or none, got {self.objs!r}"),
        ]
        for ok, msg in checks:
            if not ok:
                raise OptionsError(msg)


#: Named option sets: ``default`` (the FaceWarehouse sizes) and ``small`` (tests, demos).
PRESETS = {
    "default": {},
    "small": {"n_identities": 20, "n_expressions": 10, "template_vertices": 3000,
              "donor_vertices": 8000, "n_albedo_components": 20, "n_shape_components": 8},
}


def preset_options(name: str = "default", **overrides) -> SynthOptions:
    """The options of preset ``name`` (see :data:`PRESETS`), with ``overrides`` applied."""
    try:
        values = dict(PRESETS[name])
    except KeyError:
        raise OptionsError(f"unknown synth preset {name!r}; choose one of {sorted(PRESETS)}") from None
    values.update(overrides)
    return SynthOptions(**values)


@dataclass(frozen=True)
class SynthResult(StageResult):
    """What :func:`synthesize` wrote (``out_dir``, ``seconds``, ``warnings`` from :class:`~femtools.stage.StageResult`).

    Attributes
    ----------
    paths : dict of str -> Path
        Keys of :data:`SYNTH_FILES`: ``facewarehouse``, ``donor``, ``landmarks_model``,
        ``landmarks_donor``, ``synth``, ``options``.
    n_identities, n_expressions, n_template_vertices, n_donor_vertices : int
    options : SynthOptions
    """

    paths: dict
    n_identities: int
    n_expressions: int
    n_template_vertices: int
    n_donor_vertices: int
    options: SynthOptions

    def summary(self) -> dict:
        return {"identities": self.n_identities, "expressions": self.n_expressions,
                "template_vertices": self.n_template_vertices, "donor_vertices": self.n_donor_vertices}


def _landmarks(vertices, positions, mesh, n) -> Landmarks:
    from .semantics import LANDMARKS

    return Landmarks(names=tuple(l[0] for l in LANDMARKS), groups=tuple(l[1] for l in LANDMARKS),
                     vertices=vertices, positions=positions, mesh=mesh, n_vertices=n)


def sample_identity_surfaces(template, options: SynthOptions):
    """Identity vectors ``(I, P)`` and the neutral faces ``(I, n, 3) float64`` mm on ``template``."""
    from .identity import identity_surface, sample_identities

    Z = sample_identities(np.random.default_rng([options.seed, 1]), options.n_identities)
    return Z, np.stack([identity_surface(template.theta, template.phi, z) for z in Z])


def apply_expressions(template, V0: np.ndarray, options: SynthOptions) -> np.ndarray:
    """The tensor ``(I, E, n, 3) float32`` mm: every neutral face through the expression rig."""
    from .expressions import ExpressionRig

    # each person's expressiveness (mouth, jaw, eyes, brows): log-normal, about +-20 %
    gains = np.exp(0.2 * np.random.default_rng([options.seed, 5]).standard_normal((len(V0), 4)))
    return ExpressionRig(template).apply(V0, range(options.n_expressions), gains=gains)


def generate_tensor(options: SynthOptions):
    """The template, identity vectors ``(I, P)`` and tensor ``(I, E, n, 3) float32`` mm."""
    from .template import build_template

    template = build_template(options.template_vertices)
    Z, V0 = sample_identity_surfaces(template, options)
    return template, Z, apply_expressions(template, V0, options)


def build_donor(options: SynthOptions):
    """The donor mesh and its :class:`femtools.datasets.bfm.DonorModel` (mm, RGB in [0, 1])."""
    from ..datasets.bfm import DonorModel
    from .albedo import albedo_mean, albedo_pca
    from .donor import donor_mesh, shape_pca
    from .identity import sample_identities
    from .semantics import SEGMENT_NAMES

    mesh = donor_mesh(options.donor_vertices, options.seed)
    z_donor = sample_identities(np.random.default_rng([options.seed, 2]), 1)[0]
    mean, basis, std = shape_pca(mesh, z_donor, options.n_shape_components,
                                 np.random.default_rng([options.seed, 3]))
    tex_basis, tex_std = albedo_pca(mesh.canonical, options.n_albedo_components,
                                    np.random.default_rng([options.seed, 4]))
    donor = DonorModel(
        shape_mean=mean, shape_basis=basis, shape_std=std,
        tex_mean=albedo_mean(mesh.canonical), tex_basis=tex_basis, tex_std=tex_std,
        F=mesh.F, segments=mesh.segments, segment_names=SEGMENT_NAMES,
        source={"format": "femtools-synth", "seed": options.seed},
    )
    return mesh, z_donor, donor


def synthesize(out_dir: str | os.PathLike, options: SynthOptions | None = None,
               progress: Callable[..., None] | None = None) -> SynthResult:
    """Generate the synthetic datasets and write them to ``out_dir`` (replaced whole).

    Parameters
    ----------
    out_dir : str or PathLike
        Created or replaced; a non-empty directory that is not a synth output is refused.
    options : SynthOptions, optional
        Default: ``SynthOptions()`` (150 x 47, 11.5K-vertex template, 50K-vertex donor).
    progress : callable, optional
        Called as ``progress(done, total, label)`` after each of the 6 steps.
    """
    from ..datasets.bfm2009 import write_bfm2009
    from ..datasets.facewarehouse import write_facewarehouse
    from .template import build_template

    with run_stage("synth", out_dir, options, SynthOptions, marker=SYNTH_JSON, what="synth output", steps=STEPS,
                   progress=progress) as run:
        options, tmp = run.options, run.tmp
        with run.step("template"):
            template = build_template(options.template_vertices)
        with run.step("identities"):
            _Z, V0 = sample_identity_surfaces(template, options)
        with run.step("expressions"):
            tensor = apply_expressions(template, V0, options)
        with run.step("write_facewarehouse"):
            write_facewarehouse(tmp / SYNTH_FILES["facewarehouse"], tensor, template.quads, template.uv,
                                template.quads, objs=options.objs)
            del tensor, V0  # the default tensor is 1 GB: free it before the donor is built
        with run.step("donor"):
            mesh, _zd, donor = build_donor(options)
        with run.step("write_donor"):
            for key in ("donor", "landmarks_model"):
                (tmp / SYNTH_FILES[key]).parent.mkdir(parents=True, exist_ok=True)
            write_bfm2009(tmp / SYNTH_FILES["donor"], donor)
            write_landmarks(tmp / SYNTH_FILES["landmarks_model"], _landmarks(
                template.landmarks, None, "synthetic FaceWarehouse template", template.n_vertices))
            write_landmarks(tmp / SYNTH_FILES["landmarks_donor"], _landmarks(
                mesh.landmarks, donor.shape_mean[mesh.landmarks], "synthetic BFM 2009 donor", mesh.n_vertices))
        write_json(tmp / SYNTH_JSON, {
            "stage": "synth", **{k: run.record(run.final(SYNTH_FILES[k])) for k in RECORDED},
            "n_identities": options.n_identities, "n_expressions": options.n_expressions,
            "template": {"generator": "femtools.synth.template.build_template",
                         "requested_vertices": options.template_vertices, "n_vertices": template.n_vertices,
                         "n_quads": int(len(template.quads))},
            "n_donor_vertices": mesh.n_vertices, "seed": options.seed, "seconds": dict(run.seconds)})
    return SynthResult(out_dir=run.out_dir, seconds=run.seconds, warnings=tuple(run.warnings),
                       paths={k: run.final(f) for k, f in SYNTH_FILES.items()}, n_identities=options.n_identities,
                       n_expressions=options.n_expressions, n_template_vertices=template.n_vertices,
                       n_donor_vertices=mesh.n_vertices, options=options)
