"""``ncl-nav domains [list|validate|show]``: the built-in domains, and checks of a user's own files."""

from __future__ import annotations

import argparse

from envs.config import ConfigError
from ncl_nav.cli.flags import from_args
from ncl_nav.cli.output import add_command, add_common, emit
from ncl_nav.experiments.domain_files import (
    DomainShowRun,
    DomainValidateRun,
    list_domains,
    show_domains,
    validate_domain_files,
)


def cmd_list(args: argparse.Namespace) -> None:
    listing = list_domains()
    emit(args, {k: v for k, v in listing.items() if k != "lines"}, listing["lines"])


def cmd_validate(args: argparse.Namespace) -> None:
    result = validate_domain_files(from_args(DomainValidateRun, args))
    emit(args, {k: v for k, v in result.items() if k != "lines"}, result["lines"])
    if result["invalid"]:  # exit 2, after every file's line
        bad = [r["file"] for r in result["files"] if not r["ok"]]
        raise ConfigError(f"{len(bad)} of {len(result['files'])} domain files are invalid ({', '.join(bad)})")


def cmd_show(args: argparse.Namespace) -> None:
    result = show_domains(from_args(DomainShowRun, args))
    emit(args, {k: v for k, v in result.items() if k != "lines"}, result["lines"])


def add_parsers(sub) -> None:
    """``domains`` on the top-level subparsers; bare ``ncl-nav domains`` lists, as it always has."""
    text = "list the built-in building domains; validate or show domain files"
    dom = sub.add_parser("domains", help=text, description=f"{text} (without an ACTION: list)")
    add_common(dom)
    dom.set_defaults(func=cmd_list)
    dom_sub = dom.add_subparsers(dest="action", metavar="ACTION")
    p = dom_sub.add_parser("list", help="list the built-in domains and groups", description="list the built-in domains")
    add_common(p)
    p.set_defaults(func=cmd_list)
    add_command(dom_sub, "validate", DomainValidateRun, cmd_validate, "check domain files and build a building of each")
    add_command(dom_sub, "show", DomainShowRun, cmd_show, "print a domain with extends and defaults resolved")
