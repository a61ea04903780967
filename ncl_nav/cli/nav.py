"""``ncl-nav env render``, ``train``, ``policy export``, ``evaluate``, ``demo``, ``benchmark safety``,
``benchmark seeds`` and ``benchmark gauntlet``."""

from __future__ import annotations

import argparse
import dataclasses

from ncl_nav.cli.flags import from_args
from ncl_nav.cli.output import add_command, emit
from ncl_nav.experiments.demo import DemoConfig, report_lines, run_demo
from ncl_nav.experiments.gauntlet import GauntletConfig, write_gauntlet
from ncl_nav.experiments.render import RenderConfig, render_frame
from ncl_nav.experiments.reports import line, markdown
from ncl_nav.experiments.safety import EvaluateConfig, SafetyConfig, benchmark_safety, evaluate
from ncl_nav.experiments.seeds import SeedsConfig, run_seeds, seeds_markdown
from ncl_nav.experiments.training import PolicyExportRun, TrainRun, export_policy, train_run, train_seeds


def cmd_render(args: argparse.Namespace) -> None:
    s = render_frame(from_args(RenderConfig, args))
    emit(args, s, [f"wrote {s['out']} ({s['domain']}, {s['size'][1]}x{s['size'][0]})"])


def cmd_train(args: argparse.Namespace) -> None:
    run = dataclasses.replace(from_args(TrainRun, args), verbose=not args.json)
    if run.seeds:
        report = train_seeds(run)
        lines = [
            f"seed {s}: {r['timesteps']} steps, policy at {r['policy']}"
            for s, r in zip(report["seeds"], report["runs"])
        ]
        emit(args, report, [*lines, f"wrote {run.out}/seeds.json"])
        return
    s = train_run(run)
    emit(
        args,
        s,
        [
            f"trained {s['timesteps']} steps in {s['seconds']:.0f} s ({s['steps_per_second']:.0f} steps/s); "
            f"policy at {s['policy']}"
        ],
    )


def cmd_export(args: argparse.Namespace) -> None:
    s = export_policy(from_args(PolicyExportRun, args))
    emit(args, s, [f"wrote {s['policy']} ({s['checkpoint']}: {s['ppo_timesteps']} PPO steps) and {s['provenance']}"])


def cmd_evaluate(args: argparse.Namespace) -> None:
    result = evaluate(from_args(EvaluateConfig, args))
    emit(
        args,
        {"command": "evaluate", **{k: v for k, v in result.items() if k != "episodes"}},
        [line(result) + f"  ({result['seconds']:.0f} s)"],
    )


def cmd_demo(args: argparse.Namespace) -> None:
    result = run_demo(from_args(DemoConfig, args))
    emit(
        args,
        {
            "command": "demo",
            "seconds": result["seconds"],
            "video": result["video"],
            "summaries": {p: r["summary"] for p, r in result["results"].items()},
        },
        report_lines(result),
    )


def cmd_safety(args: argparse.Namespace) -> None:
    report = benchmark_safety(from_args(SafetyConfig, args))
    paths = report["paths"]
    emit(
        args,
        {
            "command": "benchmark safety",
            "seconds": report["seconds"],
            **paths,
            "summaries": [
                {"perception": r["perception"], "shield": r["shield"], **r["summary"]} for r in report["runs"]
            ],
        },
        [
            markdown(report),
            f"\nwrote {', '.join(paths.values())} ({report['seconds']:.0f} s)",
        ],
    )


def cmd_seeds(args: argparse.Namespace) -> None:
    report = run_seeds(from_args(SeedsConfig, args))
    emit(
        args,
        {
            "command": "benchmark seeds",
            "seconds": report["seconds"],
            **report["paths"],
            "aggregates": report["aggregates"],
        },
        [seeds_markdown(report), f"\nwrote {', '.join(report['paths'].values())} ({report['seconds']:.0f} s)"],
    )


def cmd_gauntlet(args: argparse.Namespace) -> None:
    config = from_args(GauntletConfig, args)
    suite = write_gauntlet(config, log=None if args.json else print)
    tiers = {t: sum(e["tier"] == t for e in suite["episodes"]) for t in suite["tiers"]}
    emit(
        args,
        {
            "command": "benchmark gauntlet",
            "out": config.out,
            "episodes": len(suite["episodes"]),
            "tiers": tiers,
            "shortfall": suite["shortfall"],
        },
        [],
    )


def add_parsers(sub) -> None:
    """The navigation commands on the top-level subparsers."""
    env = sub.add_parser("env", help="the NCLIndoorNav-v0 environment")
    env_sub = env.add_subparsers(dest="action", required=True, metavar="ACTION")
    add_command(
        env_sub, "render", RenderConfig, cmd_render, "drive the scripted agent and write one composite frame (PNG)"
    )
    add_command(
        sub, "train", TrainRun, cmd_train, "train a PPO agent (Stable-Baselines3) with a perception in the loop"
    )
    policy = sub.add_parser("policy", help="trained policy files")
    policy_sub = policy.add_subparsers(dest="action", required=True, metavar="ACTION")
    add_command(
        policy_sub,
        "export",
        PolicyExportRun,
        cmd_export,
        "a training run's warm start, checkpoint or final policy as a policy file (+ provenance)",
    )
    add_command(
        sub,
        "evaluate",
        EvaluateConfig,
        cmd_evaluate,
        "success, SPL and collision rates of a policy with one perception + shield",
    )
    add_command(
        sub, "demo", DemoConfig, cmd_demo, "shipped policy + NCL vs vision-only on novel buildings, video + PNG"
    )
    bm = sub.add_parser("benchmark", help="benchmarks over many configurations")
    bm_sub = bm.add_subparsers(dest="action", required=True, metavar="ACTION")
    add_command(
        bm_sub, "safety", SafetyConfig, cmd_safety, "perception × shield on the same episodes → table, JSON, bar plot"
    )
    add_command(
        bm_sub, "seeds", SeedsConfig, cmd_seeds, "the safety benchmark over PPO training seeds: per-seed rows, IQM"
    )
    add_command(
        bm_sub, "gauntlet", GauntletConfig, cmd_gauntlet, "generate the chair-leg gauntlet episode suite (JSON)"
    )
