"""PPO training throughput with each perception in the loop (2 SubprocVecEnv workers).

    python benchmarks/bench_ppo.py                       # oracle, ncl, vision, panet
    python benchmarks/bench_ppo.py --perceptions oracle,ncl --timesteps 4096
    python benchmarks/bench_ppo.py --perceptions oracle,ncl --served ncl --device cuda   # where a GPU is

Each perception trains a fresh PPO agent for ``--timesteps`` steps (fast preset, mask
shield, no evaluation callback) and reports env steps per second including PPO's updates —
over the whole run (worker start-up, the segmenter's first adaptations) and in steady state
(from the end of the first rollout on) — then the ratio to oracle perception measured in
the same run, in steady state. Goal from issue 5: NCL in the
loop ≥ 70 % of oracle's throughput. A ``--served`` perception runs again with one segmenter in
the learner process predicting all workers' frames in batches
(:mod:`ncl_nav.nav.perception.served`); its row reports the mean frames per batch.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback

from ncl_nav.rl.config import TrainConfig
from ncl_nav.rl.ppo import train


class SteadyClock(BaseCallback):
    """Time and step count at the end of the first rollout and at the end of training."""

    def __init__(self):
        super().__init__()
        self.first = None

    def _on_rollout_end(self) -> None:
        if self.first is None:
            self.first = (time.perf_counter(), self.num_timesteps)

    def _on_step(self) -> bool:
        return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--perceptions", default="oracle,ncl,vision,panet")
    ap.add_argument("--timesteps", type=int, default=4096)
    ap.add_argument("--n-envs", type=int, default=2)
    ap.add_argument(
        "--served",
        default="",
        help="perceptions also run served: one segmenter in the learner process for all workers (row 'P served')",
    )
    ap.add_argument("--device", default="cpu", help="where PPO and the (served) segmenter run: cpu, cuda, auto")
    args = ap.parse_args()
    rows = []
    runs = [(p, "off") for p in args.perceptions.split(",")] + [(p, "on") for p in args.served.split(",") if p]
    for p, serve in runs:
        config = TrainConfig(
            perception=p,
            timesteps=args.timesteps,
            n_envs=args.n_envs,
            eval_every=10**9,
            checkpoint_every=10**9,
            serve_perception=serve,
            device=args.device,
        )
        with tempfile.TemporaryDirectory() as out:
            clock = SteadyClock()
            t0 = time.perf_counter()
            model = train(config, out, progress_bar=False, verbose=0, callbacks=[clock])
            t1 = time.perf_counter()
            served = Path(out, "perception_server.json")
            server = json.loads(served.read_text()) if served.is_file() else None
        first_t, first_n = clock.first
        rows.append(
            {
                "perception": p + (" served" if serve == "on" else ""),
                "timesteps": model.num_timesteps,
                "seconds": t1 - t0,
                "steps_per_second": model.num_timesteps / (t1 - t0),
                "steady_steps_per_second": (model.num_timesteps - first_n) / (t1 - first_t),
                "server": server,
            }
        )
    base = next((r["steady_steps_per_second"] for r in rows if r["perception"] == "oracle"), None)
    print(f"{'perception':<14} {'steps/s (all)':>14} {'steps/s (steady)':>17} {'ratio to oracle':>16} {'batch':>6}")
    for r in rows:
        r["ratio_to_oracle"] = r["steady_steps_per_second"] / base if base else None
        ratio = f"{r['ratio_to_oracle']:.2f}" if base else "–"
        batch = f"{r['server']['mean_batch']:.2f}" if r["server"] else "–"
        print(
            f"{r['perception']:<14} {r['steps_per_second']:>14.1f} {r['steady_steps_per_second']:>17.1f} "
            f"{ratio:>16} {batch:>6}"
        )
    print(json.dumps({"n_envs": args.n_envs, "timesteps": args.timesteps, "device": args.device, "rows": rows}))


if __name__ == "__main__":
    main()
