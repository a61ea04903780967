"""Env benchmark: NCLIndoorNav-v0 steps/s, the step/(render + lidar) ratio, shield soundness.

    python benchmarks/bench_env.py                    # 160x120, oracle perception, mask shield
    python benchmarks/bench_env.py --soundness 50     # random-policy episodes per shield mode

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
    return {"steps_per_s": steps / wall, "step_ms": 1e3 * wall / steps, "sensor_ms": 1e3 * sensor / steps,
            "ratio": wall / sensor}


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="default")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--soundness", type=int, default=20, help="episodes per shield mode (0: skip)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    summary = {"config": args.config}
    single = single_env(args.steps, config=args.config)
    print(f"single env ({args.config}, oracle, mask shield): {single['steps_per_s']:.1f} steps/s, "
          f"step {single['step_ms']:.2f} ms, render+lidar {single['sensor_ms']:.2f} ms, ratio {single['ratio']:.2f}")
    vec = vector_env(args.steps, args.workers, config=args.config)
    print(f"async vector env, {args.workers} workers: {vec:.1f} steps/s")
    summary.update(single=single, vector_steps_per_s=vec)
    if args.soundness:
        summary["soundness"] = {}
        for shield in ("none", "lidar", "mask"):
            r = soundness(args.soundness, shield, config=args.config)
            summary["soundness"][shield] = r
            print(f"random policy, oracle, shield={shield:<5}: {r['episodes_with_collision']}/{r['episodes']} "
                  f"episodes with a collision {r['collision_steps_by_class']}")
    if args.json:
        print(json.dumps(summary, sort_keys=True))


if __name__ == "__main__":
    main()
