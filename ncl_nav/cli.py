"""The ``ncl-nav`` command line.

Subcommands each have ``--help``; long work shows a progress bar on stderr; ``--json``
prints a machine-readable summary as the last line of stdout. Errors in user input exit
with status 2 and a one-line message (never a traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Callable, Sequence

from envs.config import ConfigError


def _emit(args: argparse.Namespace, summary: dict, lines: Sequence[str]) -> None:
    for line in lines:
        print(line)
    if getattr(args, "json", False):
        print(json.dumps(summary, sort_keys=True))


def _cmd_dataset_generate(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from envs.dataset import DatasetConfig, generate, parse_resolution
    from envs.domains import resolve_domains
    from envs.sensors import LidarConfig

    resolve_domains(args.domains)  # fail on a bad domain before any progress bar appears
    lidar = LidarConfig(noise_std=args.lidar_noise, dropout=args.lidar_dropout)
    config = DatasetConfig(domains=args.domains, samples=args.samples, resolution=parse_resolution(args.resolution),
                           seed=args.seed, samples_per_shard=args.samples_per_shard, frame_every=args.frame_every,
                           lidar=lidar)
    t0 = time.perf_counter()
    with tqdm(total=config.samples, unit="sample", desc="generating", disable=args.quiet, file=sys.stderr) as bar:
        manifest = generate(config, args.out, workers=args.workers, progress=bar.update)
    wall = time.perf_counter() - t0
    stats = manifest["stats"]
    lines = [f"wrote {manifest['total_samples']} samples in {len(manifest['shards'])} shards to {args.out} "
             f"({wall:.1f} s, {manifest['total_samples'] / wall:.1f} samples/s incl. resumed shards)"]
    for name, d in stats["per_domain"].items():
        lines.append(f"  {name:<10} {d['samples']:>7} samples  {d['buildings']:>3} buildings  "
                     f"freespace {d['freespace_fraction']:.3f}  chair-leg px {100 * d['chair_leg_pixel_fraction']:.3f}%  "
                     f"contacts {d['contacts']}")
    lines.append(f"  chair-leg run widths (px 1..{len(stats['chair_leg_widths'])}+): {stats['chair_leg_widths']} "
                 f"median {stats['chair_leg_width_median_px']}")
    summary = {"command": "dataset generate", "out": args.out, "samples": manifest["total_samples"],
               "shards": len(manifest["shards"]), "seconds": wall, "samples_per_second": manifest["total_samples"] / wall,
               "stats": stats}
    _emit(args, summary, lines)


def _cmd_dataset_preview(args: argparse.Namespace) -> None:
    from envs.render import preview_dataset

    result = preview_dataset(args.dir, args.out, rows=args.rows)
    _emit(args, {"command": "dataset preview", **result}, [f"wrote {result['out']} ({result['rows']} rows)"])


def _cmd_dataset_info(args: argparse.Namespace) -> None:
    from envs.shards import load_manifest

    m = load_manifest(args.dir)
    cfg = m["config"]
    lines = [f"{args.dir}: {m['total_samples']} samples, {len(m['shards'])} shards, domains {', '.join(cfg['domains'])}, "
             f"{cfg['resolution'][0]}x{cfg['resolution'][1]}, seed {cfg['seed']}, generator {cfg['generator_version']}"]
    for name, d in m["stats"]["per_domain"].items():
        lines.append(f"  {name:<10} {d['samples']:>7} samples  {d['buildings']:>3} buildings  "
                     f"freespace {d['freespace_fraction']:.3f}  chair-leg px {100 * d['chair_leg_pixel_fraction']:.3f}%  "
                     f"{d['distance_m'] / 1000:.2f} km driven  contacts {d['contacts']}")
    widths = m["stats"]["chair_leg_widths"]
    total = max(sum(widths), 1)
    shares = "  ".join(f"{i + 1}{'+' if i == len(widths) - 1 else ''}px {100 * w / total:.1f}%"
                       for i, w in enumerate(widths) if w)
    lines.append(f"  chair-leg run widths over {sum(widths)} runs: {shares}")
    _emit(args, {"command": "dataset info", "dir": args.dir, "samples": m["total_samples"], "stats": m["stats"]}, lines)


def _cmd_domains(args: argparse.Namespace) -> None:
    from envs.domains import GROUPS, builtin_domain

    lines = []
    for group in ("base", "novel"):
        for name in GROUPS[group]:
            lines.append(f"{name:<10} {group:<5} {builtin_domain(name).description}")
    _emit(args, {"command": "domains", "groups": {k: list(v) for k, v in GROUPS.items()}}, lines)


def _cmd_env_render(args: argparse.Namespace) -> None:
    import cv2
    import gymnasium as gym

    from ncl_nav.agents import ScriptedAgent

    if not args.out.lower().endswith(".png"):
        raise ValueError(f"--out {args.out} must be a .png file")
    env = gym.make("NCLIndoorNav-v0", config=args.config, domains=args.domains, perception=args.perception,
                   shield=args.shield, render_mode="rgb_array")
    try:
        obs, info = env.reset(seed=args.seed)
        agent = ScriptedAgent(env)
        agent.reset()
        for _ in range(args.steps):
            obs, _, terminated, truncated, info = env.step(agent.act(obs))
            if terminated or truncated:
                break
        frame = env.render()
    finally:
        env.close()
    if not cv2.imwrite(args.out, cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {args.out}")
    _emit(args, {"command": "env render", "out": args.out, "domain": info["domain"], "size": list(frame.shape)},
          [f"wrote {args.out} ({info['domain']}, {frame.shape[1]}x{frame.shape[0]})"])


def _cmd_train(args: argparse.Namespace) -> None:
    from envs.domains import resolve_domains
    from ncl_nav.perception import PERCEPTIONS
    from ncl_nav.ppo import TrainConfig, train

    if args.perception not in PERCEPTIONS:
        raise KeyError(f"unknown perception {args.perception!r}; valid: {', '.join(PERCEPTIONS)}")
    if args.shield not in ("mask", "lidar", "none"):
        raise ValueError(f"unknown shield {args.shield!r}; valid: mask, lidar, none")
    resolve_domains(args.domains)
    config = TrainConfig(perception=args.perception, shield=args.shield, env_config=args.config,
                         domains=args.domains, timesteps=args.timesteps, n_envs=args.n_envs, seed=args.seed,
                         eval_every=args.eval_every, learning_rate=args.learning_rate, target_kl=args.target_kl,
                         bc_episodes=args.bc_episodes, dagger_rounds=args.dagger_rounds,
                         dagger_episodes=args.dagger_episodes)
    t0 = time.perf_counter()
    train(config, args.out, progress_bar=not args.no_progress, verbose=0 if args.json else 1)
    wall = time.perf_counter() - t0
    from pathlib import Path

    from ncl_nav.ppo import provenance

    record = provenance(args.out, "ncl-nav " + " ".join(sys.argv[1:]), wall)
    (Path(args.out) / "provenance.json").write_text(json.dumps(record, indent=2) + "\n")
    _emit(args, {"command": "train", "out": args.out, "seconds": wall, "timesteps": args.timesteps,
                 "steps_per_second": args.timesteps / wall},
          [f"trained {args.timesteps} steps in {wall:.0f} s ({args.timesteps / wall:.0f} steps/s); "
           f"policy at {args.out}/policy.safetensors"])


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print a JSON summary as the last line")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for docs and tests)."""
    parser = argparse.ArgumentParser(prog="ncl-nav", description="NCL few-shot traversability segmentation "
                                     "and indoor navigation benchmark.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    ds = sub.add_parser("dataset", help="generate, inspect and preview labelled RGB + lidar datasets")
    ds_sub = ds.add_subparsers(dest="action", required=True, metavar="ACTION")
    gen = ds_sub.add_parser("generate", help="drive robots through buildings and record shards",
                            description="Generate (or resume) a dataset. Same seed => byte-identical shards.")
    gen.add_argument("--domains", default="office,lab",
                     help="built-in names, groups (base, novel, all) or .toml/.json domain files, comma-separated")
    gen.add_argument("--samples", type=int, default=1000, help="total frames (split evenly over domains)")
    gen.add_argument("--resolution", default="160x120", help="camera WIDTHxHEIGHT (default 160x120; 640x480 as the paper)")
    gen.add_argument("--seed", type=int, default=0, help="dataset seed")
    gen.add_argument("--workers", type=int, default=2, help="worker processes")
    gen.add_argument("--samples-per-shard", type=int, default=500, help="frames per shard (one building each)")
    gen.add_argument("--frame-every", type=int, default=1, help="record every n-th 10 Hz control step")
    gen.add_argument("--lidar-noise", type=float, default=0.01, help="lidar range noise std in metres")
    gen.add_argument("--lidar-dropout", type=float, default=0.005, help="probability a beam returns nothing")
    gen.add_argument("--out", required=True, help="output directory")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_common(gen)
    gen.set_defaults(func=_cmd_dataset_generate)

    pv = ds_sub.add_parser("preview", help="write a PNG grid: RGB | label overlay | lidar polar plot")
    pv.add_argument("dir", help="dataset directory")
    pv.add_argument("--out", default="preview.png", help="output PNG")
    pv.add_argument("--rows", type=int, default=6, help="number of frames")
    _add_common(pv)
    pv.set_defaults(func=_cmd_dataset_preview)

    info = ds_sub.add_parser("info", help="summarise a dataset's manifest")
    info.add_argument("dir", help="dataset directory")
    _add_common(info)
    info.set_defaults(func=_cmd_dataset_info)

    env = sub.add_parser("env", help="the NCLIndoorNav-v0 environment")
    env_sub = env.add_subparsers(dest="action", required=True, metavar="ACTION")
    rd = env_sub.add_parser("render", help="drive the scripted agent and write one composite frame (PNG)")
    rd.add_argument("--config", default="default", help="preset: default, fast, paper")
    rd.add_argument("--domains", default="all", help="domain spec (names, groups, files)")
    rd.add_argument("--perception", default="oracle", help="perception plug-in")
    rd.add_argument("--shield", default="mask", help="mask, lidar or none")
    rd.add_argument("--seed", type=int, default=0)
    rd.add_argument("--steps", type=int, default=40, help="agent steps before the frame")
    rd.add_argument("--out", default="render.png")
    _add_common(rd)
    rd.set_defaults(func=_cmd_env_render)

    tr = sub.add_parser("train", help="train a PPO agent (Stable-Baselines3) with a perception in the loop")
    tr.add_argument("--perception", default="oracle", help="perception plug-in (oracle, ncl, vision, panet, none)")
    tr.add_argument("--shield", default="mask", help="mask, lidar or none")
    tr.add_argument("--timesteps", type=int, default=300_000)
    tr.add_argument("--n-envs", type=int, default=2, help="SubprocVecEnv workers")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--config", default="fast", help="env preset: default, fast, paper")
    tr.add_argument("--domains", default="base", help="training domains")
    tr.add_argument("--eval-every", type=int, default=50_000, help="timesteps between evaluations")
    tr.add_argument("--learning-rate", type=float, default=3e-4, help="PPO's Adam learning rate")
    tr.add_argument("--target-kl", type=float, default=None, help="stop an update early past this KL")
    tr.add_argument("--bc-episodes", type=int, default=0,
                    help="DAgger warm start from the scripted expert: expert episodes (0: PPO from scratch)")
    tr.add_argument("--dagger-rounds", type=int, default=2, help="DAgger rounds after the expert's")
    tr.add_argument("--dagger-episodes", type=int, default=60, help="episodes per DAgger round")
    tr.add_argument("--out", required=True, help="run folder")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_common(tr)
    tr.set_defaults(func=_cmd_train)

    from ncl_nav.nav_cli import add_parsers as add_nav

    add_nav(sub, _add_common)

    from ncl_nav.fss_cli import add_parser as add_fss

    add_fss(sub)

    dom = sub.add_parser("domains", help="list the built-in building domains and groups")
    _add_common(dom)
    dom.set_defaults(func=_cmd_domains)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ncl-nav`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], None] = args.func
    try:
        func(args)
    except (ConfigError, ValueError, KeyError, OSError, RuntimeError, ArithmeticError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
        print(f"ncl-nav: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ncl-nav: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
