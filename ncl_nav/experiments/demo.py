"""``ncl-nav demo``: the main job on shipped defaults, no training.

Novel buildings; NCL and vision-only each adapted from one labelled support frame per
domain; the shipped policy drives a few shielded episodes with each perception on the same
episodes; the comparison (success, collisions, chair-leg collisions) is printed; one episode
of the first perception is written as an MP4 of composite renders (camera + mask + lidar +
top-down path) and a PNG of its last frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2

from envs.config import ConfigError, check_bounds
from envs.domains import resolve_domains
from ncl_nav import MAX_EPISODE_STEPS
from ncl_nav.nav.perception import perception_help, resolve_perception
from ncl_nav.nav.shield import SHIELD_MODES


@dataclass(frozen=True, kw_only=True)
class DemoConfig:
    """``ncl-nav demo``: the shipped policy with NCL and vision-only on novel buildings → table, video, PNG."""

    episodes: int = field(default=4, metadata={"min": 1, "help": "episodes per perception"})
    seed: int = field(default=100, metadata={"help": "first episode seed"})
    domains: str = field(default="novel", metadata={"help": "names, groups or domain files"})
    perceptions: tuple[str, ...] = field(default=("ncl", "vision"), metadata={"help": perception_help})
    shield: str = field(default="mask", metadata={"choices": SHIELD_MODES, "help": "safety shield"})
    threads: int = field(default=2, metadata={"min": 1, "help": "torch CPU threads"})
    policy: str | None = field(default=None, metadata={"help": "policy (default: shipped)"})
    max_steps: int = field(default=MAX_EPISODE_STEPS, metadata={"min": 1, "help": "episode step limit"})
    out: str = field(default="runs/demo", metadata={"help": "output directory"})

    def __post_init__(self):
        check_bounds(self)
        if not self.perceptions:
            raise ConfigError(f"perceptions must name at least one; {perception_help()}")
        for p in self.perceptions:
            resolve_perception(p)


def run_demo(config: DemoConfig) -> dict:
    """Run the demo; writes ``episode.mp4`` and ``episode.png`` under ``config.out``."""
    import gymnasium as gym
    import torch

    import ncl_nav  # noqa: F401
    from ncl_nav.experiments.episodes import episode_plan, run_episodes
    from ncl_nav.experiments.stats import summarise
    from ncl_nav.rl.policy import Policy, resolve_policy

    torch.set_num_threads(config.threads)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    pol = Policy(resolve_policy(config.policy))
    domains = tuple(resolve_domains(config.domains))
    plan = episode_plan(domains, config.episodes, config.seed)
    results, frames = {}, []
    t0 = time.perf_counter()
    first = config.perceptions[0]
    for p in config.perceptions:
        env = gym.make(
            "NCLIndoorNav-v0",
            config=pol.config.env_config,
            sensors=pol.config.sensors,  # the sensors the policy was trained on
            perception=resolve_perception(p),
            shield=config.shield,
            domains=domains,
            render_mode="rgb_array",
            max_episode_steps=config.max_steps,
        )
        grab = (lambda i, env=env: frames.append(env.render()) if i == 0 else None) if p == first else None
        try:
            recs = run_episodes(
                env, lambda o, env=env: pol.act(o, env.observation_space, env.action_space), plan, on_step=grab
            )
        finally:
            env.close()
        results[p] = {"summary": summarise(recs), "episodes": recs}
    video = out / "episode.mp4"
    if frames:
        h, w = frames[0].shape[:2]
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10, (w, h))
        for f in frames:
            writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        writer.release()
        cv2.imwrite(str(out / "episode.png"), cv2.cvtColor(frames[-1], cv2.COLOR_RGB2BGR))
    return {
        "results": results,
        "seconds": time.perf_counter() - t0,
        "video": str(video),
        "png": str(out / "episode.png"),
        "frames": len(frames),
        "plan": [(s, d.name) for s, d in plan],
    }


def report_lines(result: dict) -> list[str]:
    """The demo's comparison table, one line per perception."""
    lines = [f"{'perception':<10} {'success':>8} {'collisions':>11} {'chair-leg collisions':>21} {'SPL':>6}"]
    for p, r in result["results"].items():
        s = r["summary"]
        lines.append(
            f"{p:<10} {s['success']['count']:>4}/{s['episodes']:<3} {s['collision']['count']:>7}/{s['episodes']:<3}"
            f" {s['chair_leg_collision']['count']:>17}/{s['episodes']:<3} {s['spl']['value']:>6.3f}"
        )
    lines.append(
        f"wrote {result['video']} ({result['frames']} frames) and {result['png']} in {result['seconds']:.0f} s"
    )
    return lines
