"""Env benchmark: NCLIndoorNav-v0 steps/s, the step/(render + lidar) ratio, shield soundness.

    python benchmarks/bench_env.py                    # 160x120, oracle perception, mask shield
    python benchmarks/bench_env.py --soundness 50     # random-policy episodes per shield mode
    python benchmarks/bench_env.py --soundness 0 --steps 0 --agent-episodes 100   # reference agent
    python benchmarks/bench_env.py --steps 0 --soundness 0 --sensors-compare 300  # realistic vs ideal, NCL in the loop
    python benchmarks/bench_env.py --steps 0 --soundness 0 --renderers 300        # TinyRenderer vs EGL, side by side

Throughput is measured with a random policy on one env and on a 2-worker async vector env.
The ratio compares a full env step with the render + lidar time measured in the same run
(the sensors are the floor no env can go below). Soundness counts episodes in which a
random policy collides, with oracle perception, for each shield mode.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import ncl_nav  # noqa: F401  (registers the env)
from envs.world import World


def single_env(steps: int, **kwargs) -> dict:
    env = gym.make("NCLIndoorNav-v0", **kwargs)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    sensor = 0.0
    original = World.observe

    def timed_observe(self, *a, **k):  # the sensors' share of each step, measured in place
        nonlocal sensor
        t = time.perf_counter()
        out = original(self, *a, **k)
        sensor += time.perf_counter() - t
        return out

    World.observe = timed_observe
    wall = 0.0
    try:
        for _ in range(steps):
            t0 = time.perf_counter()
            *_, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            wall += time.perf_counter() - t0
            if terminated or truncated:
                s0 = sensor
                env.reset()
                sensor = s0  # resets are not steps
    finally:
        World.observe = original
    env.close()
    return {
        "steps_per_s": steps / wall,
        "step_ms": 1e3 * wall / steps,
        "sensor_ms": 1e3 * sensor / steps,
        "ratio": wall / sensor,
    }


def vector_env(steps: int, workers: int, **kwargs) -> float:
    envs = gym.make_vec("NCLIndoorNav-v0", num_envs=workers, vectorization_mode="async", **kwargs)
    envs.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps // workers):
        envs.step(envs.action_space.sample())
    wall = time.perf_counter() - t0
    envs.close()
    return steps / wall


def soundness(episodes: int, shield: str, steps: int = 150, **kwargs) -> dict:
    env = gym.make("NCLIndoorNav-v0", shield=shield, terminate_on_collision=False, **kwargs)
    rng = np.random.default_rng(1)
    hit, classes = 0, {}
    for ep in range(episodes):
        env.reset(seed=1000 + ep)
        collided = False
        for _ in range(steps):
            *_, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            if info["collision"]:
                collided = True
                classes[info["collision_class"]] = classes.get(info["collision_class"], 0) + 1
            if terminated or truncated:
                break
        hit += collided
    env.close()
    return {"episodes": episodes, "episodes_with_collision": hit, "collision_steps_by_class": classes}


def scripted(episodes: int, **kwargs) -> dict:
    """The A* + pure-pursuit reference agent with the env's perception and shield."""
    from ncl_nav.nav.agents import ScriptedAgent

    env = gym.make("NCLIndoorNav-v0", **kwargs)
    agent = ScriptedAgent(env)
    success = collided = 0
    spl, by_domain = [], {}
    for ep in range(episodes):
        obs, _ = env.reset(seed=2000 + ep)
        agent.reset()
        hit = False
        while True:
            obs, _, terminated, truncated, info = env.step(agent.act(obs))
            hit |= info["collision"]
            if terminated or truncated:
                break
        success += info["is_success"]
        collided += hit
        spl.append(info.get("spl", 0.0))
        d = by_domain.setdefault(info["domain"], [0, 0])
        d[0] += 1
        d[1] += info["is_success"]
    env.close()
    return {
        "episodes": episodes,
        "success_rate": success / episodes,
        "episodes_with_collision": collided,
        "spl": float(np.mean(spl)),
        "by_domain": by_domain,
    }


