"""The episode runner: one policy through a fixed list of episodes.

Episode *i* is ``reset(seed=seed + i, options={"domain": d_i})``, so every perception × shield
configuration meets the same buildings, starts and goals. The domains are resolved
:class:`~envs.domains.Domain` objects, so a building loaded from a file reaches the env as it is.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from envs.config import ConfigError
from envs.domains import Domain
from ncl_nav.experiments.stats import spl


def episode_plan(domains: Sequence[Domain | str], episodes: int, seed: int) -> list[tuple[int, Domain | str]]:
    """(seed, domain) of each episode: domains in turn, seeds consecutive."""
    if episodes < 1:
        raise ConfigError(f"episodes = {episodes} must be at least 1")
    return [(seed + i, domains[i % len(domains)]) for i in range(episodes)]


def run_episodes(
    env,
    act: Callable[[dict], np.ndarray],
    plan: Sequence[tuple[int, Domain | str]],
    progress: Callable[[int], None] | None = None,
    on_step: Callable[[int], None] | None = None,
) -> list[dict]:
    """Drive ``act`` (raw observation → action) through the planned episodes of one env;
    ``on_step(episode_index)`` runs after every step (e.g. to grab ``env.render()``)."""
    records = []
    for index, (s, domain) in enumerate(plan):
        obs, info = env.reset(seed=s, options={"domain": domain})
        base = env.unwrapped
        shortest = base.task.shortest
        interventions, classes, t0, steps = 0, set(), time.perf_counter(), 0
        while True:
            obs, _, terminated, truncated, info = env.step(act(obs))
            steps += 1
            interventions += int(info["shield_intervened"])
            classes.update(info.get("collision_classes", []))
            if on_step:
                on_step(index)
            if terminated or truncated:
                break
        records.append(
            {
                "seed": s,
                "domain": getattr(domain, "name", domain),
                "success": bool(info["is_success"]),
                "collision": bool(classes),
                "chair_leg_collision": "chair_leg" in classes,
                "collision_classes": sorted(classes),
                "path_length": float(info["path_length"]),
                "shortest": float(shortest),
                "spl": spl(bool(info["is_success"]), shortest, float(info["path_length"])),
                "interventions": interventions,
                "steps": steps,
                "seconds": time.perf_counter() - t0,
            }
        )
        if progress:
            progress(1)
    return records
