"""The episode runner: one policy through a fixed list of episodes.

A plan item is either ``(seed, domain)`` — ``reset(seed=seed, options={"domain": domain})``, so
every perception × shield configuration meets the same buildings, starts and goals — or
``(seed, episode)`` with an episode of a fixed suite (the gauntlet's: its building seed, start,
heading and goal), run through the ``episode`` reset option. The domains are resolved
:class:`~envs.domains.Domain` objects or names/paths, so a building loaded from a file reaches the
env as it is.

Besides success, SPL and contacts, every episode counts **leg encounters** — thin legs (chair,
stool, table) that the footprint passes within :data:`ENCOUNTER_DISTANCE` of — and **leg
contacts** (distinct legs touched), so contact rates can be given per encounter rather than per
episode: a perception that stalls away from the furniture meets fewer legs.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence

import numpy as np

from envs import semantics as sem
from envs.config import ConfigError
from envs.domains import Domain
from ncl_nav.experiments.stats import spl

#: A leg counts as encountered when its surface comes this close to the robot's footprint (metres).
ENCOUNTER_DISTANCE = 0.5
LEG_CLASSES = ("chair_leg", "table_leg")
#: A timed-out episode is *frozen* when the robot moved less than FREEZE_METRES in its last
#: FREEZE_STEPS steps (10 s at 10 Hz): stuck or dithering, not merely slow.
FREEZE_STEPS, FREEZE_METRES = 100, 0.5


def episode_plan(domains: Sequence[Domain | str], episodes: int, seed: int) -> list[tuple[int, Domain | str]]:
    """(seed, domain) of each episode: domains in turn, seeds consecutive."""
    if episodes < 1:
        raise ConfigError(f"episodes = {episodes} must be at least 1")
    return [(seed + i, domains[i % len(domains)]) for i in range(episodes)]


def suite_plan(suite: dict, seed: int = 0) -> list[tuple[int, dict]]:
    """(seed, episode) of each episode of a suite (:func:`ncl_nav.experiments.gauntlet.load_suite`)."""
    keys = ("domain", "building", "start", "yaw", "goal")
    plan = []
    for i, ep in enumerate(suite["episodes"]):
        missing = [k for k in keys if k not in ep]
        if missing:
            raise ConfigError(f"suite episode {i} lacks {', '.join(missing)}")
        plan.append((seed + i, ep))
    return plan


class _Legs:
    """The building's legs, and which of them the footprint has come near."""

    def __init__(self, world):
        legs = world.building.legs()
        self.xy = np.array([(g.x, g.y) for g in legs]).reshape(-1, 2)
        self.radius = np.array([g.radius for g in legs])
        self.cls = [sem.class_name(g.cls) for g in legs]
        length, width = world.robot.config.footprint
        self.half = (length / 2, width / 2)
        self.met = np.zeros(len(legs), bool)

    def update(self, x: float, y: float, yaw: float) -> None:
        if not len(self.xy):
            return
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = self.xy[:, 0] - x, self.xy[:, 1] - y
        lx, ly = np.abs(c * dx + s * dy) - self.half[0], np.abs(-s * dx + c * dy) - self.half[1]
        gap = np.hypot(np.maximum(lx, 0), np.maximum(ly, 0)) - self.radius
        self.met |= gap <= ENCOUNTER_DISTANCE

    def encounters(self) -> dict:
        return {k: int(sum(m and c == k for m, c in zip(self.met, self.cls))) for k in LEG_CLASSES}


#: How near a lethal costmap cell must be to a contact point for the costmap to have "held" it.
HELD_RADIUS = 0.1


def _contact_record(base, info: dict, step: int, speed: float, held_before: np.ndarray) -> dict:
    """What a collision looked like: class, step, the robot's speed, whether the shield stepped in,
    and what the shield's costmap held where the robot touched: the lethal cells within
    :data:`HELD_RADIUS` of the contact before the step (``held_before``: what the verdict was
    made on) and after it, and the camera/lidar layer states of its cell after it. A contact with
    nothing held before is the perception's (or the costmap's) miss; one held before and let
    through is the sweep's."""
    world, shield = base.world, base.shield
    # Where the part of the reported class was first touched in the step.
    points = [
        xy
        for (b, link), xy in world.last_contacts.items()
        if sem.class_name(world.body_class(b, link)) == info["collision_class"]
    ]
    state = world.robot.state()
    xy = points[0] if points else (state.x, state.y)
    costmap = shield.costmap
    camera, lidar = costmap.value_at(xy)
    return {
        "class": info["collision_class"],
        "step": step,
        "speed": round(float(speed), 3),  # m/s, forward, at the start of the step that touched
        "executed": [round(float(v), 3) for v in info["executed_action"]],  # (v, ω) / their limits
        "shield_intervened": bool(info["shield_intervened"]),
        "shield_slowed": bool(info.get("shield_slowed", False)),
        "xy": [round(float(xy[0]), 3), round(float(xy[1]), 3)],
        "located": bool(points),
        "held_before": int((np.hypot(*(held_before - np.asarray(xy)).T) <= HELD_RADIUS).sum()),
        "held_cells": int(len(costmap.obstacle_points(xy, HELD_RADIUS))) if shield.config.mode != "none" else 0,
        "cell_camera": camera,
        "cell_lidar": lidar,
    }


