"""``ncl-nav demo``: the main job on shipped defaults, no training.

Novel buildings; NCL and vision-only each adapted from one labelled support frame per
domain; the shipped policy drives a few shielded episodes with each perception on the same
episodes; the comparison (success, collisions, chair-leg collisions) is printed; one NCL
episode is written as an MP4 of composite renders (camera + mask + lidar + top-down path)
and a PNG of its last frame.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2


def run_demo(out: str | Path = "runs/demo", episodes: int = 4, seed: int = 100, domains: str = "novel",
             perceptions: tuple[str, ...] = ("ncl", "vision"), policy: str | None = None,
             max_steps: int = 500) -> dict:
    import gymnasium as gym
    import torch

    import ncl_nav  # noqa: F401
    from envs.domains import resolve_domains
    from ncl_nav.evaluation import episode_plan, run_episodes, summarise
    from ncl_nav.experiments import resolve_policy
    from ncl_nav.ppo import Policy

    torch.set_num_threads(2)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pol = Policy(resolve_policy(policy))
    plan = episode_plan([d.name for d in resolve_domains(domains)], episodes, seed)
    results, frames = {}, []
    t0 = time.perf_counter()
    for p in perceptions:
        env = gym.make("NCLIndoorNav-v0", config=pol.config.env_config, perception=p, shield="mask",
                       domains=domains, render_mode="rgb_array", max_episode_steps=max_steps)
        grab = (lambda i: frames.append(env.render()) if i == 0 else None) if p == perceptions[0] else None
        recs = run_episodes(env, lambda o: pol.act(o, env.observation_space, env.action_space), plan, on_step=grab)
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
    return {"results": results, "seconds": time.perf_counter() - t0, "video": str(video),
            "png": str(out / "episode.png"), "frames": len(frames), "plan": plan}


def report_lines(result: dict) -> list[str]:
    lines = [f"{'perception':<10} {'success':>8} {'collisions':>11} {'chair-leg collisions':>21} {'SPL':>6}"]
    for p, r in result["results"].items():
        s = r["summary"]
        lines.append(f"{p:<10} {s['success']['count']:>4}/{s['episodes']:<3} {s['collision']['count']:>7}/{s['episodes']:<3}"
                     f" {s['chair_leg_collision']['count']:>17}/{s['episodes']:<3} {s['spl']['value']:>6.3f}")
    lines.append(f"wrote {result['video']} ({result['frames']} frames) and {result['png']} in {result['seconds']:.0f} s")
    return lines
