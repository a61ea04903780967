"""Which shield rule freezes the robot: rerun the frozen episodes of a safety benchmark (oracle +
mask shield, shipped or given policy) with one rule of the shield of 02a32b4 relaxed.

    python benchmarks/freeze_rules.py runs/sound/unseen5/safety.json --variant reverse-any
    python benchmarks/freeze_rules.py runs/sound/unseen5/safety.json --variant old-margin

``reverse-any``: a reverse is judged by the sweep alone, not also by whether it backs onto floor
known to be free. ``old-margin``: an obstacle already inside the margin is checked against the
bare footprint for every motion (the rule of 710faf6), not "never closer". ``none``: as measured
(a control: the episodes are deterministic on one machine, so all of them freeze again).

An ablation, not a shield option: the rules are swapped by patching :class:`Shield` in this
process. The episodes are those of the run's plan (``episodes``, ``domains``, ``seed``; not suites).
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np
import torch

import ncl_nav  # noqa: F401
from envs.domains import resolve_domains
from ncl_nav.experiments.episodes import episode_plan, run_episodes
from ncl_nav.nav import shield as sh
from ncl_nav.rl.policy import load_policy


def _old_margin(self, v: float, omega: float, pose) -> bool:
    if self.config.mode == "none":
        return True
    if v < 0.0 and not self._rear_known(self.sweep(v, omega, pose)):
        return False
    points = self._points
    if len(points) == 0:
        return True
    poses = self.sweep(v, omega, pose)
    lx, ly = self._local(points, poses)
    hx, hy = self.half
    m = self.config.margin
    lx0, ly0 = self._local(points, np.asarray(pose, float)[None])
    close = ((lx0 <= hx) & (ly0 <= hy))[0]
    return not bool(((lx <= np.where(close, hx - m, hx)[None]) & (ly <= np.where(close, hy - m, hy)[None])).any())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="a safety.json written by `ncl-nav benchmark safety` (not a suite run)")
    ap.add_argument("--variant", choices=("none", "reverse-any", "old-margin"), required=True)
    ap.add_argument("--policy", default=None, help="policy (default: the shipped one)")
    args = ap.parse_args()
    if args.variant == "reverse-any":
        sh.Shield._rear_known = lambda self, poses: True
    elif args.variant == "old-margin":
        sh.Shield.admissible = _old_margin
    torch.set_num_threads(1)
    report = json.load(open(args.run))
    if report.get("suite"):
        raise SystemExit("suite runs are not supported: rerun by plan only")
    run = next(r for r in report["runs"] if r["perception"] == "oracle" and r["shield"] == "mask")
    domains = tuple(resolve_domains(report["domains"]))
    plan = episode_plan(domains, report["episodes"], report["seed"])
    frozen = [i for i, e in enumerate(run["episodes"]) if e["frozen"]]
    pol = load_policy(args.policy, report["seed"])
    env = gym.make(
        "NCLIndoorNav-v0",
        config=pol.config.env_config,
        perception="oracle",
        shield="mask",
        domains=domains,
        sensors=pol.config.sensors,
        max_episode_steps=report["max_steps"],
    )
    recs = run_episodes(env, lambda o: pol.act(o, env.observation_space, env.action_space), [plan[i] for i in frozen])
    env.close()
    out = {
        "variant": args.variant,
        "frozen_before": len(frozen),
        "success": sum(r["success"] for r in recs),
        "frozen": sum(r["frozen"] for r in recs),
        "collisions": sum(r["collision"] for r in recs),
        "by_domain": {
            d: sum(r["success"] for r in recs if r["domain"] == d) for d in sorted({r["domain"] for r in recs})
        },
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
