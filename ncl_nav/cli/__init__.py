"""The ``ncl-nav`` command line: a thin skin over :mod:`ncl_nav.experiments`.

Every command is parse → config dataclass (its flags generated from the dataclass's fields,
:mod:`ncl_nav.cli.flags`) → one library call → print. Subcommands each have ``--help``; long
work shows a progress bar on stderr; ``--json`` prints a machine-readable summary as the
last line of stdout (``{"error": ...}`` when it fails). Bad user input (:class:`~envs.config.ConfigError`, a missing or
unreadable file) exits with status 2 and a one-line message; anything else is a bug and
keeps its traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from collections.abc import Callable, Sequence

from envs.config import ConfigError


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line, like the project's own (exit 2)."""

    def error(self, message: str):
        self.exit(2, f"ncl-nav: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for docs and tests)."""
    from ncl_nav.cli import bag, dataset, domains, fss, nav, real

    parser = Parser(
        prog="ncl-nav", description="NCL few-shot traversability segmentation and indoor navigation benchmark."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    dataset.add_parsers(sub)
    domains.add_parsers(sub)
    bag.add_parsers(sub)
    nav.add_parsers(sub)
    fss.add_parsers(sub)
    real.add_parsers(sub)
    return parser


def _stdout_gone() -> bool:
    """Whether stdout's reader went away (``ncl-nav domains | head``): not an error of ours. The
    write end of a pipe whose reader closed polls as an error (POSIX); then stdout is pointed at the
    null device, so the interpreter's final flush does not fail again."""
    import select

    try:
        fd = sys.stdout.fileno()
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        gone = any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))
    except (OSError, ValueError, AttributeError):  # no descriptor, or no poll here: not provably ours
        return False
    if gone:
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), fd)
    return gone


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ncl-nav`` console script; returns the exit status."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse already printed the usage line and the error (or the help)
        return int(exc.code or 0)
    func: Callable[[argparse.Namespace], None] = args.func
    try:
        func(args)
    except BrokenPipeError:
        if not _stdout_gone():
            raise  # another pipe (a worker's, a subprocess's): a failure to report, with its traceback
        return 0
    except (ConfigError, OSError) as exc:
        print(f"ncl-nav: error: {exc}", file=sys.stderr)
        if getattr(args, "json", False):
            # A script reading the last line of stdout gets the error too, not a stale line.
            print(json.dumps({"error": str(exc)}))
        return 2
    except KeyboardInterrupt as exc:
        # Dataset generation and sweeps resume where they stopped; other commands start again.
        from ncl_nav.experiments.workers import Terminated  # loaded already if a sweep raised it

        terminated = isinstance(exc, Terminated)
        print(f"ncl-nav: {'terminated' if terminated else 'interrupted'}", file=sys.stderr)
        return 143 if terminated else 130  # 128 + the signal's number, as a shell reports it
    return 0
