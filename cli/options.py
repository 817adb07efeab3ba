"""Click options generated from a stage's options dataclass, one option per (flattened) field.

The mapping is mechanical (:func:`femtools.options.flat_fields`), so the CLI can never drift from
the library: a field added to a stage's options, or to a step's options nested in it, appears on
its command with the same name, default and help. Values are parsed by the same
:func:`femtools.options.coerce` that ``femtools build --set`` uses.

A command with many options (``fit``, ``track``) shows only its everyday ones as flags
(``dataclass_options(cls, flags=...)``); :func:`set_options` gives it the rest:
``--set NAME=VALUE`` (the flat names of ``options.json`` and of batch manifests),
``--show-options`` (the resolved options as JSON) and ``--help-options`` (every option with its
help). Such a command is an :class:`OptionsCommand`: a flag it does not have is one line saying
how to set that option with ``--set``, exit 2.
"""

from __future__ import annotations

import difflib
import json
import textwrap
import typing
from typing import Any, Callable, Literal, get_args, get_origin

import click

from femtools.errors import OptionsError
from femtools.options import build_options, flat_fields, options_summary, replace_flat, type_name

#: Flags spelt shorter than their flat name: the name the field's users know the option by.
SHORT_FLAGS = {"terms_contour_mode": "--contour-mode"}


def flag_name(flat: str) -> str:
    """``dense_max_distance_mm`` -> ``--dense-max-distance-mm`` (or its :data:`SHORT_FLAGS` spelling)."""
    return SHORT_FLAGS.get(flat) or "--" + flat.replace("_", "-")


def _shown(default: Any) -> Any:
    if isinstance(default, tuple):
        return ",".join(str(x) for x in default)
    return default


def dataclass_options(cls: type, *, flags: tuple[str, ...] | None = None, exclude: tuple[str, ...] = ()) -> Callable:
    """Decorate a click command with one ``--option`` per flat field of ``cls``.

    Field ``foo_bar`` becomes ``--foo-bar`` (booleans ``--foo-bar/--no-foo-bar``, choices a
    ``click.Choice``); the help text is the field's ``metadata["help"]``; the default is the
    dataclass default. Other values are taken as text and parsed by :func:`make_options`.

    Parameters
    ----------
    cls : options dataclass type
    flags : tuple of str, optional
        The flat names shown as flags, in this order (None: every field, in declaration order);
        the others are set with :func:`set_options`' ``--set``.
    exclude : tuple of str
        Flat names left out.

    Raises
    ------
    KeyError
        A name of ``flags`` that ``cls`` does not have (when the command module is imported).
    """
    by_name = {f.name: f for f in flat_fields(cls)}
    if flags is not None:
        missing = [n for n in flags if n not in by_name]
        if missing:
            raise KeyError(f"{cls.__name__} has no option {', '.join(missing)}")
    fields = [by_name[n] for n in (flags if flags is not None else by_name) if n not in exclude]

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


def make_options(cls: type, kwargs: dict[str, Any], *, base: Any = None, overrides: tuple[str, ...] = ()) -> Any:
    """Build ``cls`` from the parsed CLI values, popping them from ``kwargs``.

    With ``base`` (a preset), only the options the user typed replace its values. ``overrides``
    are the ``--set NAME=VALUE`` items of :func:`set_options`, applied over the flags.

    Raises
    ------
    femtools.errors.OptionsError
        Naming the flag and the value (``--dense-max-distance-mm: 'abc' is not a number``), or
        the ``--set`` item (an unknown name with the nearest one, a value that does not parse).
    """
    names = {f.name for f in flat_fields(cls)}
    values = {k: kwargs.pop(k) for k in list(kwargs) if k in names}
    where = {k: flag_name(k) for k in names}
    if overrides:
        ctx = click.get_current_context()
        for name, (value, item) in parse_set(cls, overrides).items():
            if name in values and ctx.get_parameter_source(name) is not click.core.ParameterSource.DEFAULT:
                raise OptionsError(f"--set {item}: {name} is also given by its flag; give it once")
            values[name], where[name] = value, f"--set {item}"
    if base is None:
        return build_options(cls, values, where=where.__getitem__)
    ctx = click.get_current_context()
    out = base
    for k, v in values.items():
        if where[k].startswith("--set") or ctx.get_parameter_source(k) is not click.core.ParameterSource.DEFAULT:
            out = replace_flat(out, k, v, where=where[k])
    return out


