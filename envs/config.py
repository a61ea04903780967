"""Strict construction of frozen dataclasses from plain dicts (JSON/TOML documents).

Domain files are written by hand, so every unknown key and every bad value must be an
error that names the field by its dotted path (``furniture.mix.chiar``) — free-form
nested dicts let typos through silently. Field rules live in ``dataclasses.field``
metadata: ``min``/``max`` bounds, ``choices`` and ``keys`` (allowed keys of a dict field).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from typing import Any


class ConfigError(ValueError, KeyError):
    """Bad user input — an unknown key or name, a value out of range, an unreadable input file —
    with a one-line message naming the value and the valid choices.

    The project's one error type for what a user typed or wrote: the CLI prints it as one line
    (exit 2), while any other exception is a bug and keeps its traceback. It is a ``ValueError``
    (a bad value) and a ``KeyError`` (an unknown name), so callers may catch either.
    """

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if len(self.args) == 1 else super(KeyError, self).__str__()


def from_dict(cls: type, data: Any, path: str = "") -> Any:
    """Build dataclass ``cls`` from ``data``, validating keys, types and bounds recursively."""
    if not isinstance(data, dict):
        raise ConfigError(f"{path or cls.__name__}: expected a table/object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f"{path}." if path else ""
        raise ConfigError(f"unknown key '{where}{unknown[0]}'; valid keys here: {', '.join(sorted(fields))}")
    kwargs = {}
    for name, value in data.items():
        fpath = f"{path}.{name}" if path else name
        kwargs[name] = _convert(hints[name], value, fpath, fields[name].metadata)
    try:
        return cls(**kwargs)
    except TypeError as exc:  # a required field is missing
        raise ConfigError(f"{path or cls.__name__}: {exc}") from None


def to_dict(obj: Any) -> Any:
    """Inverse of :func:`from_dict`: plain dicts/lists of a (nested) dataclass."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def check_bounds(obj: Any, path: str = "") -> None:
    """Enforce the field types and the ``min``/``max`` and ``choices`` field metadata of a
    dataclass built directly in Python (:func:`from_dict` enforces them for documents); a bad
    value names its field.

    The one validation mechanism of the project's configs: rules live in the field metadata,
    and a violation is a :class:`ConfigError`. Fields typed ``int``, ``float``, ``bool`` or
    ``str`` (optionally ``| None``) must hold that type, and numbers must be finite; so must the
    items of a ``tuple[...]`` field (``min``/``max`` bound each item of a fixed-length tuple,
    ``items`` those of a ``tuple[X, ...]``, as in documents). ``choices`` may be a zero-argument
    callable (a registry's current names); on a ``tuple[str, ...]`` field it applies to every
    item. A field holding a dataclass is checked in turn (its errors name ``field.subfield``);
    ``path`` prefixes the names in messages.
    """
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        name = f"{path}.{f.name}" if path else f.name
        tp, optional = _plain(hints.get(f.name))
        if v is None and optional:
            continue
        if dataclasses.is_dataclass(v) and type(v) in (tp, *typing.get_args(tp)):  # a nested config
            check_bounds(v, name)
            continue
        if typing.get_origin(tp) is tuple:
            _check_tuple(tp, v, name, f.metadata)
            continue
        _check_scalar(tp, v, name, f.metadata)
        choices = f.metadata.get("choices")
        if choices and isinstance(v, str):
            _check_choice(v, name, choices)


def _check_scalar(tp: Any, v: Any, name: str, meta: typing.Mapping) -> None:
    """Type, finiteness and bounds of one value of a field typed ``tp`` (other types pass)."""
    if tp is bool and not isinstance(v, bool):
        raise ConfigError(f"{name} = {v!r} must be true or false")
    if tp is int and (isinstance(v, bool) or not isinstance(v, int)):
        raise ConfigError(f"{name} = {v!r} must be an integer")
    if tp is float and (isinstance(v, bool) or not isinstance(v, (int, float))):
        raise ConfigError(f"{name} = {v!r} must be a number")
    if tp is str and not isinstance(v, str):
        raise ConfigError(f"{name} = {v!r} must be a string")
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        if not math.isfinite(v):
            raise ConfigError(f"{name} = {v!r} must be a finite number")
        _check_bounds(v, name, meta)


