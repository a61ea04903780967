"""``ncl-nav bag import``: ROS 1 / ROS 2 bags as an ncl-nav dataset (``dataset export-bag`` writes one)."""

from __future__ import annotations

import argparse

from ncl_nav.cli.flags import from_args
from ncl_nav.cli.output import add_command, emit
from ncl_nav.experiments.bags import BagImportRun, import_bag_run, import_lines


def cmd_import(args: argparse.Namespace) -> None:
    s = import_bag_run(from_args(BagImportRun, args))
    emit(args, s, import_lines(s))


def add_parsers(sub) -> None:
    """``bag ...`` on the top-level subparsers."""
    bag = sub.add_parser("bag", help="import ROS 1 / ROS 2 bags (images + scans) as datasets")
    bag_sub = bag.add_subparsers(dest="action", required=True, metavar="ACTION")
    add_command(bag_sub, "import", BagImportRun, cmd_import, "pair images with scans from bags and write a dataset")
