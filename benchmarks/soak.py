"""Soak benchmark: memory and worker stability over long runs.

    python benchmarks/soak.py                                   # the issue's sizes (about 1.5 h on 2 cores)
    python benchmarks/soak.py --oracle-steps 5000 --ncl-steps 1000 --vector-minutes 2 --out runs/soak-short
    python benchmarks/soak.py --oracle-steps 0 --ncl-steps 0 --vector-workers 8 --vector-minutes 30

Phases (each skipped at 0):

1. ``--oracle-steps`` env steps of one ``NCLIndoorNav-v0`` with oracle perception, 2. ``--ncl-steps``
   with NCL in the loop — both driven by a seeded random policy, with ``episodes_per_building=1``,
   ``--episode-steps`` per episode (``--ncl-episode-steps`` with NCL: each new domain costs an
   adaptation) and the domains drawn from ``randomized:N`` (``--domains``), so every episode
   builds a new building in a new PyBullet client and most enter a domain not seen before (NCL
   adapts again; with more domains than the segmenter keeps, dropped ones are re-adapted). The process's
   resident memory (VmRSS) is sampled every ``--sample-every`` steps; *growth* is the last
   sample minus the first one taken after ``--warmup`` steps (import and first-build costs are
   not growth). Goal: < 50 MB.
3. ``--vector-workers`` async vector-env workers (Gymnasium's AsyncVectorEnv, one process each)
   stepped for ``--vector-minutes``: steps, episodes, workers lost (a worker that dies makes
   the vector env raise; the run then counts it and stops), and the RSS of the driver and of
   every worker at the start and the end.

Writes ``<out>/soak.json`` (every sample) and prints one line per phase; the figures belong in
``docs/results/`` with the command, commit, machine and date.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import ncl_nav  # noqa: F401  (registers the env)


def rss_mb(pid: int | str = "self") -> float:
    """Resident memory of a process (MB), from /proc (Linux); NaN for a process that is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except FileNotFoundError:
        pass
    return float("nan")


def soak_single(
    perception: str,
    steps: int,
    sample_every: int,
    warmup: int,
    domains: str,
    config: str,
    episode_steps: int,
    on_sample=None,
) -> dict:
    """One env stepped ``steps`` times; RSS samples and the growth after the warm-up.

    ``on_sample(samples)`` is called after each sample, so a long phase cut short still leaves
    its samples on disk.
    """
    env = gym.make(
        "NCLIndoorNav-v0",
        config=config,
        perception=perception,
        domains=domains,
        episodes_per_building=1,
        max_episode_steps=episode_steps,
    )
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    samples, episodes, t0 = [], 0, time.perf_counter()
    base = None
    for i in range(1, steps + 1):
        *_, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        if terminated or truncated:
            episodes += 1
            env.reset()
        if i % sample_every == 0 or i == steps:
            mb = rss_mb()
            samples.append({"step": i, "rss_mb": round(mb, 1), "seconds": round(time.perf_counter() - t0, 1)})
            if base is None and i >= warmup:
                base = mb
            if on_sample is not None:
                on_sample(samples)
    inner = env.unwrapped
    adapted = len(getattr(inner.adapter, "adapted", []))
    env.close()
    last = samples[-1]["rss_mb"] if samples else float("nan")
    return {
        "perception": perception,
        "steps": steps,
        "episodes": episodes,
        "domains_adapted": adapted,
        "seconds": round(time.perf_counter() - t0, 1),
        "rss_after_warmup_mb": None if base is None else round(base, 1),
        "rss_last_mb": last,
        "growth_mb": None if base is None else round(last - base, 1),
        "samples": samples,
    }


