"""``ncl-nav evaluate`` and ``ncl-nav benchmark safety``: policies measured by safety."""

from __future__ import annotations

import argparse
import json
import sys
import time

from ncl_nav.experiments import PERCEPTIONS, SHIELDS


def _check(perceptions, shields, episodes: int) -> None:
    from ncl_nav.perception import PERCEPTIONS as REGISTERED

    for p in perceptions:
        if p not in REGISTERED:
            raise KeyError(f"unknown perception {p!r}; valid: {', '.join(REGISTERED)}")
    for s in shields:
        if s not in SHIELDS:
            raise ValueError(f"unknown shield {s!r}; valid: {', '.join(SHIELDS)}")
    if episodes < 1:
        raise ValueError(f"--episodes {episodes} must be at least 1")


def _line(r: dict) -> str:
    s = r["summary"]
    return (f"{r['perception']:>7} + {r['shield']:<5} success {s['success']['value']:5.1f}% "
            f"[{s['success']['low']:.1f}, {s['success']['high']:.1f}]  SPL {s['spl']['value']:.3f}  "
            f"collision {s['collision']['value']:5.1f}% [{s['collision']['low']:.1f}, {s['collision']['high']:.1f}]  "
            f"chair-leg {s['chair_leg_collision']['value']:5.1f}% "
            f"[{s['chair_leg_collision']['low']:.1f}, {s['chair_leg_collision']['high']:.1f}]  "
            f"per 100 m {s['collisions_per_100m']['value']:.2f}  "
            f"interventions/ep {s['interventions_per_episode']['value']:.1f}")


def cmd_evaluate(args: argparse.Namespace) -> None:
    from envs.domains import resolve_domains
    from ncl_nav.cli import _emit
    from ncl_nav.experiments import evaluate_policy, resolve_policy

    _check([args.perception], [args.shield], args.episodes)
    resolve_domains(args.domains)
    resolve_policy(args.policy)
    t0 = time.perf_counter()
    result = evaluate_policy(args.policy, args.perception, args.shield, args.episodes, args.domains, args.seed,
                             args.threads, args.max_steps)
    result["seconds"] = time.perf_counter() - t0
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
    _emit(args, {"command": "evaluate", **{k: v for k, v in result.items() if k != "episodes"}},
          [_line(result) + f"  ({result['seconds']:.0f} s)"])


def cmd_safety(args: argparse.Namespace) -> None:
    from envs.domains import resolve_domains
    from ncl_nav.cli import _emit
    from ncl_nav.experiments import markdown, resolve_policy, safety_matrix, write_report

    perceptions = [p.strip() for p in args.perceptions.split(",") if p.strip()]
    shields = [s.strip() for s in args.shields.split(",") if s.strip()]
    _check(perceptions, shields, args.episodes)
    resolve_domains(args.domains)
    policies: dict = {"*": args.policy}
    for item in args.own_policies.split(",") if args.own_policies else []:
        name, _, path = item.partition("=")
        if not path:
            raise ValueError(f"--own-policies item {item!r} must be PERCEPTION=PATH")
        policies[name] = path
    for pol in policies.values():
        resolve_policy(pol)
    t0 = time.perf_counter()
    report = safety_matrix(policies, perceptions, shields, args.episodes, args.domains, args.seed, args.workers,
                           args.max_steps)
    report["seconds"] = time.perf_counter() - t0
    report["protocol"] = "b (own policies)" if len(policies) > 1 else "a (one policy, perceptions swapped)"
    paths = write_report(report, args.out)
    _emit(args, {"command": "benchmark safety", "seconds": report["seconds"], **paths,
                 "summaries": [{"perception": r["perception"], "shield": r["shield"], **r["summary"]}
                               for r in report["runs"]]},
          [markdown(report), f"\nwrote {paths['markdown']}, {paths['json']}, {paths['plot']} "
                             f"({report['seconds']:.0f} s)"])


def cmd_demo(args: argparse.Namespace) -> None:
    from ncl_nav.cli import _emit
    from ncl_nav.demo import report_lines, run_demo

    if args.episodes < 1:
        raise ValueError(f"--episodes {args.episodes} must be at least 1")
    result = run_demo(args.out, args.episodes, args.seed, args.domains, policy=args.policy, max_steps=args.max_steps)
    _emit(args, {"command": "demo", "seconds": result["seconds"], "video": result["video"],
                 "summaries": {p: r["summary"] for p, r in result["results"].items()}}, report_lines(result))


def add_parsers(sub, add_common) -> None:
    """``evaluate`` and ``benchmark safety`` on the top-level subparsers."""
    ev = sub.add_parser("evaluate", help="success, SPL and collision rates of a policy with one perception + shield")
    ev.add_argument("--policy", default=None, help="policy.safetensors or run folder (default: the shipped policy)")
    ev.add_argument("--perception", default="ncl", help="ncl, vision, panet, oracle, none")
    ev.add_argument("--shield", default="mask", help="mask, lidar or none")
    ev.add_argument("--episodes", type=int, default=200)
    ev.add_argument("--domains", default="novel", help="names, groups or domain files")
    ev.add_argument("--seed", type=int, default=0, help="first episode seed")
    ev.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ev.add_argument("--max-steps", type=int, default=500, help="episode step limit (the env's is 500)")
    ev.add_argument("--out", default=None, help="write the summary and per-episode records as JSON")
    add_common(ev)
    ev.set_defaults(func=cmd_evaluate)

    dm = sub.add_parser("demo", help="shipped policy + NCL vs vision-only on novel buildings, video + PNG")
    dm.add_argument("--episodes", type=int, default=4, help="episodes per perception")
    dm.add_argument("--seed", type=int, default=100)
    dm.add_argument("--domains", default="novel")
    dm.add_argument("--policy", default=None, help="policy (default: shipped)")
    dm.add_argument("--max-steps", type=int, default=500)
    dm.add_argument("--out", default="runs/demo")
    add_common(dm)
    dm.set_defaults(func=cmd_demo)

    bm = sub.add_parser("benchmark", help="benchmarks over many configurations")
    bm_sub = bm.add_subparsers(dest="action", required=True, metavar="ACTION")
    sf = bm_sub.add_parser("safety", help="perception × shield on the same episodes → table, JSON, bar plot")
    sf.add_argument("--policy", default=None, help="the policy for all perceptions (protocol a; default: shipped)")
    sf.add_argument("--own-policies", default="", help="protocol b: PERCEPTION=PATH,... (others use --policy)")
    sf.add_argument("--perceptions", default=",".join(PERCEPTIONS))
    sf.add_argument("--shields", default=",".join(SHIELDS))
    sf.add_argument("--episodes", type=int, default=200, help="episodes per configuration")
    sf.add_argument("--domains", default="novel")
    sf.add_argument("--seed", type=int, default=0)
    sf.add_argument("--workers", type=int, default=2, help="configurations run in parallel")
    sf.add_argument("--max-steps", type=int, default=500, help="episode step limit (the env's is 500)")
    sf.add_argument("--out", default="runs/safety", help="output directory")
    add_common(sf)
    sf.set_defaults(func=cmd_safety)


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use the ncl-nav command")
