"""The downstream safety experiments: evaluate one configuration, or the whole matrix.

:func:`evaluate` runs a trained policy with a given perception and shield through a fixed
episode plan (:func:`ncl_nav.experiments.episodes.episode_plan`). :func:`safety_matrix` runs
every perception × shield pair on the *same* plan — same seeds, buildings, starts and goals —
in worker processes, and writes a Markdown table, JSON and a bar plot of collision rates.

Protocol (a) deploys one policy (trained with oracle masks) with each perception swapped
in, which isolates the segmenter; protocol (b) gives each perception its own policy,
trained with that perception in the loop (``own_policies=("ncl=path", ...)``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from envs.config import ConfigError, check_bounds
from envs.domains import Domain, resolve_domains
from envs.sensor_presets import SENSOR_PRESETS
from ncl_nav import MAX_EPISODE_STEPS
from ncl_nav.experiments.episodes import episode_plan, run_episodes
from ncl_nav.experiments.reports import write_report
from ncl_nav.experiments.stats import summarise
from ncl_nav.nav.perception import perception_help, resolve_perception
from ncl_nav.nav.shield import SHIELD_MODES
from ncl_nav.rl.policy import resolve_policy

#: The perceptions the safety matrix compares by default.
DEFAULT_PERCEPTIONS = ("ncl", "vision", "panet", "oracle")
_DOMAINS_HELP = "names, groups (base, novel, all) or .toml/.json domain files, comma-separated"


@dataclass(frozen=True, kw_only=True)
class EvaluateConfig:
    """``ncl-nav evaluate``: success, SPL and collision rates of a policy with one perception + shield."""

    policy: str | None = field(
        default=None, metadata={"help": "policy.safetensors or run folder (default: the shipped policy)"}
    )
    perception: str = field(default="ncl", metadata={"help": perception_help})
    shield: str = field(default="mask", metadata={"choices": SHIELD_MODES, "help": "safety shield"})
    episodes: int = field(default=200, metadata={"min": 1, "help": "episodes"})
    domains: str = field(default="novel", metadata={"help": _DOMAINS_HELP})
    seed: int = field(default=0, metadata={"help": "first episode seed"})
    threads: int = field(default=2, metadata={"min": 1, "help": "torch CPU threads"})
    max_steps: int = field(default=MAX_EPISODE_STEPS, metadata={"min": 1, "help": "episode step limit"})
    env_config: str | None = field(
        default=None, metadata={"help": "env preset (default: the one the policy was trained on)"}
    )
    sensors: str | None = field(
        default=None,
        metadata={
            "choices": tuple(SENSOR_PRESETS),
            "help": "sensor preset (default: the one the policy was trained on)",
        },
    )
    out: str | None = field(default=None, metadata={"help": "write the summary and per-episode records as JSON"})

    def __post_init__(self):
        check_bounds(self)  # the shield's choices too
        resolve_perception(self.perception)  # bad names fail before the policy loads
        resolve_domains(self.domains)


def evaluate_policy(
    policy: str | Path | None,
    perception,
    shield: str,
    episodes: int,
    domains: str | Sequence[Domain],
    seed: int,
    threads: int = 1,
    max_steps: int = MAX_EPISODE_STEPS,
    env_config: str | None = None,
    sensors: str | None = None,
) -> dict:
    """Summary + per-episode records of one (policy, perception, shield) configuration.

    ``env_config`` and ``sensors`` default to the ones the policy was trained on."""
    import gymnasium as gym
    import torch

    import ncl_nav  # noqa: F401
    from ncl_nav.rl.policy import Policy

    torch.set_num_threads(threads)
    path = resolve_policy(policy)
    pol = Policy(path)
    resolved = tuple(resolve_domains(domains))
    spec = resolve_perception(perception)
    sensors = sensors or pol.config.sensors
    env = gym.make(
        "NCLIndoorNav-v0",
        config=env_config or pol.config.env_config,
        perception=spec,
        shield=shield,
        domains=resolved,
        sensors=sensors,
        max_episode_steps=max_steps,
    )
    try:
        obs_space, act_space = env.observation_space, env.action_space
        records = run_episodes(env, lambda o: pol.act(o, obs_space, act_space), episode_plan(resolved, episodes, seed))
    finally:
        env.close()
    return {
        "perception": perception if isinstance(perception, str) else spec.name,
        "shield": shield,
        "sensors": sensors,
        "policy": str(path),
        "summary": summarise(records),
        "episodes": records,
    }


def evaluate(config: EvaluateConfig) -> dict:
    """Run :class:`EvaluateConfig`; writes ``config.out`` (JSON) if set; returns the result."""
    import time

    resolve_policy(config.policy)  # a missing file fails before any world is built
    t0 = time.perf_counter()
    result = evaluate_policy(
        config.policy,
        config.perception,
        config.shield,
        config.episodes,
        config.domains,
        config.seed,
        config.threads,
        config.max_steps,
        config.env_config,
        config.sensors,
    )
    result["seconds"] = time.perf_counter() - t0
    if config.out:
        Path(config.out).parent.mkdir(parents=True, exist_ok=True)
        Path(config.out).write_text(json.dumps(result, indent=2) + "\n")
    return result


def _run(job: tuple) -> dict:
    return evaluate_policy(*job)


def safety_matrix(
    policies: Mapping[str, str | Path | None],
    perceptions: Sequence[str] = DEFAULT_PERCEPTIONS,
    shields: Sequence[str] = SHIELD_MODES,
    episodes: int = 200,
    domains="novel",
    seed: int = 0,
    workers: int = 2,
    max_steps: int = MAX_EPISODE_STEPS,
    sensors: str | None = None,
) -> dict:
    """Every perception × shield on the same episodes. ``policies`` maps a perception to its
    policy (protocol b) or has the key ``"*"`` for one policy for all (protocol a); ``sensors``
    defaults to each policy's own."""
    resolved = tuple(resolve_domains(domains))  # Domain objects travel to the workers as they are
    jobs = []
    for p in perceptions:
        pol = policies.get(p, policies.get("*"))
        for s in shields:
            jobs.append((pol, p, s, episodes, resolved, seed, 1, max_steps, None, sensors))
    if workers > 1:
        with ProcessPoolExecutor(workers) as ex:
            results = list(ex.map(_run, jobs))
    else:
        results = [_run(j) for j in jobs]
    label = domains if isinstance(domains, str) else ",".join(d.name for d in resolved)
    return {
        "episodes": episodes,
        "domains": label,
        "seed": seed,
        "max_steps": max_steps,
        "sensors": sensors or "each policy's own",
        "runs": results,
    }


