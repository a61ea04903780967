"""``ncl-nav demo``: the main job on shipped defaults, no training.

The chair-leg gauntlet (:mod:`ncl_nav.experiments.gauntlet`), on novel buildings: NCL and
vision-only, each adapted from one labelled support frame per domain, drive the same gauntlet
episodes with the shipped policy behind the mask shield; safe success and chair-leg contacts per
100 encounters are printed side by side; then the episode on which the two differ most is written
as one MP4 with the two runs side by side (camera + mask + shield sweep + lidar + map) and a PNG
of its last frame. Every episode is filmed while it is measured (``films/``), so the video is the
measured drive, not a replay; the perceptions run in parallel processes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from envs.config import ConfigError, check_bounds
from envs.domains import resolve_domains
from ncl_nav import MAX_EPISODE_STEPS
from ncl_nav.experiments.episodes import episode_plan, run_episodes, suite_plan
from ncl_nav.experiments.gauntlet import load_suite
from ncl_nav.nav.perception import perception_help, resolve_perception
from ncl_nav.nav.shield import SHIELD_MODES


@dataclass(frozen=True, kw_only=True)
class DemoConfig:
    """``ncl-nav demo``: the shipped policy with NCL and vision-only on the gauntlet → table, video, PNG."""

    episodes: int = field(default=10, metadata={"min": 1, "help": "episodes per perception"})
    suite: str | None = field(
        default="gauntlet",
        metadata={"help": "episode suite (spread over its tiers); empty: --episodes drawn from --domains"},
    )
    seed: int = field(default=100, metadata={"min": 0, "help": "first episode seed"})
    domains: str = field(default="novel", metadata={"help": "names, groups or domain files (without a suite)"})
    perceptions: tuple[str, ...] = field(default=("ncl", "vision"), metadata={"help": perception_help})
    shield: str = field(default="mask", metadata={"choices": SHIELD_MODES, "help": "safety shield"})
    threads: int = field(default=2, metadata={"min": 1, "help": "torch CPU threads, shared by the workers"})
    workers: int = field(default=2, metadata={"min": 1, "help": "perceptions driven in parallel processes"})
    policy: str | None = field(default=None, metadata={"help": "policy (default: shipped)"})
    max_steps: int = field(default=MAX_EPISODE_STEPS, metadata={"min": 1, "help": "episode step limit"})
    out: str = field(default="runs/demo", metadata={"help": "output directory"})

    def __post_init__(self):
        check_bounds(self)
        if not self.perceptions:
            raise ConfigError(f"perceptions must name at least one; {perception_help()}")
        for p in self.perceptions:
            resolve_perception(p)
        if self.suite:
            load_suite(self.suite)


def demo_plan(config: DemoConfig) -> list:
    """The demo's episodes: ``episodes`` of the suite spread evenly over it (its tiers and domains
    are stored in blocks), or drawn from the domains."""
    if not config.suite:
        return episode_plan(tuple(resolve_domains(config.domains)), config.episodes, config.seed)
    plan = suite_plan(load_suite(config.suite), config.seed)
    idx = np.linspace(0, len(plan) - 1, min(config.episodes, len(plan))).round().astype(int)
    return [plan[i] for i in dict.fromkeys(idx.tolist())]


def _differs(a: dict, b: dict) -> float:
    """How much two records of one episode differ (0: alike): safety first, then success."""
    return (
        2.0 * (a["safe_success"] != b["safe_success"])
        + (a["success"] != b["success"])
        + 0.01 * abs(a["steps"] - b["steps"])
    )


def _drive(job: tuple) -> list[dict]:
    """One perception through the plan (a worker process): the records, and every episode filmed
    to ``<films>/<perception>-<index>.mp4`` as it is measured (so the video is the measured run)."""
    import gymnasium as gym
    import torch

    import ncl_nav  # noqa: F401
    from ncl_nav.rl.policy import Policy, resolve_policy

    perception, policy, plan, domains, shield, max_steps, threads, films = job
    torch.set_num_threads(threads)
    pol = Policy(resolve_policy(policy))
    env = gym.make(
        "NCLIndoorNav-v0",
        config=pol.config.env_config,
        sensors=pol.config.sensors,  # the sensors the policy was trained on
        perception=resolve_perception(perception),
        shield=shield,
        domains=domains,
        render_mode="rgb_array",
        max_episode_steps=max_steps,
    )
    writer = {}

    def film(index: int) -> None:
        frame = _label(env.render(), perception)
        if index not in writer:
            writer.clear()
            h, w = frame.shape[:2]
            path = str(Path(films) / f"{perception}-{index}.mp4")
            writer[index] = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), 10, (w, h))
        writer[index].write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))

    def close(_record) -> None:
        for w in writer.values():
            w.release()
        writer.clear()

    try:
        return run_episodes(
            env, lambda o: pol.act(o, env.observation_space, env.action_space), plan, close, film, begin=pol.reset
        )
    finally:
        close(None)
        env.close()


def _frames(path: Path) -> list[np.ndarray]:
    cap, out = cv2.VideoCapture(str(path)), []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        out.append(frame)
    cap.release()
    return out


def run_demo(config: DemoConfig) -> dict:
    """Run the demo; writes ``episode.mp4`` and ``episode.png`` under ``config.out`` (and each
    perception's episodes under ``films/``). The perceptions run in parallel processes."""
    from concurrent.futures import ProcessPoolExecutor

    from ncl_nav.experiments.stats import summarise

    out = Path(config.out)
    films = out / "films"
    films.mkdir(parents=True, exist_ok=True)
    plan = demo_plan(config)
    if config.suite:
        domains = tuple(resolve_domains(",".join(dict.fromkeys(str(ep["domain"]) for _, ep in plan))))
    else:
        domains = tuple(resolve_domains(config.domains))
    t0 = time.perf_counter()
    workers = min(config.workers, len(config.perceptions))
    threads = max(1, config.threads // workers)
    jobs = [
        (p, config.policy, plan, domains, config.shield, config.max_steps, threads, str(films))
        for p in config.perceptions
    ]
    if workers > 1:
        with ProcessPoolExecutor(workers) as ex:
            records = list(ex.map(_drive, jobs))
    else:
        records = [_drive(j) for j in jobs]
    results = {p: {"summary": summarise(r), "episodes": r} for p, r in zip(config.perceptions, records)}
    # The episode the perceptions disagree on most, side by side.
    first, *rest = config.perceptions
    pick = max(
        range(len(plan)),
        key=lambda i: sum(_differs(results[first]["episodes"][i], results[q]["episodes"][i]) for q in rest),
    )
    clips = [_frames(films / f"{p}-{pick}.mp4") for p in config.perceptions]
    n = max(len(c) for c in clips) if all(clips) else 0  # an unreadable clip: no video, not a crash
    side = [np.concatenate([c[min(i, len(c) - 1)] for c in clips], axis=1) for i in range(n)] if n else []
    video = out / "episode.mp4"
    if side:
        h, w = side[0].shape[:2]
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10, (w, h))
        for f in side:
            writer.write(f)
        writer.release()
        cv2.imwrite(str(out / "episode.png"), side[-1])
    seed, item = plan[pick]
    return {
        "results": results,
        "seconds": time.perf_counter() - t0,
        "video": str(video),
        "png": str(out / "episode.png"),
        "frames": len(side),
        "filmed": {"index": pick, "seed": seed, "tier": item.get("tier") if isinstance(item, dict) else None},
        "plan": [(s, d.get("domain") if isinstance(d, dict) else getattr(d, "name", d)) for s, d in plan],
    }


def _label(frame: np.ndarray, text: str) -> np.ndarray:
    frame = frame.copy()
    cv2.putText(frame, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 0), 1, cv2.LINE_AA)
    return frame


def report_lines(result: dict) -> list[str]:
    """The demo's comparison table, one line per perception."""
    lines = [
        f"{'perception':<10} {'success':>8} {'safe success':>13} {'chair-leg contacts / 100 encounters':>36} "
        f"{'collisions':>11} {'SPL':>6}"
    ]
    for p, r in result["results"].items():
        s = r["summary"]
        n = s["episodes"]
        legs = s["chair_leg_contacts_per_100_encounters"]
        per = f"{legs['value']:.1f} ({legs['contacts']}/{legs['encounters']})" if legs["encounters"] else "– (0 met)"
        lines.append(
            f"{p:<10} {s['success']['count']:>4}/{n:<3} {s['safe_success']['count']:>9}/{n:<3} {per:>36} "
            f"{s['collision']['count']:>7}/{n:<3} {s['spl']['value']:>6.3f}"
        )
    f = result["filmed"]
    lines.append(
        f"wrote {result['video']} ({result['frames']} frames, episode {f['index']}"
        + (f", tier {f['tier']}" if f["tier"] else "")
        + f", side by side) and {result['png']} in {result['seconds']:.0f} s"
    )
    return lines