def soak_vector(workers: int, minutes: float, domains: str, config: str, episode_steps: int) -> dict:
    """An async vector env of ``workers`` processes stepped for ``minutes``."""
    envs = gym.make_vec(
        "NCLIndoorNav-v0",
        num_envs=workers,
        vectorization_mode="async",
        config=config,
        domains=domains,
        episodes_per_building=1,
        max_episode_steps=episode_steps,
    )
    envs.reset(seed=0)
    pids = [proc.pid for proc in getattr(envs, "processes", [])]
    start = {"driver": rss_mb(), "workers": [rss_mb(p) for p in pids]}
    rng = np.random.default_rng(0)
    steps = episodes = lost = 0
    error = None
    t0 = time.perf_counter()
    try:
        while time.perf_counter() - t0 < 60 * minutes:
            actions = rng.uniform(-1, 1, (workers, 2)).astype(np.float32)
            *_, terminated, truncated, _ = envs.step(actions)  # autoreset: a finished env starts over
            steps += workers
            episodes += int(np.sum(terminated | truncated))
    except Exception as e:  # noqa: BLE001 - a lost worker is the figure this phase counts
        lost, error = 1, f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
    seconds = time.perf_counter() - t0
    end = {"driver": rss_mb(), "workers": [rss_mb(p) for p in pids]}
    alive = sum(proc.is_alive() for proc in getattr(envs, "processes", []))
    envs.close()
    return {
        "workers": workers,
        "minutes": round(seconds / 60, 1),
        "steps": steps,
        "steps_per_s": round(steps / seconds, 1),
        "episodes": episodes,
        "workers_lost": lost + (workers - alive if not lost else 0),
        "error": error,
        "rss_start_mb": start,
        "rss_end_mb": end,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--oracle-steps", type=int, default=100_000)
    ap.add_argument("--ncl-steps", type=int, default=10_000)
    ap.add_argument("--sample-every", type=int, default=1000, help="steps between RSS samples")
    ap.add_argument("--warmup", type=int, default=1000, help="steps before the growth baseline")
    ap.add_argument("--domains", default="randomized:200:7", help="domains the episodes draw from")
    ap.add_argument("--config", default="fast", help="env preset")
    ap.add_argument("--episode-steps", type=int, default=100, help="episode step limit (each episode: a new building)")
    ap.add_argument("--ncl-episode-steps", type=int, default=500, help="the same with NCL in the loop")
    ap.add_argument("--vector-workers", type=int, default=8)
    ap.add_argument("--vector-minutes", type=float, default=30.0)
    ap.add_argument("--out", default="runs/soak")
    args = ap.parse_args()
    for name in ("oracle_steps", "ncl_steps", "sample_every", "warmup", "vector_workers"):
        if getattr(args, name) < 0 or (name == "sample_every" and args.sample_every < 1):
            ap.error(
                f"--{name.replace('_', '-')} {getattr(args, name)} must be {'≥ 1' if name == 'sample_every' else '≥ 0'}"
            )
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    report = {
        "command": "python benchmarks/soak.py "
        + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items()),
        "commit": commit or "unknown",
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "phases": {},
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def save():
        (out / "soak.json").write_text(json.dumps(report, indent=1) + "\n")

    for perception, steps, limit in (
        ("oracle", args.oracle_steps, args.episode_steps),
        ("ncl", args.ncl_steps, args.ncl_episode_steps),
    ):
        if steps:

            def partial(samples, perception=perception):
                report["phases"][perception] = {"perception": perception, "partial": True, "samples": samples}
                save()

            r = soak_single(
                perception, steps, args.sample_every, args.warmup, args.domains, args.config, limit, partial
            )
            report["phases"][perception] = r
            save()
            print(
                f"{perception}: {r['steps']} steps, {r['episodes']} episodes, {r['domains_adapted']} domains adapted, "
                f"{r['seconds']:.0f} s; RSS {r['rss_after_warmup_mb']} → {r['rss_last_mb']} MB, growth "
                f"{r['growth_mb']} MB (goal < 50)",
                flush=True,
            )
    if args.vector_workers and args.vector_minutes > 0:
        r = soak_vector(args.vector_workers, args.vector_minutes, args.domains, args.config, args.episode_steps)
        report["phases"]["vector"] = r
        save()
        print(
            f"vector: {r['workers']} workers × {r['minutes']} min, {r['steps']} steps ({r['steps_per_s']} /s), "
            f"{r['episodes']} episodes, workers lost {r['workers_lost']}"
            + (f" ({r['error']})" if r["error"] else "")
            + f"; driver RSS {r['rss_start_mb']['driver']:.0f} → {r['rss_end_mb']['driver']:.0f} MB",
            flush=True,
        )
    save()
    print(f"wrote {out / 'soak.json'}")


if __name__ == "__main__":
    main()
