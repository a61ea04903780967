"""What every command prints: its text lines, then (``--json``) one JSON summary line."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from ncl_nav.cli.flags import add_flags
from ncl_nav.experiments.jsonfiles import strict_json


def add_command(sub, name: str, cls: type, func, text: str) -> argparse.ArgumentParser:
    """A subcommand whose flags are the config dataclass ``cls``'s, running ``func``."""
    p = sub.add_parser(name, help=text, description=description(cls))
    add_flags(p, cls)
    add_common(p)
    p.set_defaults(func=func, config_class=cls)
    return p


def add_common(p: argparse.ArgumentParser) -> None:
    """The flags every command has."""
    p.add_argument("--json", action="store_true", help="print a JSON summary as the last line")


def emit(args: argparse.Namespace, summary: dict, lines: Sequence[str]) -> None:
    """Print ``lines``, then ``summary`` as JSON if ``--json`` was given."""
    for line in lines:
        print(line)
    if getattr(args, "json", False):
        print(strict_json(summary, indent=None, sort_keys=True, default=str))  # no bare NaN for a JSON parser


def description(cls: type) -> str:
    """A command's ``--help`` description: its config dataclass's docstring as plain text."""
    return " ".join((cls.__doc__ or "").replace("``", "").split())