def _check_tuple(tp: Any, v: Any, name: str, meta: typing.Mapping) -> None:
    """A ``tuple[...]`` field: its length, and each item as :func:`_check_scalar` checks it."""
    args = typing.get_args(tp)
    if not isinstance(v, (tuple, list)):
        raise ConfigError(f"{name} = {v!r} must be a list/tuple")
    choices = meta.get("choices")
    if len(args) == 2 and args[1] is Ellipsis:
        if meta.get("nonempty") and not v:
            raise ConfigError(f"{name} must not be empty")
        item_meta = meta.get("items", {})
        for i, item in enumerate(v):
            _check_scalar(args[0], item, f"{name}[{i}]", item_meta)
            if choices and isinstance(item, str):
                _check_choice(item, name, choices)
        return
    if len(v) != len(args):
        raise ConfigError(f"{name} = {tuple(v)!r} must have {len(args)} values")
    for i, (a, item) in enumerate(zip(args, v)):
        _check_scalar(a, item, f"{name}[{i}]", meta)
    if meta.get("range") and v[0] > v[1]:
        raise ConfigError(f"{name} = {list(v)!r}: low end is above high end")


def _check_choice(value: str, name: str, choices: Any) -> None:
    choices = tuple(choices()) if callable(choices) else choices
    if value not in choices:
        raise ConfigError(f"{name} = {value!r} is not one of: {', '.join(map(str, choices))}")


def _plain(tp: Any) -> tuple[Any, bool]:
    """``(X, True)`` for ``X | None``, ``(X, False)`` for ``X``."""
    args = typing.get_args(tp)
    if type(None) in args and len(args) == 2:
        return next(a for a in args if a is not type(None)), True
    return tp, False


@functools.cache
def _hints(cls: type) -> dict:
    return typing.get_type_hints(cls)


def _check_bounds(value: float, path: str, meta: typing.Mapping) -> None:
    lo, hi = meta.get("min"), meta.get("max")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        bound = (
            f"in [{lo}, {hi}]"
            if lo is not None and hi is not None
            else f"at least {lo}"
            if lo is not None
            else f"at most {hi}"
        )
        raise ConfigError(f"{path} = {value!r} must be {bound}")


