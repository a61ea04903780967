"""``ncl-nav fss``: pretrain, evaluate, tabulate and draw the few-shot segmenters."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

from envs.config import check_bounds
from ncl_nav.cli.flags import from_args
from ncl_nav.cli.output import add_command, emit
from ncl_nav.experiments.fss import (
    FssEval,
    FssFigure,
    Orderings,
    PretrainRun,
    check_paper_orderings,
    fss_eval,
    fss_figure,
    load_eval_report,
    pretrain_method,
)
from ncl_nav.experiments.fss_tables import TablesRun, plan_tables, run_tables
from ncl_nav.experiments.real import AdaptRun, adapt_run
from ncl_nav.experiments.realism import RealismRun, realism, realism_markdown


@dataclass(frozen=True, kw_only=True)
class TableRun:
    """``ncl-nav fss table``: print the Markdown tables of a saved fss_eval.json."""

    report: str = field(metadata={"positional": True, "help": "fss_eval.json written by fss eval"})

    def __post_init__(self):
        check_bounds(self)


def cmd_pretrain(args: argparse.Namespace) -> None:
    report = pretrain_method(from_args(PretrainRun, args))
    lines = [
        f"wrote {s['out']} ({s['bytes'] / 1e6:.2f} MB) and its .json provenance: {s['seconds']:.0f} s, "
        f"final loss {s['final_loss']:.4f}, train mIoU {100 * s['final_train_miou']:.2f}, "
        f"params {s['trainable']}/{s['total']}"
        for s in report.get("runs", [report])
    ]
    emit(args, report, lines)


def cmd_eval(args: argparse.Namespace) -> None:
    from ncl.tables import markdown

    run = from_args(FssEval, args)
    report = fss_eval(run)
    emit(
        args, {"command": "fss eval", **report}, [markdown(report), f"\nwrote {run.out}/fss_eval.md and fss_eval.json"]
    )


def cmd_tables(args: argparse.Namespace) -> None:
    run = from_args(TablesRun, args)
    if run.plan:
        plan = plan_tables(run)
        emit(args, {k: v for k, v in plan.items() if k != "lines"}, plan["lines"])
        return
    s = run_tables(run)
    lines = s["markdown"] + [f"\nwrote {', '.join(f'{t}.md/.json' for t in s['tables'])} to {s['out']}"]
    if "figure" in s:
        lines.append(f"wrote {run.figure} (Fig. 5 layout: {', '.join(s['figure_methods'])})")
    emit(args, {k: v for k, v in s.items() if k != "markdown"}, lines)


def cmd_table(args: argparse.Namespace) -> None:
    from ncl.tables import markdown

    run = from_args(TableRun, args)
    text = markdown(load_eval_report(run.report))
    emit(args, {"command": "fss table", "report": run.report, "markdown": text}, [text])


def cmd_figure(args: argparse.Namespace) -> None:
    run = from_args(FssFigure, args)
    result = fss_figure(run)
    emit(args, {"command": "fss figure", **result}, [f"wrote {run.out} ({len(result['frames'])} frames)"])


def cmd_orderings(args: argparse.Namespace) -> None:
    s = check_paper_orderings(from_args(Orderings, args))
    emit(
        args,
        {k: v for k, v in s.items() if k != "markdown"},
        [
            s["markdown"],
            f"\n{s['held']} of {s['total']} claims held on the mean" + (f"; wrote {s['out']}" if s["out"] else ""),
        ],
    )


def cmd_adapt(args: argparse.Namespace) -> None:
    r = adapt_run(from_args(AdaptRun, args))
    emit(
        args,
        r,
        [
            f"adapted {r['method']} to frames {r['support']} in {r['seconds']:.1f} s "
            f"(final loss {r['final_loss'] if r['final_loss'] is None else round(r['final_loss'], 4)}) -> {r['out']}"
        ],
    )


def cmd_realism(args: argparse.Namespace) -> None:
    run = from_args(RealismRun, args)
    r = realism(run)
    emit(args, {k: v for k, v in r.items() if k != "rows"}, [realism_markdown(r), f"wrote {run.out}/realism.md/.json"])


COMMANDS = (
    ("pretrain", PretrainRun, cmd_pretrain, "episodic meta-training on the base domains → safetensors weights"),
    ("eval", FssEval, cmd_eval, "few-shot protocol on novel buildings → paper-layout table + JSON"),
    (
        "tables",
        TablesRun,
        cmd_tables,
        "the paper's tables (main, depth, contrastive, pooling, misregistration, "
        "cross): pretrain what is missing, evaluate, Markdown + JSON beside the paper's numbers",
    ),
    ("table", TableRun, cmd_table, "print the Markdown tables of a saved fss_eval.json"),
    ("adapt", AdaptRun, cmd_adapt, "adapt a segmenter to labelled support frames of a dataset (real or simulated)"),
    ("realism", RealismRun, cmd_realism, "each sensor and label effect alone and all together → realism.md + JSON"),
    ("figure", FssFigure, cmd_figure, "qualitative PNG: RGB | scan | predictions | ground truth"),
    (
        "orderings",
        Orderings,
        cmd_orderings,
        "check the paper's orderings (NCL > BAM > CWT > PANet, +H +W best, "
        "n2p lifts obstacles) on fss tables reports, with per-seed paired differences",
    ),
)


def add_parsers(sub) -> None:
    """``fss ...`` on the top-level subparsers."""
    fss = sub.add_parser("fss", help="pretrain and evaluate the few-shot segmenters (NCL, vision, PANet, ...)")
    fss_sub = fss.add_subparsers(dest="action", required=True, metavar="ACTION")
    for name, cls, func, text in COMMANDS:
        add_command(fss_sub, name, cls, func, text)
