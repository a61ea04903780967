"""PPO training throughput with each perception in the loop (2 SubprocVecEnv workers).

    python benchmarks/bench_ppo.py                       # oracle, ncl, vision, panet
    python benchmarks/bench_ppo.py --perceptions oracle,ncl --timesteps 4096

Each perception trains a fresh PPO agent for ``--timesteps`` steps (fast preset, mask
shield, no evaluation callback) and reports env steps per second including PPO's updates,
then the ratio to oracle perception measured in the same run. Goal from issue 5: NCL in the
loop ≥ 70 % of oracle's throughput.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

from ncl_nav.ppo import TrainConfig, train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--perceptions", default="oracle,ncl,vision,panet")
    ap.add_argument("--timesteps", type=int, default=4096)
    ap.add_argument("--n-envs", type=int, default=2)
    args = ap.parse_args()
    rows = []
    for p in args.perceptions.split(","):
        config = TrainConfig(perception=p, timesteps=args.timesteps, n_envs=args.n_envs, eval_every=10**9,
                             checkpoint_every=10**9)
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            model = train(config, out, progress_bar=False, verbose=0)
            wall = time.perf_counter() - t0
        rows.append({"perception": p, "timesteps": model.num_timesteps, "seconds": wall,
                     "steps_per_second": model.num_timesteps / wall})
    base = next((r["steps_per_second"] for r in rows if r["perception"] == "oracle"), None)
    print(f"{'perception':<10} {'steps/s':>8} {'ratio to oracle':>16}")
    for r in rows:
        r["ratio_to_oracle"] = r["steps_per_second"] / base if base else None
        ratio = f"{r['ratio_to_oracle']:.2f}" if base else "–"
        print(f"{r['perception']:<10} {r['steps_per_second']:>8.1f} {ratio:>16}")
    print(json.dumps({"n_envs": args.n_envs, "timesteps": args.timesteps, "rows": rows}))


if __name__ == "__main__":
    main()