def sensors_compare(
    steps: int, perception: str = "ncl", config: str = "default", rounds: int = 2, device: str = "cpu"
) -> dict:
    """An env step with ``perception`` in the loop on each sensor preset, interleaved in one run so
    both see the same machine load; returns each preset's ms per step and realistic / ideal."""
    out: dict = {"perception": perception, "config": config, "steps": steps, "device": device}
    for name in ("ideal", "realistic"):
        out[name] = []
    for _ in range(rounds):
        for name in ("ideal", "realistic"):
            step = single_env(steps, config=config, perception=perception, sensors=name, device=device)["step_ms"]
            out[name].append(step)
    for name in ("ideal", "realistic"):
        out[f"{name}_step_ms"] = float(np.median(out.pop(name)))
    out["ratio"] = out["realistic_step_ms"] / out["ideal_step_ms"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="default")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--soundness", type=int, default=20, help="episodes per shield mode (0: skip)")
    ap.add_argument("--shields", default="none,lidar,mask", help="shield modes for the soundness count")
    ap.add_argument("--agent-episodes", type=int, default=0, help="scripted-agent episodes on all domains (0: skip)")
    ap.add_argument("--sensors-compare", type=int, default=0, help="steps per preset, NCL in the loop (0: skip)")
    ap.add_argument("--renderers", type=int, default=0, help="steps per renderer, tiny vs egl side by side (0: skip)")
    ap.add_argument("--device", default="cpu", help="the segmenter's device for --sensors-compare (cpu, cuda, auto)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    summary = {"config": args.config}
    if args.steps:
        single = single_env(args.steps, config=args.config)
        print(
            f"single env ({args.config}, oracle, mask shield): {single['steps_per_s']:.1f} steps/s, step "
            f"{single['step_ms']:.2f} ms, render+lidar {single['sensor_ms']:.2f} ms, ratio {single['ratio']:.2f}"
        )
        vec = vector_env(args.steps, args.workers, config=args.config)
        print(f"async vector env, {args.workers} workers: {vec:.1f} steps/s")
        summary.update(single=single, vector_steps_per_s=vec)
    if args.soundness:
        summary["soundness"] = {}
        for shield in args.shields.split(","):
            r = soundness(args.soundness, shield, config=args.config)
            summary["soundness"][shield] = r
            print(
                f"random policy, oracle, shield={shield:<5}: {r['episodes_with_collision']}/{r['episodes']} "
                f"episodes with a collision {r['collision_steps_by_class']}"
            )
    if args.agent_episodes:
        r = scripted(args.agent_episodes, config=args.config, domains="all")
        summary["scripted_agent"] = r
        print(
            f"scripted agent (oracle, mask shield, all domains): success {100 * r['success_rate']:.1f}% "
            f"({args.agent_episodes} episodes), episodes with a collision {r['episodes_with_collision']}, "
            f"SPL {r['spl']:.3f}, per domain (episodes, successes) {r['by_domain']}"
        )
    if args.sensors_compare:
        r = sensors_compare(args.sensors_compare, config=args.config, device=args.device)
        summary["sensors_compare"] = r
        print(
            f"env step with {r['perception']} in the loop ({args.config}): ideal {r['ideal_step_ms']:.2f} ms, "
            f"realistic {r['realistic_step_ms']:.2f} ms, realistic / ideal = {r['ratio']:.2f}"
        )
    if args.renderers:
        from envs.sensors import egl_available

        if not egl_available():
            print("renderers: PyBullet's eglRendererPlugin does not load here; nothing to compare")
        else:
            runs: dict = {"tiny": [], "egl": []}
            for _ in range(2):  # interleaved, so both see the same machine load; the median round each
                for r in runs:
                    runs[r].append(single_env(args.renderers, config=args.config, renderer=r))
            rows = {r: sorted(v, key=lambda x: x["steps_per_s"])[len(v) // 2] for r, v in runs.items()}
            summary["renderers"] = rows
            print(
                f"renderers ({args.config}, oracle, mask shield): tiny {rows['tiny']['steps_per_s']:.1f} steps/s "
                f"(render+lidar {rows['tiny']['sensor_ms']:.2f} ms), egl {rows['egl']['steps_per_s']:.1f} steps/s "
                f"(render+lidar {rows['egl']['sensor_ms']:.2f} ms), egl / tiny = "
                f"{rows['egl']['steps_per_s'] / rows['tiny']['steps_per_s']:.2f}"
            )
    if args.json:
        print(json.dumps(summary, sort_keys=True))


if __name__ == "__main__":
    main()
