"""The ``synth`` stage's artifact contract: its file names and :func:`read_synth`.

The pipeline (which feeds the synthetic dataset, donor and landmark files to the later stages)
and the semantics stage (which regenerates the synthetic template) read a synth output only
through :func:`read_synth`, so the layout below is named here alone::

    FaceWarehouse/Tester_<k>/Blendshape/{shape.bs, shape_0.obj, ...}
    BFM/01_MorphableModel.mat
    semantics/landmarks26_model.json     (template vertex indices)
    semantics/landmarks26_donor.json     (donor vertex indices and positions)
    synth.json                           the record: where each artifact is, counts, timings
    options.json                         provenance (the options regenerate the data)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ..atomic import read_json
from ..errors import InputError, OptionsError

__all__ = ["SYNTH_FILES", "SYNTH_JSON", "SynthOutput", "read_synth", "synthetic_template", "find_synth_output"]

#: artifact name -> path inside a synth output
SYNTH_FILES = {
    "facewarehouse": "FaceWarehouse",
    "donor": "BFM/01_MorphableModel.mat",
    "landmarks_model": "semantics/landmarks26_model.json",
    "landmarks_donor": "semantics/landmarks26_donor.json",
    "synth": "synth.json",
    "options": "options.json",
}
#: the record every synth output has (the stage's marker)
SYNTH_JSON = SYNTH_FILES["synth"]
#: the artifacts ``synth.json`` records the location of
RECORDED = ("facewarehouse", "donor", "landmarks_model", "landmarks_donor")


@dataclass(frozen=True, eq=False)
class SynthOutput:
    """A ``femtools synth`` output as read back by :func:`read_synth`.

    Attributes
    ----------
    directory : Path
    facewarehouse : Path
        FaceWarehouse-layout dataset root (``Tester_<k>`` folders).
    donor : Path
        The BFM 2009-layout donor (``.mat``).
    landmarks_model, landmarks_donor : Path
        The 26 landmarks on the template and on the donor (``docs/landmarks.md``).
    options : SynthOptions
        The options the data were generated with (they regenerate it exactly).
    n_template_vertices : int or None
        Vertex count of the template (None for outputs written before ``synth.json``).
    record : Path
        The file this was read from (``synth.json``, or ``options.json`` of an older output),
        for messages about the output as a whole.
    meta : dict
        ``synth.json`` (empty for an older output).
    """

    directory: Path
    facewarehouse: Path
    donor: Path
    landmarks_model: Path
    landmarks_donor: Path
    options: object
    n_template_vertices: int | None
    record: Path
    meta: dict

    def template(self):
        """The synthetic template the dataset was generated on (:class:`femtools.synth.template.Template`).

        Regenerated from the recorded options (deterministic and quick: BENCHMARKS.md, "one-off
        measurements").

        Raises
        ------
        InputError
            Naming :attr:`record` when the regenerated template does not have the recorded
            vertex count (the output was made by a different femtools).
        """
        from .template import build_template

        template = build_template(self.options.template_vertices)
        if self.n_template_vertices is not None and template.n_vertices != self.n_template_vertices:
            raise InputError(self.record, f"records a {self.n_template_vertices}-vertex template but its options "
                                          f"regenerate {template.n_vertices} vertices: made by another femtools")
        return template


def _options(path: Path, doc) -> object:
    from ..options import build_options
    from .stage import SynthOptions

    if not isinstance(doc, dict) or doc.get("stage") != "synth" or not isinstance(doc.get("options"), dict):
        raise InputError(path, "not the options.json of a `femtools synth` run")
    try:
        return build_options(SynthOptions, doc["options"])
    except OptionsError as exc:
        raise InputError(path, f"options do not regenerate the data ({exc})") from None


def read_synth(directory: str | os.PathLike) -> SynthOutput:
    """Read and validate a ``femtools synth`` output.

    An output written before ``synth.json`` existed (the same layout, with a synth
    ``options.json``) is read too.

    Raises
    ------
    InputError
        Naming the folder when it does not exist or is not a synth output, or the file that is
        missing or bad.
    """
    from ..stage import resolve_recorded

    d = Path(directory)
    if not d.is_dir():
        raise InputError(d, "synth directory does not exist: run `femtools synth` first")
    record, opts_p = d / SYNTH_JSON, d / SYNTH_FILES["options"]
    if not record.is_file() and not opts_p.is_file():
        raise InputError(d, f"not a synth output (no {SYNTH_JSON}): run `femtools synth` first")
    if not opts_p.is_file():
        raise InputError(opts_p, "missing: the options that generated this synth output")
    options = _options(opts_p, read_json(opts_p))
    meta: dict = {}
    if record.is_file():
        meta = read_json(record)
        if not isinstance(meta, dict) or not all(isinstance(meta.get(k), str) for k in RECORDED):
            raise InputError(record, f"does not record the synth artifacts ({', '.join(RECORDED)})")
        paths = {k: resolve_recorded(d, meta[k]) for k in RECORDED}
    else:
        record = opts_p
        paths = {k: d / SYNTH_FILES[k] for k in RECORDED}
    if not paths["facewarehouse"].is_dir():
        raise InputError(paths["facewarehouse"], "missing: the synthetic FaceWarehouse dataset")
    for k in RECORDED[1:]:
        if not paths[k].is_file():
            raise InputError(paths[k], f"missing: the synthetic {k.replace('_', ' ')} file")
    n_tv = meta.get("template", {}).get("n_vertices") if isinstance(meta.get("template"), dict) else None
    return SynthOutput(directory=d, **paths, options=options,
                       n_template_vertices=int(n_tv) if isinstance(n_tv, int) else None, record=record, meta=meta)


def synthetic_template(directory: str | os.PathLike):
    """The synthetic template of a ``femtools synth`` output (``read_synth(directory).template()``)."""
    return read_synth(directory).template()


def find_synth_output(donor_path: str | os.PathLike) -> SynthOutput | None:
    """The synth output whose donor ``donor_path`` is, or None when it is not one's."""
    p = Path(donor_path).resolve()
    for parent in list(p.parents)[:3]:
        if (parent / SYNTH_JSON).is_file() or (parent / SYNTH_FILES["options"]).is_file():
            try:
                out = read_synth(parent)
            except InputError:
                continue
            if out.donor.resolve() == p:
                return out
    return None
