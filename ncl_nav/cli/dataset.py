"""``ncl-nav dataset generate|preview|info|verify|export-bag``."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

from envs.config import ConfigError, check_bounds
from ncl_nav.cli.flags import from_args
from ncl_nav.cli.output import add_command, add_common, emit
from ncl_nav.experiments.bags import BagExportRun, export_bag_run, export_lines
from ncl_nav.experiments.datasets import (
    GenerateRun,
    dataset_info,
    dataset_verify,
    generate_dataset,
    generate_lines,
)


@dataclass(frozen=True, kw_only=True)
class PreviewRun:
    """``ncl-nav dataset preview``: a PNG grid of RGB | label overlay | lidar polar plot."""

    dir: str = field(metadata={"positional": True, "help": "dataset directory"})
    out: str = field(default="preview.png", metadata={"help": "output PNG"})
    rows: int = field(default=6, metadata={"min": 1, "help": "number of frames"})

    def __post_init__(self):
        check_bounds(self)


def cmd_generate(args: argparse.Namespace) -> None:
    s = generate_dataset(from_args(GenerateRun, args))
    emit(args, s, generate_lines(s))


def cmd_preview(args: argparse.Namespace) -> None:
    from envs.render import preview_dataset

    run = from_args(PreviewRun, args)
    result = preview_dataset(run.dir, run.out, rows=run.rows)
    emit(args, {"command": "dataset preview", **result}, [f"wrote {result['out']} ({result['rows']} rows)"])


def cmd_info(args: argparse.Namespace) -> None:
    info = dataset_info(args.dir)
    emit(args, {k: v for k, v in info.items() if k != "lines"}, info["lines"])


def cmd_verify(args: argparse.Namespace) -> None:
    result = dataset_verify(args.dir)
    emit(args, {k: v for k, v in result.items() if k != "lines"}, result["lines"])
    if not result["ok"]:  # exit 2, naming each damaged shard
        bad = result["bad_shards"]
        raise ConfigError(
            f"{len(bad)} of {result['shards']} shards in {args.dir} are damaged ({', '.join(bad)}); rerun the "
            "`ncl-nav dataset generate` (or `bag import`) that wrote it to rebuild them"
        )


def cmd_export_bag(args: argparse.Namespace) -> None:
    s = export_bag_run(from_args(BagExportRun, args))
    # The per-frame ground truth is for tests and scripts calling the library, not for the terminal.
    emit(args, {k: v for k, v in s.items() if k != "true_scan_offsets"}, export_lines(s))


def add_parsers(sub) -> None:
    """``dataset ...`` on the top-level subparsers."""
    ds = sub.add_parser("dataset", help="generate, inspect and preview labelled RGB + lidar datasets")
    ds_sub = ds.add_subparsers(dest="action", required=True, metavar="ACTION")
    for name, cls, func, text in (
        ("generate", GenerateRun, cmd_generate, "drive robots through buildings and record shards"),
        ("preview", PreviewRun, cmd_preview, "write a PNG grid: RGB | label overlay | lidar polar plot"),
        ("export-bag", BagExportRun, cmd_export_bag, "write a dataset as a ROS 1 / ROS 2 bag"),
    ):
        add_command(ds_sub, name, cls, func, text)
    for name, func, text in (
        ("info", cmd_info, "summarise a dataset's manifest and check its shards"),
        ("verify", cmd_verify, "read every shard and check it against the manifest (exit 2 naming damaged ones)"),
    ):
        p = ds_sub.add_parser(name, help=text, description=text)
        p.add_argument("dir", help="dataset directory")
        add_common(p)
        p.set_defaults(func=func)