@dataclass(frozen=True, kw_only=True)
class SafetyConfig:
    """``ncl-nav benchmark safety``: perception × shield on the same episodes → table, JSON, bar plot."""

    policy: str | None = field(
        default=None, metadata={"help": "the policy for all perceptions (protocol a; default: shipped)"}
    )
    own_policies: tuple[str, ...] = field(
        default=(), metadata={"help": "protocol b: PERCEPTION=PATH,... (the others use --policy)"}
    )
    perceptions: tuple[str, ...] = field(default=DEFAULT_PERCEPTIONS, metadata={"help": perception_help})
    shields: tuple[str, ...] = field(
        default=SHIELD_MODES,
        metadata={"choices": SHIELD_MODES, "help": f"shield modes, comma-separated: {', '.join(SHIELD_MODES)}"},
    )
    episodes: int = field(default=200, metadata={"min": 1, "help": "episodes per configuration"})
    domains: str = field(default="novel", metadata={"help": _DOMAINS_HELP})
    seed: int = field(default=0, metadata={"help": "first episode seed"})
    workers: int = field(default=2, metadata={"min": 1, "help": "configurations run in parallel"})
    max_steps: int = field(default=MAX_EPISODE_STEPS, metadata={"min": 1, "help": "episode step limit"})
    sensors: str | None = field(
        default=None,
        metadata={
            "choices": tuple(SENSOR_PRESETS),
            "help": "sensor preset (default: the one the policy was trained on)",
        },
    )
    out: str = field(default="runs/safety", metadata={"help": "output directory"})

    def __post_init__(self):
        check_bounds(self)  # every shield is one of SHIELD_MODES
        if not self.shields:
            raise ConfigError(f"shields must name at least one of: {', '.join(SHIELD_MODES)}")
        if not self.perceptions:
            raise ConfigError(f"perceptions must name at least one; {perception_help()}")
        for p in self.perceptions:
            resolve_perception(p)
        self.policy_map()

    def policy_map(self) -> dict[str, str | None]:
        """``{"*": policy, perception: own policy, ...}``; every own policy names one of
        ``perceptions``."""
        policies: dict[str, str | None] = {"*": self.policy}
        for item in self.own_policies:
            name, _, path = item.partition("=")
            if not path:
                raise ConfigError(f"--own-policies item {item!r} must be PERCEPTION=PATH")
            if name not in self.perceptions:
                raise ConfigError(
                    f"--own-policies names {name!r}, which is not among the perceptions ({', '.join(self.perceptions)})"
                )
            policies[name] = path
        return policies


def benchmark_safety(config: SafetyConfig) -> dict:
    """Run :class:`SafetyConfig` and write safety.md/.json/.png; returns the report with the paths."""
    import time

    policies = config.policy_map()
    for pol in policies.values():
        resolve_policy(pol)
    resolve_domains(config.domains)
    t0 = time.perf_counter()
    report = safety_matrix(
        policies,
        config.perceptions,
        config.shields,
        config.episodes,
        config.domains,
        config.seed,
        config.workers,
        config.max_steps,
        config.sensors,
    )
    report["seconds"] = time.perf_counter() - t0
    own = sorted(set(policies) - {"*"})
    report["protocol"] = f"b (own policies for {', '.join(own)})" if own else "a (one policy, perceptions swapped)"
    report["paths"] = write_report(report, config.out)
    return report