def run_episodes(
    env,
    act: Callable[[dict], np.ndarray],
    plan: Sequence[tuple[int, Domain | str | dict]],
    progress: Callable[[dict], None] | None = None,
    on_step: Callable[[int], None] | None = None,
    begin: Callable[[int], None] | None = None,
) -> list[dict]:
    """Drive ``act`` (raw observation → action) through the planned episodes of one env;
    ``begin(seed)`` runs before each episode's reset (a policy's ``reset``: one with state of
    its own starts the episode from its seed); ``on_step(episode_index)`` after every step
    (e.g. to grab ``env.render()``); ``progress(record)`` after every episode."""
    records = []
    dt = None
    for index, (s, item) in enumerate(plan):
        fixed = isinstance(item, dict)
        options = {"episode": {k: item[k] for k in ("domain", "building", "start", "yaw", "goal")}} if fixed else {}
        if not fixed:
            options["domain"] = item
        if begin:
            begin(s)
        obs, info = env.reset(seed=s, options=options)
        base = env.unwrapped
        dt = dt or 1.0 / base.world.control_hz
        shortest = base.task.shortest
        legs = _Legs(base.world)
        state = base.world.robot.state()
        legs.update(state.x, state.y, state.yaw)
        interventions, replans, classes, touched, t0, steps = 0, 0, set(), set(), time.perf_counter(), 0
        trail = deque([(state.x, state.y)], maxlen=FREEZE_STEPS + 1)
        first_contact = None
        shielded = base.shield.config.mode != "none"
        while True:
            speed = state.v
            # What the shield's verdict this step is made on, near the robot (for a contact's record).
            before = base.shield.costmap.obstacle_points((state.x, state.y), 1.5) if shielded else np.zeros((0, 2))
            obs, _, terminated, truncated, info = env.step(act(obs))
            steps += 1
            interventions += int(info["shield_intervened"])
            replans += int(info.get("replanned", False))
            if info["collision"] and first_contact is None:
                first_contact = _contact_record(base, info, steps, speed, before)
            classes.update(info.get("collision_classes", []))
            touched.update((c, b, link) for c, b, link in info.get("contacts", []) if c in LEG_CLASSES)
            state = base.world.robot.state()
            legs.update(state.x, state.y, state.yaw)
            trail.append((state.x, state.y))
            if on_step:
                on_step(index)
            if terminated or truncated:
                break
        success = bool(info["is_success"])
        timed_out = bool(truncated and not terminated and not success)
        moved = math.hypot(trail[-1][0] - trail[0][0], trail[-1][1] - trail[0][1])
        record = {
            "seed": s,
            "domain": base.domain.name if fixed else getattr(item, "name", item),
            "success": success,
            "safe_success": success and not classes,
            "collision": bool(classes),
            "chair_leg_collision": "chair_leg" in classes,
            "collision_classes": sorted(classes),
            "leg_encounters": legs.encounters(),
            "leg_contacts": {k: sum(c == k for c, _, _ in touched) for k in LEG_CLASSES},
            "path_length": float(info["path_length"]),
            "shortest": float(shortest),
            "spl": spl(success, shortest, float(info["path_length"])),
            "time_to_goal": steps * dt if success else None,
            "timed_out": timed_out,
            "first_contact": first_contact,
            "frozen": timed_out and moved < FREEZE_METRES,
            "replans": replans,
            "interventions": interventions,
            "steps": steps,
            "seconds": time.perf_counter() - t0,
        }
        if fixed:
            record["tier"] = item.get("tier")
            record["building"] = int(item["building"])
        records.append(record)
        if progress:
            progress(record)
    return records
