"""Options of ``femtools build`` and the ``--set stage.field=value`` overrides of stage options."""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass
from typing import Any, Literal, get_args, get_origin, get_type_hints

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
    seed: int = opt(0, "seed of the synthetic default")
    force: bool = opt(False, "rerun every stage even when its inputs and options are unchanged")

    def __post_init__(self):
        if bool(self.facewarehouse) != bool(self.donor):
            raise OptionsError("give both facewarehouse and donor for real data, or neither for the synthetic default")
        if self.donor and not (self.landmarks_model and self.landmarks_donor):
            raise OptionsError("real data need landmarks_model and landmarks_donor files (26 landmarks marked on "
                               "both models, docs/landmarks.md)")

    @property
    def synthetic(self) -> bool:
        return not self.facewarehouse


def _coerce(tp: Any, text: str, where: str) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        return _coerce(args[0], text, where)
    try:
        if origin is Literal:
            for a in get_args(tp):
                if str(a) == text:
                    return a
            raise ValueError(f"expected one of {', '.join(str(a) for a in get_args(tp))}")
        if origin is tuple:
            item = get_args(tp)[0]
            return tuple(item(p) for p in text.replace(" ", "").split(",") if p)
        if tp is bool:
            low = text.lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError("expected true or false")
        return tp(text)
    except ValueError as exc:
        raise OptionsError(f"--set {where}={text}: {exc}") from None


def apply_overrides(defaults: dict[str, Any], overrides: typing.Iterable[str]) -> dict[str, Any]:
    """Stage options with ``stage.field=value`` overrides applied.

    Parameters
    ----------
    defaults : dict of stage name -> options dataclass instance
    overrides : iterable of str
        ``"build-model.id_dims=40"``, ``"register.dense_max_distance_mm=2.5"``,
        ``"decimate.levels=6000,3000"``; stage names as the CLI spells them (``-`` or ``_``).

    Returns
    -------
    dict of stage name -> options dataclass instance (validated by the dataclass)
    """
    out = dict(defaults)
    canon = {k.replace("-", "_"): k for k in defaults}
    for item in overrides:
        key, sep, value = item.partition("=")
        stage, dot, field = key.strip().partition(".")
        if not sep or not dot:
            raise OptionsError(f"--set {item!r}: expected STAGE.FIELD=VALUE")
        name = canon.get(stage.replace("-", "_"))
        if name is None:
            raise OptionsError(f"--set {item!r}: unknown stage {stage!r}; stages: {', '.join(defaults)}")
        cls = type(out[name])
        hints = get_type_hints(cls)
        if field not in hints or field not in {f.name for f in dataclasses.fields(cls)}:
            raise OptionsError(f"--set {item!r}: {name} has no option {field!r}; options: "
                               f"{', '.join(f.name for f in dataclasses.fields(cls))}")
        try:
            out[name] = dataclasses.replace(out[name], **{field: _coerce(hints[field], value.strip(), key)})
        except (TypeError, ValueError) as exc:
            raise OptionsError(f"--set {item!r}: {exc}") from None
    return out
