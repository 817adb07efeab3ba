"""The one convention of stage options, and the one way text becomes an option value.

Stage options are frozen, keyword-only dataclasses whose every field carries its help text
(:func:`opt`). A field may itself be an options dataclass (a step's options nested in its stage's:
``RegisterOptions(dense=DenseFitOptions(...))``). Both front ends see the same flat view of
them (:func:`flat_fields`): the nested field ``dense.max_distance_mm`` is ``dense_max_distance_mm``
on the command line (``--dense-max-distance-mm``) and in ``femtools build --set
register.dense_max_distance_mm=2.5``, and both turn text into values through :func:`coerce`.

Value syntax (the same everywhere): numbers as Python writes them (``2.5``, ``1e-3``); booleans
``true/false``, ``yes/no``, ``on/off``, ``1/0``; lists comma-separated without brackets
(``levels=8000,4000,2000``; an empty list is the empty string); choices by their name.

Value ranges: a numeric field declares the values it accepts (``opt(0, "seed", min=0)``, a
:class:`Range` in its metadata; for a list, each item). :func:`check_value` enforces it, with
the rule that a float option is never NaN or infinite, where text becomes a value
(:func:`build_options`, :func:`replace_flat`: the CLI, ``--set`` and batch jobs), so a value out
of range is one :class:`~femtools.errors.OptionsError` naming the option, before any work.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Callable, Literal, get_args, get_origin, get_type_hints

from .errors import OptionsError

__all__ = ["opt", "Range", "FLOAT_LIMIT", "FlatField", "flat_fields", "coerce", "check_value", "check_fields", "check_options",
           "build_options", "replace_flat", "type_name", "options_summary"]


@dataclass(frozen=True)
class Range:
    """The values a numeric option accepts: bounds inclusive (``min``, ``max``) or not (``gt``, ``lt``).

    Floats must also be finite, whatever the bounds (NaN passes every ``<`` test, so it is named),
    and a float bound left open is :data:`FLOAT_LIMIT`: a sigma of 1e308 overflows when squared
    (``femtools fit --terms-depth-sigma-mm 1e308`` was an OverflowError traceback).
    """

    min: float | None = None
    max: float | None = None
    gt: float | None = None
    lt: float | None = None

    def __str__(self) -> str:
        lo = (f"[{self.min:g}" if self.min is not None else f"({self.gt:g}" if self.gt is not None else None)
        hi = (f"{self.max:g}]" if self.max is not None else f"{self.lt:g})" if self.lt is not None else None)
        if lo and hi:
            return f"in {lo}, {hi}"
        if lo:
            return (">= " if lo[0] == "[" else "> ") + lo[1:]
        if hi:
            return ("<= " if hi[-1] == "]" else "< ") + hi[:-1]
        return "any number"

    def for_floats(self) -> Range:
        """This range with the open ends of a float option closed at -/+ :data:`FLOAT_LIMIT`."""
        lo = {} if self.min is not None or self.gt is not None else {"min": -FLOAT_LIMIT}
        hi = {} if self.max is not None or self.lt is not None else {"max": FLOAT_LIMIT}
        return dataclasses.replace(self, **lo, **hi)

    def problem(self, x: Any) -> str | None:
        """Why ``x`` is refused (``"must be >= 0"``), or None."""
        r = self.for_floats() if isinstance(x, float) else self
        if isinstance(x, float) and not math.isfinite(x):
            return f"must be a finite number {r}"
        if ((r.min is not None and not x >= r.min) or (r.max is not None and not x <= r.max)
                or (r.gt is not None and not x > r.gt) or (r.lt is not None and not x < r.lt)):
            return f"must be {r}"
        return None


#: The magnitude a float option may not exceed unless its range says otherwise (no option needs more,
#: and squares and reciprocals of it stay far from float overflow).
FLOAT_LIMIT = 1e12


def opt(default: Any, help_text: str, *, min: float | None = None, max: float | None = None,
        gt: float | None = None, lt: float | None = None) -> Any:
    """A dataclass field with ``default``, the CLI help ``help_text`` and its valid range.

    ``min`` / ``max`` are inclusive bounds, ``gt`` / ``lt`` exclusive ones (of each item of a
    list); they are stored as a :class:`Range` under ``metadata["range"]`` and checked by
    :func:`check_value`. A nested options dataclass as ``default`` becomes a ``default_factory`` of
    that value (dataclass defaults must not be shared mutable objects; frozen ones are safe but
    dataclasses refuses them by type, so the factory returns the same frozen value).
    """
    meta: dict = {"help": help_text}
    if (min, max, gt, lt) != (None, None, None, None):
        meta["range"] = Range(min=min, max=max, gt=gt, lt=lt)
    if dataclasses.is_dataclass(default) and not isinstance(default, type):
        return field(default_factory=lambda d=default: d, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class FlatField:
    """One leaf option of a (possibly nested) options dataclass.

    Attributes
    ----------
    name : str
        Flat name: the path joined with ``_`` (``dense_max_distance_mm``).
    path : tuple of str
        Attribute path from the top options (``("dense", "max_distance_mm")``).
    type : type annotation
    default : Any
    help : str
    range : Range or None
        The declared range of a numeric option (``opt(..., min=0)``).
    """

    name: str
    path: tuple
    type: Any
    default: Any
    help: str
    range: Range | None = None


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise TypeError(f"option {f.name!r} has no default")


def flat_fields(cls: type, *, _prefix: tuple = ()) -> list[FlatField]:
    """Every leaf option of ``cls`` in declaration order, nested dataclasses expanded."""
    hints = get_type_hints(cls)
    out: list[FlatField] = []
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            sub = flat_fields(tp, _prefix=_prefix + (f.name,))
            # the nested dataclass's own defaults may be overridden by the parent's default value
            parent_default = _default(f)
            for s in sub:
                value = parent_default
                for part in s.path[len(_prefix) + 1:]:
                    value = getattr(value, part)
                out.append(dataclasses.replace(s, default=value))
            continue
        out.append(FlatField("_".join(_prefix + (f.name,)), _prefix + (f.name,), tp, _default(f),
                             f.metadata.get("help", ""), f.metadata.get("range")))
    return out


def _strip_optional(tp: Any) -> Any:
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def type_name(tp: Any) -> str:
    """How a value of ``tp`` is written, for help and messages (``NUMBER,...``)."""
    tp = _strip_optional(tp)
    origin = get_origin(tp)
    if origin is Literal:
        return "|".join(str(a) for a in get_args(tp))
    if origin is tuple:
        return f"{type_name(get_args(tp)[0])},..."
    return {bool: "true|false", int: "INTEGER", float: "NUMBER", str: "TEXT"}.get(tp, str(tp))


def coerce(tp: Any, text: Any, where: str) -> Any:
    """Turn ``text`` (the user's spelling) into a value of type ``tp``.

    Parameters
    ----------
    tp : type annotation
        ``int``, ``float``, ``str``, ``bool``, ``Literal[...]``, ``tuple[X, ...]`` or Optional of these.
    text : str (or an already typed value, returned checked)
    where : str
        The user's name of the option (``--set register.dense_max_distance_mm`` or
        ``--dense-max-distance-mm``), for the message.

    Raises
    ------
    OptionsError
        ``"{where}: 'abc' is not a number"``, in plain words.
    """
    tp = _strip_optional(tp)
    origin = get_origin(tp)
    if not isinstance(text, str):
        if origin is tuple and isinstance(text, (tuple, list)):
            return tuple(coerce(get_args(tp)[0], x, where) for x in text)
        if origin is Literal and text in get_args(tp):
            return text
        if tp is float and isinstance(text, (int, float)) and not isinstance(text, bool):
            return float(text)
        if isinstance(tp, type) and isinstance(text, tp):
            return text
        text = str(text)
    s = text.strip()
    if origin is Literal:
        for a in get_args(tp):
            if str(a) == s:
                return a
        raise OptionsError(f"{where}: {text!r} is not one of {', '.join(str(a) for a in get_args(tp))}")
    if origin is tuple:
        item = get_args(tp)[0]
        return tuple(coerce(item, p, where) for p in s.replace(" ", "").split(",") if p)
    if tp is bool:
        low = s.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise OptionsError(f"{where}: {text!r} is not true or false")
    if tp is int:
        try:
            return int(s)
        except ValueError:
            raise OptionsError(f"{where}: {text!r} is not a whole number") from None
    if tp is float:
        try:
            return float(s)
        except ValueError:
            raise OptionsError(f"{where}: {text!r} is not a number") from None
    if tp is str:
        return text
    raise OptionsError(f"{where}: options of type {tp!r} cannot be set from text")


def _show(value: Any) -> str:
    if isinstance(value, tuple):
        return ",".join(_show(x) for x in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def check_value(tp: Any, value: Any, rng: Range | None, name: str, where: str | None = None) -> None:
    """Refuse a numeric option value outside its declared range, or a float that is not finite.

    Parameters
    ----------
    tp : type annotation
        The field's (``float``, ``tuple[int, ...]``; other types are not checked).
    value : the parsed value
    rng : Range or None
        The field's declared range (None: any finite number).
    name : str
        The option's (flat) name.
    where : str, optional
        The user's spelling of it (``--seed``, ``--set synth.seed=-1``), for the message.

    Raises
    ------
    OptionsError
        ``"--seed: seed must be >= 0, got -1"``.
    """
    items = value if isinstance(value, tuple) else (value,)
    for x in items:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            continue
        why = (rng or Range()).problem(x)
        if why:
            what = f"each value of {name}" if isinstance(value, tuple) else name
            prefix = f"{where}: " if where and where != name else ""
            raise OptionsError(f"{prefix}{what} {why}, got {_show(value)}")


@functools.lru_cache(maxsize=None)
def _own_fields(cls: type) -> tuple:
    hints = get_type_hints(cls)
    return tuple((f.name, hints[f.name], f.metadata.get("range")) for f in dataclasses.fields(cls))


def check_fields(options: Any) -> None:
    """:func:`check_value` on each numeric field of one options dataclass (not the nested ones).

    For ``__post_init__``, so that constructing the options in Python checks them as the CLI does.
    """
    for name, tp, rng in _own_fields(type(options)):
        check_value(tp, getattr(options, name), rng, name)


def check_options(options: Any) -> None:
    """:func:`check_value` on every numeric leaf of an options dataclass, nested steps included.

    The stage skeleton calls it on the options a Python caller passes, so a library call refuses
    what the CLI and ``--set`` refuse (a NaN sigma, a negative seed) before any work.
    """
    for f in flat_fields(type(options)):
        value = options
        for part in f.path:
            value = getattr(value, part)
        check_value(f.type, value, f.range, f.name)


def _set_path(obj: Any, path: tuple, value: Any) -> Any:
    if len(path) == 1:
        return dataclasses.replace(obj, **{path[0]: value})
    child = getattr(obj, path[0])
    return dataclasses.replace(obj, **{path[0]: _set_path(child, path[1:], value)})


def _invalid(exc: Exception, flat: FlatField | None, where: str | None) -> OptionsError:
    msg = str(exc)
    if flat is not None and where:
        # step options name their own field (max_distance_mm); say the user's name for it
        leaf = flat.path[-1]
        if leaf in msg and flat.name != leaf:
            msg = msg.replace(leaf, flat.name, 1)
        return OptionsError(f"{where}: {msg}")
    return OptionsError(msg)


def replace_flat(options: Any, flat_name: str, text: Any, *, where: str) -> Any:
    """``options`` with one flat option set from text (validated by the dataclasses).

    Raises
    ------
    OptionsError
        Unknown option, a value that does not parse, or one the options reject; naming ``where``.
    """
    fields = {f.name: f for f in flat_fields(type(options))}
    f = fields.get(flat_name)
    if f is None:
        raise OptionsError(f"{where}: {type(options).__name__} has no option {flat_name!r}; options: "
                           f"{', '.join(fields)}")
    value = coerce(f.type, text, where)
    check_value(f.type, value, f.range, f.name, where)
    try:
        return _set_path(options, f.path, value)
    except (TypeError, ValueError) as exc:  # OptionsError is a ValueError
        raise _invalid(exc, f, where) from None


def build_options(cls: type, values: dict[str, Any], *, where: Callable[[str], str] | None = None) -> Any:
    """``cls`` built from flat values (names of :func:`flat_fields`; missing ones take defaults).

    Every value is parsed first, then each (nested) dataclass is constructed once with all of its
    values, so checks that involve several fields (``PipelineOptions``: both ``--facewarehouse``
    and ``--donor``) see them together.

    Parameters
    ----------
    cls : options dataclass type
    values : dict of flat name -> text or value
    where : callable(flat name) -> str, optional
        The user's spelling of an option, for messages (the CLI passes ``--dense-max-distance-mm``).
    """
    where = where or (lambda n: n)
    fields = {f.name: f for f in flat_fields(cls)}
    parsed: dict[tuple, Any] = {}
    for name, value in values.items():
        f = fields.get(name)
        if f is None:
            raise OptionsError(f"{where(name)}: {cls.__name__} has no option {name!r}; options: {', '.join(fields)}")
        parsed[f.path] = (coerce(f.type, value, where(name)), f)
        check_value(f.type, parsed[f.path][0], f.range, name, where(name))

    def construct(tp: type, prefix: tuple, default: Any) -> Any:
        kwargs = {}
        hints = get_type_hints(tp)
        for fld in dataclasses.fields(tp):
            path = prefix + (fld.name,)
            sub = hints[fld.name]
            if isinstance(sub, type) and dataclasses.is_dataclass(sub):
                if any(k[: len(path)] == path for k in parsed):
                    kwargs[fld.name] = construct(sub, path, getattr(default, fld.name) if default is not None
                                                 else _default(fld))
            elif path in parsed:
                kwargs[fld.name] = parsed[path][0]
        try:
            return dataclasses.replace(default, **kwargs) if default is not None else tp(**kwargs)
        except (TypeError, ValueError) as exc:  # OptionsError is a ValueError
            named = [parsed[k][1] for k in parsed if k[: len(prefix)] == prefix]
            culprit = next((f for f in named if f.path[-1] in str(exc)), named[0] if len(named) == 1 else None)
            raise _invalid(exc, culprit, where(culprit.name) if culprit else None) from None

    return construct(cls, (), None)


def options_summary(options: Any) -> dict:
    """Flat ``{name: value}`` of every leaf option (what ``--show-options`` prints)."""
    out = {}
    for f in flat_fields(type(options)):
        v = options
        for part in f.path:
            v = getattr(v, part)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out

