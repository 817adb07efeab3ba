"""Click options generated from a stage's frozen options dataclass, one option per field.

Keeping the mapping mechanical means the CLI can never drift from the library: a field added
to a stage's options appears on its command with the same name, type, default and help.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Callable, Literal, get_args, get_origin, get_type_hints

import click

from femtools.errors import OptionsError


class _TupleParam(click.ParamType):
    """A comma-separated list (``5,10,20``) parsed into a tuple of ``item``."""

    def __init__(self, item: type):
        self.item = item
        self.name = f"{item.__name__},..."

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None):
        if isinstance(value, tuple):
            return value
        try:
            parts = [p for p in str(value).replace(" ", "").split(",") if p]
            return tuple(self.item(p) for p in parts)
        except ValueError:
            self.fail(f"{value!r} is not a comma-separated list of {self.item.__name__}", param, ctx)


def _click_type(tp: Any) -> tuple[Any, bool]:
    """Map a field annotation to ``(click type, is_flag)``."""
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return _click_type(args[0])
    if origin is Literal:
        return click.Choice([str(a) for a in get_args(tp)]), False
    if origin is tuple:
        args = get_args(tp)
        return _TupleParam(args[0]), False
    if tp is bool:
        return bool, True
    if tp in (int, float, str):
        return tp, False
    raise TypeError(f"options field type {tp!r} has no CLI mapping")


def dataclass_options(cls: type, *, exclude: tuple[str, ...] = ()) -> Callable:
    """Decorate a click command with one ``--option`` per field of ``cls``.

    Field ``foo_bar`` becomes ``--foo-bar`` (booleans ``--foo-bar/--no-foo-bar``); the help text
    is the field's ``metadata["help"]``; the default is the dataclass default.
    """
    hints = get_type_hints(cls)

    def decorator(f: Callable) -> Callable:
        for field in reversed(dataclasses.fields(cls)):
            if field.name in exclude:
                continue
            ctype, is_flag = _click_type(hints[field.name])
            flag = "--" + field.name.replace("_", "-")
            default = field.default
            if default is dataclasses.MISSING and field.default_factory is not dataclasses.MISSING:
                default = field.default_factory()
            if isinstance(default, tuple):
                default = ",".join(str(x) for x in default)
            help_text = field.metadata.get("help", "")
            if is_flag:
                no = "--no-" + field.name.replace("_", "-")
                f = click.option(f"{flag}/{no}", field.name, default=default, show_default=True, help=help_text)(f)
            else:
                f = click.option(flag, field.name, type=ctype, default=default, show_default=True, help=help_text)(f)
        return f

    return decorator


def make_options(cls: type, kwargs: dict[str, Any]) -> Any:
    """Build ``cls`` from the parsed CLI values (popping them from ``kwargs``)."""
    names = {f.name for f in dataclasses.fields(cls)}
    values = {k: kwargs.pop(k) for k in list(kwargs) if k in names}
    hints = get_type_hints(cls)
    for k, v in values.items():
        if get_origin(hints[k]) is Literal and v is not None:
            # click.Choice hands back strings; restore ints for Literal[1, 2, ...] fields
            for a in get_args(hints[k]):
                if str(a) == str(v):
                    values[k] = a
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise OptionsError(str(exc)) from exc
