"""Which shield rule freezes the robot: rerun the frozen episodes of a safety benchmark (oracle +
mask shield, shipped or given policy) with one rule of the shield relaxed or swapped.

    python benchmarks/freeze_rules.py runs/sound/unseen5/safety.json --variant reverse-any
    python benchmarks/freeze_rules.py runs/sound/unseen5/safety.json --variant old-margin
    python benchmarks/freeze_rules.py runs/sound/unseen5/safety.json --variant goal-fallback
    python benchmarks/freeze_rules.py runs/sound/unseen5/safety.json --variant no-replan

``reverse-any``: a reverse is judged by the sweep alone, not also by whether it backs onto floor
known to be free. ``old-margin``: an obstacle already inside the margin is checked against the
bare footprint for every motion (the rule of 710faf6), not "never closer". ``goal-fallback``: a
rejected command becomes the admissible candidate of the old small set that ends nearest the
waypoint (the fallback before RESULTS_VERSION 6), not the one nearest the command.
``no-replan``: the waypoint keeps the map's route (``replan_after`` 0). ``none``: the shield as it
is now (on a run made with the same shield, a control: the episodes are deterministic on one
machine, so all of them freeze again).

An ablation, not a shield option: the rules are swapped by patching :class:`Shield` in this
process. The episodes are those of the run's plan (``episodes``, ``domains``, ``seed``; not suites).
"""

from __future__ import annotations

import argparse
import json
import math

import gymnasium as gym
import numpy as np
import torch

import ncl_nav  # noqa: F401
from envs.domains import resolve_domains
from ncl_nav.experiments.episodes import episode_plan, run_episodes
from ncl_nav.nav import replan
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


def _goal_fallback(self, v: float, omega: float, pose, goal_xy) -> tuple[float, float]:
    rc = self.robot
    candidates = [(v * 0.5, omega), (v * 0.25, omega), (0.0, omega)]
    candidates += [(0.0, f * rc.max_angular) for f in (0.5, -0.5, 1.0, -1.0)]
    moving = [(cv, cw) for cv, cw in candidates if abs(cv) > 1e-6 or abs(cw) >= 0.25 * rc.max_angular]
    back = -0.25 * rc.max_linear
    reverse = [(back, 0.0), (back, 0.5 * rc.max_angular), (back, -0.5 * rc.max_angular)]
    best, best_d = (0.0, 0.0), math.inf
    for group in (moving, reverse):
        for cv, cw in group:
            if self.admissible(cv, cw, pose):
                end = self.sweep(cv, cw, pose)[-1]
                bearing = math.atan2(goal_xy[1] - end[1], goal_xy[0] - end[0]) - end[2]
                d = math.hypot(goal_xy[0] - end[0], goal_xy[1] - end[1]) - 0.1 * math.cos(bearing)
                if d < best_d:
                    best, best_d = (cv, cw), d
        if best_d < math.inf:
            break
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="a safety.json written by `ncl-nav benchmark safety` (not a suite run)")
    ap.add_argument(
        "--variant", choices=("none", "reverse-any", "old-margin", "goal-fallback", "no-replan"), required=True
    )
    ap.add_argument("--policy", default=None, help="policy (default: the shipped one)")
    args = ap.parse_args()
    if args.variant == "reverse-any":
        sh.Shield._rear_known = lambda self, poses: True
    elif args.variant == "old-margin":
        sh.Shield.admissible = _old_margin
    elif args.variant == "goal-fallback":
        sh.Shield._fallback = _goal_fallback
    elif args.variant == "no-replan":
        replan.StuckDetector.update = lambda self, xy, intervened: False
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
    act = lambda o: pol.act(o, env.observation_space, env.action_space)  # noqa: E731
    recs = run_episodes(env, act, [plan[i] for i in frozen], begin=pol.reset)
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
