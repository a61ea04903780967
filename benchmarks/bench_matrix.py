"""The gauntlet matrix's wall time: every perception × shield on a stratified sample of the suite.

The issue's budget is the whole matrix (perceptions ncl, vision, panet, bam, oracle × shields
mask, lidar, none × the 204 gauntlet episodes) in ≤ 60 min on 2 cores. This runs the same
matrix through ``benchmark safety`` on ``--per-stratum`` episodes of each domain × tier of the
gauntlet (12 strata: 3 domains × 4 tiers), times it, and projects the full suite's wall time two
ways: the measured wall × 204 / sampled episodes (each cell's fixed cost, worker start-up and the
segmenter's adaptation, and the workers' idle time scaled too), and the episodes' own seconds
scaled with the rest (workers × wall − episode seconds) counted once, shared evenly over the
workers (as if the cells packed the workers perfectly). The two bound only how that fixed cost
is counted; a small sample's error is not in them.

    python benchmarks/bench_matrix.py --per-stratum 1 --out runs/bench-matrix   # writes bench_matrix.json/.md
    python benchmarks/bench_matrix.py --out runs/bench-matrix --report          # the tables again from the .json

Per cell it reports the episodes' own seconds and steps (ms per step), so a slow cell shows why.
A full matrix run is resumable: ``ncl-nav benchmark safety --suite gauntlet --out DIR`` keeps
each finished cell in DIR/configs and a rerun skips it.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from pathlib import Path

from ncl_nav.experiments.execution import ExecutionConfig
from ncl_nav.experiments.gauntlet import load_suite
from ncl_nav.experiments.provenance import run_record
from ncl_nav.experiments.safety import SafetyConfig, benchmark_safety

PERCEPTIONS = ("ncl", "vision", "panet", "bam", "oracle")
SHIELDS = ("mask", "lidar", "none")


def stratified_suite(per_stratum: int, offset: int) -> dict:
    """The shipped gauntlet cut to ``per_stratum`` episodes of each (domain, tier), in suite order,
    starting at the ``offset``-th episode of each stratum."""
    suite = load_suite("gauntlet")
    strata = defaultdict(list)
    for ep in suite["episodes"]:
        strata[(ep["domain"], ep["tier"])].append(ep)
    keep = {id(ep) for eps in strata.values() for ep in eps[offset : offset + per_stratum]}
    episodes = [ep for ep in suite["episodes"] if id(ep) in keep]
    return {**suite, "suite": f"{suite['suite']}-sample", "episodes": episodes, "full_episodes": len(suite["episodes"])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--per-stratum", type=int, default=1, help="episodes per domain × tier")
    ap.add_argument("--offset", type=int, default=0, help="first episode taken from each stratum")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--perceptions", default=",".join(PERCEPTIONS))
    ap.add_argument("--shields", default=",".join(SHIELDS))
    ap.add_argument("--out", default="runs/bench-matrix")
    ap.add_argument("--report", action="store_true", help="re-render <out>/bench_matrix.md from its .json")
    args = ap.parse_args()
    out = Path(args.out)
    if args.report:
        render(json.loads((out / "bench_matrix.json").read_text()), out)
        return
    out.mkdir(parents=True, exist_ok=True)
    suite = stratified_suite(args.per_stratum, args.offset)
    suite_path = out / "suite.json"
    suite_path.write_text(json.dumps(suite, indent=1) + "\n")
    n, full = len(suite["episodes"]), suite["full_episodes"]
    config = SafetyConfig(
        perceptions=tuple(args.perceptions.split(",")),
        shields=tuple(args.shields.split(",")),
        suite=str(suite_path),
        execution=ExecutionConfig(workers=args.workers),
        out=str(out / "safety"),
    )
    if (out / "safety" / "configs").exists() and any((out / "safety" / "configs").iterdir()):
        raise SystemExit(f"{out / 'safety' / 'configs'} holds finished cells: a timing needs an empty store")
    t0 = time.perf_counter()
    report = benchmark_safety(config)
    wall = time.perf_counter() - t0
    cells = []
    for run in report["runs"]:
        eps = run["episodes"]
        seconds, steps = sum(e["seconds"] for e in eps), sum(e["steps"] for e in eps)
        cells.append(
            {
                "perception": run["perception"],
                "shield": run["shield"],
                "episode_seconds": round(seconds, 1),
                "steps": steps,
                "ms_per_step": round(1000 * seconds / max(steps, 1), 1),
                "projected_full_seconds": round(seconds * full / n, 0),
            }
        )
    result = {
        **run_record(),  # commit, machine, date
        "command": f"python benchmarks/bench_matrix.py --per-stratum {args.per_stratum} --offset {args.offset} "
        f"--workers {args.workers} --perceptions {args.perceptions} --shields {args.shields} --out {args.out}",
        "workers": args.workers,
        "sampled_episodes": n,
        "full_episodes": full,
        "cells": cells,
        "wall_seconds": round(wall, 1),
        "budget_seconds": 3600,
    }
    (out / "bench_matrix.json").write_text(json.dumps(result, indent=2) + "\n")
    render(result, out)


def projections(result: dict) -> tuple[float, float]:
    """(upper, lower) projected wall seconds of the full suite (the module's docstring says how)."""
    scale = result["full_episodes"] / result["sampled_episodes"]
    workers, wall = result["workers"], result["wall_seconds"]
    episodes = sum(c["episode_seconds"] for c in result["cells"])
    fixed = max(0.0, workers * wall - episodes)
    return wall * scale, (episodes * scale + fixed) / workers


def render(result: dict, out: Path) -> None:
    """Write ``bench_matrix.md`` from a result and print it."""
    upper, lower = projections(result)
    cells, n, full = result["cells"], result["sampled_episodes"], result["full_episodes"]
    lines = [
        "# The gauntlet matrix's wall time",
        "",
        f"`{result['command']}` — commit `{result['commit']}`, {result['date']}, {result['machine']}.",
        "",
        f"{len(cells)} cells × {n} episodes (of {full}) in **{result['wall_seconds']:,.0f} s** on "
        f"{result['workers']} workers; projected for the full suite: **{lower / 60:,.0f}–{upper / 60:,.0f} min** "
        f"(budget {result['budget_seconds'] / 60:.0f} min).",
        "",
        "| perception | shield | episode s | steps | ms / step | projected episode s (full suite) |",
        "|---|---|---|---|---|---|",
    ]
    for c in cells:
        lines.append(
            f"| {c['perception']} | {c['shield']} | {c['episode_seconds']:,.0f} | {c['steps']:,} | "
            f"{c['ms_per_step']:.1f} | {c['projected_full_seconds']:,.0f} |"
        )
    (out / "bench_matrix.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
