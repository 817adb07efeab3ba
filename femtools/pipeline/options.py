"""Options of ``femtools build`` and the ``--set stage.field=value`` overrides of stage options."""

from __future__ import annotations

import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from ..errors import OptionsError
from ..options import opt


@dataclass(frozen=True, kw_only=True)
class PipelineOptions:
    """Options of the whole model construction (``femtools build``).

    With no data paths the pipeline writes and uses the synthetic default; with real data both
    ``facewarehouse`` and ``donor`` are needed (and landmark files for the donor).
    """

    facewarehouse: str = opt("", "FaceWarehouse root (Tester_<k> folders); empty: the synthetic default")
    donor: str = opt("", "albedo donor, BFM 2009 .mat or BFM 2017 .h5; empty: the synthetic donor")
    landmarks_model: str = opt("", "landmark file on the model topology (docs/landmarks.md); synthetic: generated")
    landmarks_donor: str = opt("", "landmark file on the donor; synthetic: generated")
    semantics: str = opt("", "user-marked semantics file to import for real data (docs/semantics.md); "
                             "synthetic: generated")
    preset: Literal["default", "small"] = opt("default", "size of the synthetic default (small: 20 x 10, for tests)")
    seed: int = opt(0, "seed of the synthetic default", min=0)
    force: bool = opt(False, "rerun every stage even when its inputs and options are unchanged")

    def __post_init__(self):
        if bool(self.facewarehouse) != bool(self.donor):
            raise OptionsError("give both --facewarehouse and --donor for real data, or neither for the synthetic "
                               "default")
        if self.donor and not (self.landmarks_model and self.landmarks_donor):
            raise OptionsError("real data need --landmarks-model and --landmarks-donor files (26 landmarks marked "
                               "on both models, docs/landmarks.md)")

    @property
    def synthetic(self) -> bool:
        return not self.facewarehouse


#: The command-line flag of each data path (messages name what the user typed).
FLAGS = {"facewarehouse": "--facewarehouse", "donor": "--donor", "landmarks_model": "--landmarks-model",
         "landmarks_donor": "--landmarks-donor", "semantics": "--semantics"}


def check_inputs(options: PipelineOptions) -> None:
    """Check every input path of a build before its first stage runs.

    Raises
    ------
    InputError
        Naming the path and the flag it was given with: missing, a folder where a file is
        expected (or the reverse), or a donor of an unknown format.
    """
    from ..datasets.bfm import DONOR_SUFFIXES
    from ..errors import InputError

    o = options
    if o.facewarehouse:
        p = Path(o.facewarehouse)
        if not p.is_dir():
            raise InputError(p, f"{FLAGS['facewarehouse']}: " + ("is a file, not the FaceWarehouse root folder"
                                                                 if p.exists() else "folder does not exist"))
    for key in ("donor", "landmarks_model", "landmarks_donor", "semantics"):
        value = getattr(o, key)
        if not value:
            continue
        p = Path(value)
        if p.is_dir():
            raise InputError(p, f"{FLAGS[key]}: is a folder; give the file")
        if not p.is_file():
            raise InputError(p, f"{FLAGS[key]}: file does not exist")
        if key == "donor" and p.suffix.lower() not in DONOR_SUFFIXES:
            raise InputError(p, f"{FLAGS[key]}: unknown donor format {p.suffix!r}; expected a BFM 2009 .mat or a "
                                "BFM 2017 .h5")


def apply_overrides(defaults: dict[str, Any], overrides: typing.Iterable[str]) -> dict[str, Any]:
    """Stage options with ``stage.field=value`` overrides applied.

    Parameters
    ----------
    defaults : dict of stage name -> options dataclass instance
    overrides : iterable of str
        ``"build-model.id_dims=40"``, ``"register.dense_max_distance_mm=2.5"``,
        ``"decimate.levels=6000,3000"``; stage names as the CLI spells them (``-`` or ``_``),
        fields as the stage's command spells its options (nested step options flattened:
        ``dense_max_distance_mm``), values in the syntax of :mod:`femtools.options` (lists
        comma-separated without brackets or spaces, booleans true/false).

    Returns
    -------
    dict of stage name -> options dataclass instance (validated by the dataclass)

    Raises
    ------
    OptionsError
        ``--set register.dense_max_distance_mm=abc: 'abc' is not a number``: the user's
        stage, field and value in plain words.
    """
    from ..options import flat_fields, replace_flat

    out = dict(defaults)
    canon = {k.replace("-", "_"): k for k in defaults}
    for item in overrides:
        key, sep, value = item.partition("=")
        stage, dot, name = key.strip().partition(".")
        if not sep or not dot:
            raise OptionsError(f"--set {item}: expected STAGE.FIELD=VALUE (for example "
                               "--set register.dense_max_distance_mm=2.5)")
        stage_name = canon.get(stage.replace("-", "_"))
        if stage_name is None:
            raise OptionsError(f"--set {item}: there is no stage {stage!r}; stages: {', '.join(defaults)}")
        names = [f.name for f in flat_fields(type(out[stage_name]))]
        if name not in names:
            raise OptionsError(f"--set {item}: {stage_name} has no option {name!r}; its options: {', '.join(names)}")
        out[stage_name] = replace_flat(out[stage_name], name, value.strip(), where=f"--set {stage_name}.{name}={value}")
    return out