def parse_set(cls: type, items: tuple[str, ...]) -> dict[str, tuple[str, str]]:
    """``--set NAME=VALUE`` items as ``{flat name: (value text, item)}``, names checked.

    ``NAME`` is a flat option name of ``cls`` (``terms_depth_loss``; ``-`` is read as ``_``).

    Raises
    ------
    femtools.errors.OptionsError
        One line naming the item: no ``=``, an unknown name (with the nearest one), a name twice.
    """
    names = [f.name for f in flat_fields(cls)]
    out: dict[str, tuple[str, str]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        name = key.strip().replace("-", "_")
        if not sep or not name:
            raise OptionsError(f"--set {item}: expected NAME=VALUE, NAME a flat option name (--help-options lists them)")
        if name not in names:
            near = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
            hint = f"did you mean {near[0]!r}? " if near else ""
            raise OptionsError(f"--set {item}: there is no option {name!r}; {hint}(--help-options lists them)")
        if name in out:
            raise OptionsError(f"--set {item}: {name} is set twice")
        out[name] = (value.strip(), item)
    return out


# ------------------------------------------------------------------------- --set and its listings
class OneLineUsageError(click.UsageError):
    """A usage error shown as one ``femtools: error:`` line (exit 2), like the library's errors."""

    def show(self, file: typing.IO | None = None) -> None:
        click.echo(f"femtools: error: {self.format_message()}", err=True, file=file)


class OptionsCommand(click.Command):
    """A command whose options beyond its flags are set with ``--set`` (:func:`set_options`).

    A flag it does not have is refused in one line naming the ``--set`` that sets that option
    (``--terms-depth-loss-scale-mm 2`` -> ``--set terms_depth_loss_scale_mm=2``), as scripts
    written before the flags were cut down would otherwise meet click's usage screen.
    """

    def __init__(self, *args, options_class: type, **kwargs):
        super().__init__(*args, **kwargs)
        self.options_class = options_class

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        given = list(args)  # the parser consumes args
        try:
            return super().parse_args(ctx, args)
        except click.NoSuchOption as exc:
            raise OneLineUsageError(self._unknown_flag(exc.option_name, given), ctx) from None

    def _unknown_flag(self, flag: str, args: list[str]) -> str:
        fields = {f.name: f for f in flat_fields(self.options_class)}
        name = flag.lstrip("-").split("=", 1)[0].replace("-", "_")
        negated = name.startswith("no_") and name[3:] in fields and fields[name[3:]].type is bool
        base = name[3:] if negated else name
        cmd = f"femtools {self.name}"
        if base in fields:
            value = "false" if negated else "true" if fields[base].type is bool else _value_after(flag, args)
            return (f"{cmd} has no flag {flag}: give that option as --set {base}={value} "
                    f"({cmd} --help-options lists every option)")
        flags = [o for p in self.params for o in getattr(p, "opts", []) + getattr(p, "secondary_opts", [])
                 if o.startswith("--")]
        # the nearest flag, or the nearest option that is set with --set (spelt as its flag would be)
        spelling = {o: o for o in flags} | {flag_name(n): f"--set {n}=VALUE" for n in fields if flag_name(n) not in flags}
        near = difflib.get_close_matches(flag, list(spelling), n=1, cutoff=0.6)
        hint = f"; did you mean {spelling[near[0]]}?" if near else ""
        return f"{cmd} has no option {flag}{hint} (other options: --set NAME=VALUE; {cmd} --help-options lists them)"


def _value_after(flag: str, args: list[str]) -> str:
    """The value the user gave an unknown flag (``--x 2`` or ``--x=2``), else ``VALUE``."""
    for i, a in enumerate(args):
        if a.startswith(flag + "="):
            return a.split("=", 1)[1]
        if a == flag and i + 1 < len(args) and not args[i + 1].startswith("--"):
            return args[i + 1]
    return "VALUE"


def set_options(cls: type, *, flags: tuple[str, ...]) -> Callable:
    """Decorate an :class:`OptionsCommand` with ``--set``, ``--show-options`` and ``--help-options``.

    The command receives ``overrides`` (the ``--set`` items, for :func:`make_options`) and
    ``show_options`` (print :func:`options_json` of the resolved options and return).
    ``--help-options`` prints :func:`options_help` and exits, like ``--help``.
    """
    n_other = len(flat_fields(cls)) - len(flags)

    def show_help(ctx: click.Context, _param: click.Parameter, value: bool) -> None:
        if value and not ctx.resilient_parsing:
            click.echo(options_help(cls, flags, command=ctx.command_path))
            ctx.exit(0)

    def decorator(f: Callable) -> Callable:
        f = click.option("--help-options", is_flag=True, expose_value=False, is_eager=True, callback=show_help,
                         help="List every option (flat name, type, default, help) and exit.")(f)
        f = click.option("--show-options", is_flag=True,
                         help="Print the resolved options (flags and --set applied, checked) as JSON and exit; "
                              "the arguments are not needed.")(f)
        f = click.option("--set", "overrides", multiple=True, metavar="NAME=VALUE",
                         help=f"Set one of the {n_other} options that are not flags, by the flat name of "
                              "options.json and batch manifests, e.g. --set terms_depth_loss=cauchy (repeatable; "
                              "lists comma-separated, booleans true/false).")(f)
        return f

    return decorator


def options_json(options: Any) -> str:
    """The options as ``--show-options`` prints them: flat name -> value, as in ``options.json``."""
    items = [f"  {json.dumps(k)}: {json.dumps(v, default=str)}" for k, v in options_summary(options).items()]
    return "{\n" + ",\n".join(items) + "\n}"


def stage_options(cls: type, kwargs: dict[str, Any], overrides: tuple[str, ...], *, show: bool, out_dir: Any,
                  usage: str) -> Any:
    """The options of a stage command (:func:`make_options`), or None when ``--show-options`` printed
    them (the command then returns); without an output folder the command is refused with ``usage``."""
    options = make_options(cls, kwargs, overrides=overrides)
    if show:
        click.echo(options_json(options))
        return None
    if out_dir is None:
        raise OneLineUsageError(usage)
    return options


def options_help(cls: type, flags: tuple[str, ...], *, command: str) -> str:
    """Every option of ``cls``: its flat name and default, type and range, flag if any, and help."""
    lines = [f"Options of {command} (flat names, as --set NAME=VALUE, options.json and batch manifests take them):", ""]
    for f in flat_fields(cls):
        kind = type_name(f.type) + (f", {f.range}" if f.range else "")
        flag = f"; flag {flag_name(f.name)}" if f.name in flags else ""
        default = str(f.default).lower() if isinstance(f.default, bool) else _shown(f.default)
        lines.append(f"{f.name}={default}  [{kind}{flag}]")
        lines += textwrap.wrap(f.help, width=96, initial_indent="    ", subsequent_indent="    ", break_on_hyphens=False)
    return "\n".join(lines)


# ------------------------------------------------------------------------- the camera of fit and track
def camera_options(f: Callable) -> Callable:
    """Decorate ``fit`` / ``track`` with ``--intrinsics``, ``--fx``, ``--fy``, ``--cx``, ``--cy``; the
    command receives ``camera`` (a :class:`femtools.rgbd.camera_options.CameraOverride` or None)."""
    import functools
    from pathlib import Path

    @functools.wraps(f)
    def wrapper(*args, intrinsics=None, fx=None, fy=None, cx=None, cy=None, **kwargs):
        from femtools.rgbd.camera_options import CameraOverride

        ov = CameraOverride(intrinsics=intrinsics, fx=fx, fy=fy, cx=cx, cy=cy)
        return f(*args, camera=ov if ov else None, **kwargs)

    # --fy, --cx and --cy are left out of --help (fit's everyday flags are capped) and named by --fx's help
    helps = {"fx": "Focal length of the colour image, px of the image as read; --fy, --cx, --cy (px) set the others, "
                   "fy = fx unless given (default: from --intrinsics or the source).",
             "fy": "Vertical focal length, px (default: --fx).",
             "cx": "Principal point's column, px.", "cy": "Principal point's row, px."}
    for name in ("cy", "cx", "fy", "fx"):
        wrapper = click.option(f"--{name}", type=float, default=None, metavar="PX", help=helps[name],
                               hidden=name != "fx")(wrapper)
    return click.option("--intrinsics", type=click.Path(path_type=Path, dir_okay=False), default=None,
                        help="Colour camera, Open3D PinholeCameraIntrinsic JSON, scaled to images of the same aspect "
                             "(default: the source's; a photo's from EXIF, else a 28 mm equivalent view).")(wrapper)
