"""Every command's config dataclass (and every config nested in it) rejects NaN, infinities, wrong
types and values past its declared ``min``/``max`` with a one-line ConfigError, from Python as from
the shell: the dataclass is the CLI surface, so a bound declared in field metadata must hold."""

from __future__ import annotations

import argparse
import dataclasses
import math
import typing

import pytest

from envs.config import ConfigError
from ncl_nav.cli import build_parser, main

# Values for the fields a command requires (dummy paths: no config reads its files when built).
REQUIRED = {"out": "x", "dir": "x", "data": "x", "report": "x", "adapted": "x", "support": (0,), "sources": ("x",)}
REQUIRED_BY_CLASS = {
    "AdaptRun": {"out": "x.safetensors"},
    "Orderings": {"reports": ("x",)},
    "SeedsConfig": {"policies": ("x",)},  # protocol (a) or (b) must be named
}


def _commands() -> dict[str, type]:
    out = {}

    def walk(parser: argparse.ArgumentParser, words: list[str]) -> None:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        for action in subs:
            for name, sp in action.choices.items():
                walk(sp, [*words, name])
        cls = parser.get_default("config_class")
        if cls is not None and not subs:
            out[" ".join(words)] = cls

    walk(build_parser(), [])
    return out


COMMANDS = _commands()


def _base(cls: type):
    kwargs = dict(REQUIRED_BY_CLASS.get(cls.__name__, {}))
    for f in dataclasses.fields(cls):
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            kwargs.setdefault(f.name, REQUIRED.get(f.name))
    return cls(**kwargs)


def _bad_values(tp, meta) -> list:
    """Values a field of type ``tp`` (with ``meta``) must reject."""
    args = typing.get_args(tp)
    if type(None) in args and len(args) == 2:
        tp = next(a for a in args if a is not type(None))
    lo, hi = meta.get("min"), meta.get("max")
    if tp is bool:
        return ["yes", 1]
    if tp is int:
        return [2.5, True, "3"] + ([lo - 1] if lo is not None else []) + ([hi + 1] if hi is not None else [])
    if tp is float:
        bad = [math.nan, math.inf, -math.inf, "x", True]
        return bad + ([lo - 1.0] if lo is not None else []) + ([hi + 1.0] if hi is not None else [])
    if typing.get_origin(tp) is tuple and typing.get_args(tp)[1:] == (Ellipsis,):
        item = typing.get_args(tp)[0]
        return [(math.nan,)] if item is float else [(2.5,)] if item is int else []
    return []


def _fields(cls: type, path: tuple[str, ...] = ()):
    """(dotted path, type, metadata) of every field of ``cls``, nested configs' fields included."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if dataclasses.is_dataclass(hints[f.name]):
            yield from _fields(hints[f.name], (*path, f.name))
        else:
            yield (*path, f.name), hints[f.name], f.metadata


def _cases():
    """(command, field path, bad value) for every numeric/bool field reachable from a command."""
    return [
        pytest.param(command, path, value, id=f"{command}:{'.'.join(path)}={value!r}")
        for command, cls in COMMANDS.items()
        for path, tp, meta in _fields(cls)
        for value in _bad_values(tp, meta)
    ]


def _replace_at(obj, path: tuple[str, ...], value):
    if len(path) == 1:
        return dataclasses.replace(obj, **{path[0]: value})
    return dataclasses.replace(obj, **{path[0]: _replace_at(getattr(obj, path[0]), path[1:], value)})


def test_every_command_is_covered():
    assert len(COMMANDS) >= 20 and all(dataclasses.is_dataclass(c) for c in COMMANDS.values())


@pytest.mark.parametrize("command, path, value", _cases())
def test_bad_numbers_are_config_errors(command, path, value):
    base = _base(COMMANDS[command])
    with pytest.raises(ConfigError) as err:
        _replace_at(base, path, value)
    assert "\n" not in str(err.value) and path[-1] in str(err.value)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["env", "render", "--steps", "-1"], "--steps -1: steps = -1 must be at least 0"),
        (["env", "render", "--seed", "-1"], "--seed -1"),
        (["benchmark", "safety", "--workers", "0"], "--workers 0: workers = 0 must be at least 1"),
        (["fss", "eval", "--lr", "nan"], "--lr nan: lr = nan must be a finite number"),
        (["dataset", "preview", "x", "--rows", "0"], "--rows 0"),
        (["dataset", "generate", "--out", "x", "--workers", "0"], "--workers 0"),
    ],
)
def test_bad_flags_exit_2_with_one_line(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
