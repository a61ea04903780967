"""Replay one benchmark episode and show what the shield knew where the robot first touched.

A collision's record (``first_contact`` in a benchmark's JSON) says what the costmap held near the
contact; this replays the episode with the same policy, perception and shield and says how it got
there: the last steps before the contact (pose, sideways slide, the policy's and the executed
command, whether the shield stepped in or slowed, the clearance it saw), every change of the
costmap cells at the contact point by which update made it (camera, lidar, footprint clearing), and
a picture of the costmap around the contact with the touched body's outline and the footprints.

    python benchmarks/trace_contact.py --policy benchmarks/policies/oracle-mask/seed0.safetensors \\
        --suite gauntlet --index 124 --out runs/trace/lobby124        # .txt + .png
    python benchmarks/trace_contact.py --domains benchmarks/domains/heldout/hotel.toml --episodes 80 \\
        --index 45 --shield seen_over=0.0   # a ShieldConfig field changed, to compare

``--index`` is the episode's position in the benchmark's plan (its record's ``seed`` with the
default first seed 0). Episodes are replayed one at a time in a fresh env. Since results version
14 that is the benchmark's episode step for step: a suite's episode starts in a new simulator and
the random policy draws from the episode's seed. Records of earlier versions part from their
replays (gauntlet lab 6 under version 13 reaches the goal at step 129 here and 133 in the suite
run: it followed lab 5 in the same building).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np

from envs import semantics as sem
from envs.domains import resolve_domains
from ncl_nav.experiments.episodes import episode_plan, suite_plan
from ncl_nav.experiments.gauntlet import load_suite
from ncl_nav.nav import costmap as costmap_module
from ncl_nav.nav.perception import resolve_perception
from ncl_nav.nav.shield import ShieldConfig
from ncl_nav.rl.policy import load_policy

STATES = {costmap_module.UNKNOWN: "unknown", costmap_module.FREE: "free", costmap_module.LETHAL: "obstacle"}


def _shield_config(ap: argparse.ArgumentParser, mode: str, items: list[str]) -> ShieldConfig:
    default = ShieldConfig()
    numbers = [f.name for f in dataclasses.fields(default) if isinstance(getattr(default, f.name), (int, float))]
    kw = {}
    for item in items:
        name, _, value = item.partition("=")
        if name not in numbers or not value:
            ap.error(f"--shield {item!r}: give FIELD=VALUE, FIELD one of {', '.join(numbers)}")
        kw[name] = type(getattr(default, name))(value)
    return ShieldConfig(mode, **kw)


def _episode(args) -> tuple[int, dict, tuple]:
    """(reset seed, reset options, the env's domains) of the episode at ``args.index``."""
    if args.suite:
        plan = suite_plan(load_suite(args.suite), args.seed)
        s, ep = plan[args.index]
        options = {"episode": {k: ep[k] for k in ("domain", "building", "start", "yaw", "goal")}}
        return s, options, tuple(resolve_domains(str(ep["domain"])))
    domains = tuple(resolve_domains(args.domains))
    s, domain = episode_plan(domains, args.episodes, args.seed)[args.index]
    return s, {"domain": domain}, domains


class _CellLog:
    """Every change of the costmap cells around a world point, with the update that made it."""

    def __init__(self, xy, radius: int):
        self.xy, self.radius, self.step, self.lines = np.asarray(xy, float), radius, 0, []
        self._saved = {}

    def _snap(self, cm):
        r = cm.resolution
        span = range(-self.radius, self.radius + 1)
        return {(dx, dy): cm.value_at(self.xy + (dx * r, dy * r)) for dx in span for dy in span}

    def install(self):
        for name in ("update_camera", "update_lidar", "clear_box", "follow"):
            orig = getattr(costmap_module.RollingCostmap, name)
            self._saved[name] = orig

            def wrapped(cm, *a, _orig=orig, _name=name, **k):
                before = self._snap(cm)
                out = _orig(cm, *a, **k)
                after = self._snap(cm)
                for d in sorted(before):
                    if before[d] != after[d]:
                        (c0, l0), (c1, l1) = before[d], after[d]
                        self.lines.append(
                            f"step {self.step:3d} {_name:13s} cell {d}: camera {STATES[c0]} -> {STATES[c1]}, "
                            f"lidar {STATES[l0]} -> {STATES[l1]}"
                        )
                return out

            setattr(costmap_module.RollingCostmap, name, wrapped)

    def remove(self):
        for name, orig in self._saved.items():
            setattr(costmap_module.RollingCostmap, name, orig)


def _run(args, shield, watch: _CellLog | None):
    """Drive the episode to its first contact (or its end); the steps' rows and the env."""
    import gymnasium as gym

    import ncl_nav  # noqa: F401

    pol = load_policy(args.policy, args.seed)
    s, options, domains = _episode(args)
    pol.reset(s)  # as the benchmark does before each episode
    env = gym.make(
        "NCLIndoorNav-v0",
        config=pol.config.env_config,
        perception=resolve_perception(args.perception),
        shield=shield,
        domains=domains,
        sensors=args.sensors or pol.config.sensors,
        max_episode_steps=args.max_steps,
    )
    obs, _ = env.reset(seed=s, options=options)
    base = env.unwrapped
    rows, info = [], {}
    for step in range(1, args.max_steps + 1):
        if watch:
            watch.step = step
        st = base.world.robot.state()
        action = pol.act(obs, env.observation_space, env.action_space)
        obs, _, terminated, truncated, info = env.step(action)
        after = base.world.robot.state()
        rows.append(
            {
                "step": step,
                "pose": (st.x, st.y, st.yaw),
                "v": st.v,
                "v_lat": st.v_lat,
                "proposed": [round(float(x), 3) for x in info["proposed_action"]],
                "executed": [round(float(x), 3) for x in info["executed_action"]],
                "intervened": bool(info["shield_intervened"]),
                "slowed": bool(info.get("shield_slowed")),
                "clearance": base.shield.clearance((after.x, after.y, after.yaw)),
            }
        )
        if info["collision"] or terminated or truncated:
            break
    return rows, info, env


def _picture(base, contact_xy, rows, path: Path, window: float = 3.0, px: int = 200) -> None:
    """The costmap around the contact (grey: camera free; red: camera obstacle; blue: lidar
    obstacle; white: never seen), the touched body's bounding boxes (green), the footprints at
    the start of the last 30 steps (that of the touching step black) and the contact (orange)."""
    import cv2

    from envs.bullet import p

    cm = base.shield.costmap
    (body, _link), _ = next(iter(base.world.last_contacts.items()))
    cid = base.world.client
    boxes = [p.getAABB(body, li, physicsClientId=cid) for li in range(-1, p.getNumJoints(body, physicsClientId=cid))]
    size = int(window * px)
    img = np.full((size, size, 3), 255, np.uint8)
    corner = np.asarray(contact_xy) - window / 2

    def at(xy):
        q = (np.asarray(xy, float) - corner) * px
        return int(q[0]), int(size - q[1])

    res = cm.resolution
    for layer, value, colour in (
        (cm.camera, costmap_module.FREE, (200, 200, 200)),
        (cm.camera, costmap_module.LETHAL, (0, 0, 255)),
        (cm.lidar, costmap_module.LETHAL, (255, 0, 0)),
    ):
        for r, c in zip(*np.nonzero(layer == value), strict=True):
            wx, wy = (c + cm.origin[0]) * res, (r + cm.origin[1]) * res
            if abs(wx - contact_xy[0]) < window / 2 + res and abs(wy - contact_xy[1]) < window / 2 + res:
                cv2.rectangle(img, at((wx, wy + res)), at((wx + res, wy)), colour, -1)
    for lo, hi in boxes:
        cv2.rectangle(img, at((lo[0], hi[1])), at((hi[0], lo[1])), (0, 160, 0), 2)
    hl, hw = (v / 2 for v in base.world.robot.config.collision_footprint)
    for row in rows[-30:]:
        x, y, yaw = row["pose"]
        c, s = math.cos(yaw), math.sin(yaw)
        pts = [(x + c * dx - s * dy, y + s * dx + c * dy) for dx, dy in ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))]
        colour = (0, 0, 0) if row is rows[-1] else (150, 100, 0)
        cv2.polylines(img, [np.array([at(q) for q in pts])], True, colour, 1)
    cv2.circle(img, at(contact_xy), 5, (0, 200, 255), -1)
    cv2.imwrite(str(path), img)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default=None, help="policy file (default: the shipped one)")
    ap.add_argument("--perception", default="oracle")
    ap.add_argument("--suite", default=None, help="a suite (gauntlet) ...")
    ap.add_argument("--domains", default=None, help="... or domains, episodes cycling over them")
    ap.add_argument("--episodes", type=int, default=200, help="the benchmark's episode count (with --domains)")
    ap.add_argument("--index", type=int, required=True, help="the episode's position in the plan")
    ap.add_argument("--seed", type=int, default=0, help="the benchmark's first episode seed")
    ap.add_argument("--sensors", default=None, help="sensor preset (default: the policy's own)")
    ap.add_argument("--mode", default="mask", help="shield mode")
    ap.add_argument("--shield", nargs="*", default=[], metavar="FIELD=VALUE", help="ShieldConfig fields to change")
    ap.add_argument("--max-steps", type=int, default=500)
    ap.add_argument("--steps", type=int, default=15, help="steps before the contact to list")
    ap.add_argument("--radius", type=int, default=1, help="cells around the contact whose history to list")
    ap.add_argument("--out", default=None, help="write OUT.txt and OUT.png")
    args = ap.parse_args()
    if bool(args.suite) == bool(args.domains):
        ap.error("give one of --suite or --domains")
    import torch

    torch.set_num_threads(1)
    shield = _shield_config(ap, args.mode, args.shield)
    rows, info, env = _run(args, shield, None)
    lines = [f"shield: {shield}"]
    if not info.get("collision"):
        lines.append(f"no contact: the episode ended at step {rows[-1]['step']}, success {info.get('is_success')}")
        print("\n".join(lines))
        if args.out:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.out).with_suffix(".txt").write_text("\n".join(lines) + "\n")
        env.close()
        return
    base = env.unwrapped
    contacts = [(sem.class_name(base.world.body_class(b, k)), xy) for (b, k), xy in base.world.last_contacts.items()]
    cls, xy = contacts[0]
    lines.append(f"first contact at step {rows[-1]['step']}: {cls} at ({xy[0]:.3f}, {xy[1]:.3f})")
    for r in rows[-args.steps :]:
        x, y, yaw = r["pose"]
        lines.append(
            f"  {r['step']:3d} pose ({x:.3f}, {y:.3f}, {yaw:+.3f}) v {r['v']:+.2f} slide {r['v_lat']:+.2f} m/s "
            f"policy {r['proposed']} executed {r['executed']} stepped in {r['intervened']} slowed {r['slowed']} "
            f"clearance after {r['clearance']:.3f} m"
        )
    # Replay once more with the cells at the contact watched (the same episode: same seeds).
    watch = _CellLog(xy, args.radius)
    watch.install()
    try:
        _, _, again = _run(args, shield, watch)
        again.close()
    finally:
        watch.remove()
    lines.append(f"history of the costmap cells within {args.radius} of the contact (cell (0, 0) holds it):")
    lines += ["  " + line for line in watch.lines] or ["  never changed: unknown in both layers"]
    text = "\n".join(lines)
    print(text)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_suffix(".txt").write_text(text + "\n")
        _picture(base, xy, rows, out.with_suffix(".png"))
        print(f"wrote {out.with_suffix('.txt')} and {out.with_suffix('.png')}")
    env.close()


if __name__ == "__main__":
    main()