def _convert(tp: Any, value: Any, path: str, meta: typing.Mapping) -> Any:
    inner, optional = _plain(tp)
    if optional:
        return None if value is None else _convert(inner, value, path, meta)
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path} = {value!r} must be true or false")
        return value
    if tp in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path} = {value!r} must be a number")
        if tp is int and int(value) != value:
            raise ConfigError(f"{path} = {value!r} must be an integer")
        value = tp(value)
        if not math.isfinite(value):
            raise ConfigError(f"{path} = {value!r} must be a finite number")
        _check_bounds(value, path, meta)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path} = {value!r} must be a string")
        choices = meta.get("choices")
        choices = tuple(choices()) if callable(choices) else choices
        if choices and value not in choices:
            raise ConfigError(f"{path} = {value!r} is not one of: {', '.join(choices)}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path} = {value!r} must be a list")
        if len(args) == 2 and args[1] is Ellipsis:
            if meta.get("nonempty") and not value:
                raise ConfigError(f"{path} must not be empty")
            item_meta = meta.get("items", {})
            return tuple(_convert(args[0], v, f"{path}[{i}]", item_meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{path} = {value!r} must have {len(args)} values")
        out = tuple(_convert(a, v, f"{path}[{i}]", meta) for i, (a, v) in enumerate(zip(args, value)))
        if meta.get("range") and out[0] > out[1]:
            raise ConfigError(f"{path} = {list(value)!r}: low end is above high end")
        return out
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{path} must be a table/object")
        allowed = meta.get("keys")
        out = {}
        for k, v in value.items():
            if allowed and k not in allowed:
                raise ConfigError(f"unknown key '{path}.{k}'; valid keys here: {', '.join(allowed)}")
            out[k] = _convert(args[1], v, f"{path}.{k}", meta.get("values", {}))
        if meta.get("nonempty") and not out:
            raise ConfigError(f"{path} must not be empty")
        return out
    raise TypeError(f"unsupported config type {tp!r} at {path}")  # a bug in a dataclass, not user input


def from_record(cls: type, data: Any, path: str = "") -> Any:
    """Build dataclass ``cls`` from a record a program wrote (a dataset manifest): the keys ``cls``
    names are checked as :func:`from_dict` checks them (types, bounds, choices, required keys),
    and the keys it does not name are skipped.

    A person's document must not carry unknown keys, since a typo would pass silently; a record
    is written by some version of the program, and a reader must read what other versions wrote,
    so its unknown keys are theirs, not mistakes. Fields typed as a dataclass, a
    ``tuple[X, ...]`` of one or a ``dict[str, X]`` of one are built the same way, and messages
    name the field by its path (``shards[2].count``) in a line of bounded length.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{path or cls.__name__} must be an object, got {_json_kind(data)}")
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    required = [
        n
        for n, f in fields.items()
        if f.init and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    missing = [n for n in required if n not in data]
    if missing:
        raise ConfigError(f"{path + ': ' if path else ''}missing required key '{missing[0]}'")
    kwargs = {}
    for name, f in fields.items():
        if name in data and f.init:
            kwargs[name] = _record_value(hints[name], data[name], f"{path}.{name}" if path else name, f.metadata)
    try:
        return cls(**kwargs)
    except ConfigError as exc:  # a cross-field check of cls: name where in the record it failed
        if not path:
            raise
        message = str(exc)
        first = message.split(" ", 1)[0].split("[", 1)[0]
        raise ConfigError(f"{path}{'.' if first in fields else ': '}{message}") from None


def _record_value(tp: Any, value: Any, path: str, meta: typing.Mapping) -> Any:
    """One field of :func:`from_record`: records and collections of records recursively, any
    other value as :func:`from_dict` converts it."""
    inner, optional = _plain(tp)
    if optional and value is None:
        return None
    if dataclasses.is_dataclass(inner):
        return from_record(inner, value, path)
    origin, args = typing.get_origin(inner), typing.get_args(inner)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis and dataclasses.is_dataclass(args[0]):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path} must be a list, got {_json_kind(value)}")
        if meta.get("nonempty") and not value:
            raise ConfigError(f"{path} must not be empty")
        return tuple(from_record(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
    if origin is dict and dataclasses.is_dataclass(args[1]):
        if not isinstance(value, dict):
            raise ConfigError(f"{path} must be an object, got {_json_kind(value)}")
        return {k: from_record(args[1], v, f"{path}.{k}") for k, v in value.items()}
    if isinstance(value, (dict, list)) and origin not in (tuple, dict):
        # A container where a plain value belongs: name its kind, not its (maybe long) contents.
        raise ConfigError(f"{path} must be a single value, got {_json_kind(value)}")
    if isinstance(value, float) and not math.isfinite(value):  # JSON's NaN and Infinity
        raise ConfigError(f"{path} = {value!r} must be a finite number")
    return _convert(tp, value, path, meta)


def _json_kind(value: Any) -> str:
    """What a JSON value is, in a few words (``a list``, ``the string 'eight'``)."""
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, (list, tuple)):
        return "a list"
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    text = repr(value)
    text = text if len(text) <= 40 else text[:37] + "..."
    return f"the string {text}" if isinstance(value, str) else f"the number {text}"
