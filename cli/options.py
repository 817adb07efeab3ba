"""Click options generated from a stage's options dataclass, one option per (flattened) field.

The mapping is mechanical (:func:`femtools.options.flat_fields`), so the CLI can never drift from
the library: a field added to a stage's options, or to a step's options nested in it, appears on
its command with the same name, default and help. Values are parsed by the same
:func:`femtools.options.coerce` that ``femtools build --set`` uses.
"""

from __future__ import annotations

import typing
from typing import Any, Callable, Literal, get_args, get_origin

import click

from femtools.options import build_options, flat_fields, replace_flat, type_name


def flag_name(flat: str) -> str:
    """``dense_max_distance_mm`` -> ``--dense-max-distance-mm``."""
    return "--" + flat.replace("_", "-")


def _shown(default: Any) -> Any:
    if isinstance(default, tuple):
        return ",".join(str(x) for x in default)
    return default


def dataclass_options(cls: type, *, exclude: tuple[str, ...] = ()) -> Callable:
    """Decorate a click command with one ``--option`` per flat field of ``cls``.

    Field ``foo_bar`` becomes ``--foo-bar`` (booleans ``--foo-bar/--no-foo-bar``, choices a
    ``click.Choice``); the help text is the field's ``metadata["help"]``; the default is the
    dataclass default. Other values are taken as text and parsed by :func:`make_options`.
    """
    fields = [f for f in flat_fields(cls) if f.name not in exclude]

    def decorator(f: Callable) -> Callable:
        for field in reversed(fields):
            tp = field.type
            if get_origin(tp) in (typing.Union,):
                tp = next(a for a in get_args(tp) if a is not type(None))
            flag = flag_name(field.name)
            if tp is bool:
                f = click.option(f"{flag}/--no-{flag[2:]}", field.name, default=field.default, show_default=True,
                                 help=field.help)(f)
            elif get_origin(tp) is Literal:
                f = click.option(flag, field.name, type=click.Choice([str(a) for a in get_args(tp)]),
                                 default=str(field.default), show_default=True, help=field.help)(f)
            else:
                f = click.option(flag, field.name, type=str, metavar=type_name(tp), default=_shown(field.default),
                                 show_default=True, help=field.help)(f)
        return f

    return decorator


def make_options(cls: type, kwargs: dict[str, Any], *, base: Any = None) -> Any:
    """Build ``cls`` from the parsed CLI values, popping them from ``kwargs``.

    With ``base`` (a preset), only the options the user typed replace its values.

    Raises
    ------
    femtools.errors.OptionsError
        Naming the flag and the value (``--dense-max-distance-mm: 'abc' is not a number``).
    """
    names = {f.name for f in flat_fields(cls)}
    values = {k: kwargs.pop(k) for k in list(kwargs) if k in names}
    if base is None:
        return build_options(cls, values, where=flag_name)
    ctx = click.get_current_context()
    out = base
    for k, v in values.items():
        if ctx.get_parameter_source(k) is not click.core.ParameterSource.DEFAULT:
            out = replace_flat(out, k, v, where=flag_name(k))
    return out
