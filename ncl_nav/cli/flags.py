"""Command-line flags generated from config dataclasses: the dataclass is the CLI surface.

Each field becomes ``--field-name`` with the field's default, its type's parser and the
``help``/``choices`` of its metadata, so a default lives once, in the dataclass (CleanRL's
habit, without a dependency). Field metadata understood here:

* ``help`` — the help text (the default is appended);
* ``choices`` — a tuple, or a zero-argument callable returning one (a registry's names);
* ``flag`` — the flag's spelling when it is not ``--field-name`` (``--episodes`` for
  ``episodes_per_domain``); ``positional`` — an argument without dashes;
* ``cli`` — ``False`` keeps a field off the command line;
* ``nested`` — for a dataclass-typed field: ``{"prefix": "pretrain-", "only": (...),
  "flags": {"steps": "--steps"}}`` flattens its fields into this parser.

Values are parsed into the field's type (``tuple[int, ...]`` from ``1,5``, ``tuple[int, int]``
from ``160x120``), and the config's own ``__post_init__`` validates them, so a bad value
gets the same one-line :class:`~envs.config.ConfigError` from Python and from the shell.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from typing import Any

from envs.config import ConfigError, check_bounds

_MISSING = dataclasses.MISSING


def _default(f: dataclasses.Field) -> Any:
    if f.default is not _MISSING:
        return f.default
    if f.default_factory is not _MISSING:
        return f.default_factory()
    return _MISSING


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return (rest[0] if len(rest) == 1 else str), True
    return tp, False


def parser_for(tp: Any, name: str):
    """The string → value parser of a field type (an argparse ``type``)."""
    tp, optional = _unwrap_optional(tp)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        item = args[0]

        def parse_list(text: str):
            try:
                return tuple(item(x.strip()) for x in text.split(",") if x.strip())
            except ValueError:
                raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of {item.__name__}") from None

        return parse_list
    if origin is tuple:  # fixed length, e.g. a resolution 160x120 or a pair 1,2

        def parse_tuple(text: str):
            parts = text.replace("x", ",").split(",")
            try:
                if len(parts) != len(args):
                    raise ValueError
                return tuple(a(p.strip()) for a, p in zip(args, parts))
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"{text!r} must be {len(args)} values, e.g. {'x'.join(['160', '120'][: len(args)])}"
                ) from None

        return parse_tuple
    if tp in (int, float, str):
        if optional:
            return lambda text: None if text.lower() in ("none", "") else tp(text)
        return tp
    raise TypeError(f"field {name!r} has a type the CLI cannot parse: {tp!r}")  # a bug in a config class


def _format_default(value: Any, tp: Any) -> str:
    if isinstance(value, tuple):
        fixed = typing.get_origin(tp) is tuple and Ellipsis not in typing.get_args(tp)
        return ("x" if fixed else ",").join(map(str, value))  # a fixed pair reads as 160x120
    return str(value)


def add_flags(
    parser: argparse.ArgumentParser, cls: type, dest: str = "", nested: dict | None = None, base: Any = None
) -> None:
    """Add one flag per field of dataclass ``cls``, recursing into dataclass-typed fields.

    ``nested`` is the ``nested`` metadata of the field that holds ``cls`` (module docstring):
    ``prefix``, ``only``, ``flags`` and ``help`` for its fields, ``sub`` for theirs. ``base`` is
    the holding field's default instance, whose values are the defaults (a ``default_factory``
    may differ from the class's own defaults).
    """
    nested = nested or {}
    prefix, only, flags = nested.get("prefix", ""), nested.get("only"), nested.get("flags")
    hints = typing.get_type_hints(cls)
    plain = _plain_instance(cls) if base is not None else None
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if meta.get("cli") is False or (only is not None and f.name not in only):
            continue
        key = f"{dest}.{f.name}" if dest else f.name
        tp = hints[f.name]
        default = _default(f)
        if base is not None and plain is not None and getattr(base, f.name) != getattr(plain, f.name):
            default = getattr(base, f.name)  # the holding field's factory set this one
        if dataclasses.is_dataclass(tp):
            sub = default if dataclasses.is_dataclass(default) else None
            add_flags(parser, tp, key, nested.get("sub", {}).get(f.name) or meta.get("nested"), sub)
            continue
        choices = meta.get("choices")
        if callable(choices):
            choices = tuple(choices())
        text = nested.get("help", {}).get(f.name) or meta.get("help", "")
        if callable(text):
            text = text()
        if tp is bool:
            # A default-on feature gets ``--no-<name>`` to turn it off.
            name = ("no-" if default else "") + (prefix + f.name).replace("_", "-")
            spelled = (flags or {}).get(f.name) or meta.get("flag") or "--" + name
            parser.add_argument(
                spelled, dest=key, action="store_false" if default else "store_true", default=bool(default), help=text
            )
            continue
        _flag_names(parser)[key] = f.name
        kwargs: dict[str, Any] = {"type": parser_for(tp, f.name), "help": text, "metavar": f.name.upper()}
        if choices and typing.get_origin(tp) is not tuple:  # a list's items are checked by its config
            kwargs["choices"] = choices
            kwargs["metavar"] = "{" + ",".join(map(str, choices)) + "}"
        if meta.get("positional"):
            if "nargs" in meta:  # one word per item: parse each as the tuple's item type
                kwargs.update(nargs=meta["nargs"], type=typing.get_args(tp)[0])
            parser.add_argument(key, **kwargs)
            continue
        spelled = (flags or {}).get(f.name) or meta.get("flag") or "--" + (prefix + f.name).replace("_", "-")
        if default is _MISSING:
            kwargs["required"] = True
        else:
            kwargs["default"] = default
            if default is not None and default != ():  # None and () mean "see the help text"
                kwargs["help"] = f"{text} (default: {_format_default(default, tp)})".strip()
        _flag_names(parser)[key] = spelled
        parser.add_argument(spelled, dest=key, **kwargs)


def _plain_instance(cls: type) -> Any:
    """``cls()`` — to tell a factory's own values from the class defaults (a field a config resolves
    in ``__post_init__``, as a preset name to its config, keeps its declared default) — or None."""
    try:
        return cls()
    except TypeError:  # required fields
        return None


def _flag_names(parser: argparse.ArgumentParser) -> dict[str, str]:
    """dest → how the user spells it (a flag, or a positional's name), kept on the parser's defaults
    so :func:`from_args` can name the flag a config rejected."""
    names = parser.get_default("flag_names")
    if names is None:
        names = {}
        parser.set_defaults(flag_names=names)
    return names


def _name_the_flag(message: str, args: argparse.Namespace, dest: str) -> str:
    """Prefix a config's error with the flag and value the user typed (``--shots 0: ...``)."""
    names = getattr(args, "flag_names", None) or {}
    for key, spelled in names.items():
        if not key.startswith(dest) or spelled in message:
            continue
        field = key.rsplit(".", 1)[-1]
        if any(f"{field}{c}" in message for c in (" =", " (", "[")) or message.startswith(f"{field} "):
            value = getattr(args, key)
            shown = ",".join(map(str, value)) if isinstance(value, (tuple, list)) else value
            return f"{spelled} {shown}: {message}"
    return message


def from_args(cls: type, args: argparse.Namespace) -> Any:
    """Build ``cls`` from the flags :func:`add_flags` added (fields left off the CLI keep their
    defaults). The config validates itself, and :func:`~envs.config.check_bounds` checks every
    field's type and bounds once more (a config that forgets to still rejects ``--workers 0``);
    what either rejects becomes a one-line :class:`~envs.config.ConfigError` naming the flag."""
    try:
        config = _build(cls, args, "")
        check_bounds(config)
        return config
    except ConfigError as exc:  # a config rejected a value typed on the command line
        raise ConfigError(_name_the_flag(str(exc), args, "")) from None


def _build(cls: type, args: argparse.Namespace, dest: str, base: Any = None) -> Any:
    """``cls`` from the flags under ``dest``; fields without a flag keep ``base``'s values (the
    holding field's default instance) or the class defaults."""
    hints = typing.get_type_hints(cls)
    values = vars(args)
    kwargs = {}
    for f in dataclasses.fields(cls):
        key = f"{dest}.{f.name}" if dest else f.name
        if f.metadata.get("cli") is False:
            # No flag of its own, so a namespace entry of that name is someone else's: the
            # subcommand's name sits in ``args.command``, which ``TrainRun.command`` must not take.
            continue
        if dataclasses.is_dataclass(hints[f.name]):
            sub = getattr(base, f.name) if base is not None else _default(f)
            kwargs[f.name] = _build(hints[f.name], args, key, sub if dataclasses.is_dataclass(sub) else None)
        elif key in values:
            value = values[key]
            if isinstance(value, list):  # nargs="+"
                value = tuple(value)
            kwargs[f.name] = value
    return dataclasses.replace(base, **kwargs) if base is not None else cls(**kwargs)


def flag_defaults(parser: argparse.ArgumentParser) -> dict[str, Any]:
    """dest → default of every optional flag (tests compare them with the dataclasses')."""
    return {a.dest: a.default for a in parser._actions if a.option_strings and not a.required and a.dest != "help"}


__all__ = ["ConfigError", "add_flags", "flag_defaults", "from_args", "parser_for"]
