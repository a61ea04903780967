"""Collision-free recording drives through a building, like the paper's tele-operated runs.

The driver picks goals on the inflated occupancy grid, plans with A*, shortens the path
and follows it with pure pursuit on the physics-simulated robot. Frames are taken every
``frame_every`` control steps from the robot's real pose, so the camera moves as a driven
robot's does (not a floating camera). Contacts are counted; with the planner's clearance
they should stay at zero and the dataset manifest reports them.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from envs.config import check_bounds
from envs.planning import astar, clearance_cost, nearest_free
from envs.world import Frame, World


@dataclass(frozen=True)
class DriveConfig:
    """How the recording robot drives."""

    max_speed: float = field(default=0.8, metadata={"min": 0.01})  # m/s, a tele-operator's pace indoors
    lookahead: float = field(default=0.6, metadata={"min": 0.01})  # m
    # m kept beyond the robot's circumscribed radius when planning
    clearance: float = field(default=0.1, metadata={"min": 0.0})
    min_goal_distance: float = field(default=3.0, metadata={"min": 0.0})  # m
    # heading error above which the robot turns on the spot
    turn_in_place_deg: float = field(default=55.0, metadata={"min": 0.0, "max": 180.0})
    stuck_steps: int = field(default=40, metadata={"min": 1})  # control steps without progress before re-planning

    def __post_init__(self):
        check_bounds(self)


@dataclass
class DriveStats:
    """What a drive did: frames, distance, contacts, re-plans."""

    frames: int = 0
    steps: int = 0
    distance: float = 0.0
    contacts: int = 0
    replans: int = 0


def _angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def drive(
    world: World,
    rng: np.random.Generator,
    n_frames: int,
    frame_every: int = 1,
    config: DriveConfig | None = None,
    stats: DriveStats | None = None,
    sensor_rng: np.random.Generator | None = None,
) -> Iterator[Frame]:
    """Yield ``n_frames`` frames from a collision-free drive through ``world``'s building.

    ``rng`` plans the drive and, without ``sensor_rng``, also draws the sensor noise (so the
    route depends on what the sensors drew); with ``sensor_rng`` the sensors draw from it and the
    same seed drives the same route whatever the sensor models."""
    cfg = config or DriveConfig()
    stats = stats if stats is not None else DriveStats()
    grid = world.grid
    free = grid.free_space(world.robot.config.radius + cfg.clearance)
    clearance = grid.clearance()
    cost = clearance_cost(grid)
    x, y = grid.sample_free(free, rng)
    world.reset_robot(x, y, float(rng.uniform(-math.pi, math.pi)))
    path: list[tuple[float, float]] = []
    best, since_best, failures = math.inf, 0, 0
    while stats.frames < n_frames:
        if not path:
            path = _plan(world, free, cost, rng, cfg)
            stats.replans += 1
            best, since_best = math.inf, 0
            if not path:
                failures += 1
                if failures > 20:
                    raise RuntimeError(
                        f"no reachable goal in building {world.building.domain.name}"
                        f"/{world.building.seed}: the free floor is too small"
                    )
                continue
            failures = 0
        s = world.robot.state()
        command = pursue(path, (s.x, s.y, s.yaw), clearance[grid.world_to_cell(s.x, s.y)], cfg)
        if command is None:
            path = []
            continue
        touched = world.step(*command)
        stats.contacts += len(touched)
        stats.steps += 1
        s2 = world.robot.state()
        stats.distance += math.hypot(s2.x - s.x, s2.y - s.y)
        remaining = _remaining(path, s2.x, s2.y)
        if remaining < best - 0.05:
            best, since_best = remaining, 0
        else:
            since_best += 1
            if since_best > cfg.stuck_steps:
                path = []
        if stats.steps % frame_every == 0:
            stats.frames += 1
            yield world.observe(rng if sensor_rng is None else sensor_rng)


def pursue(
    path: list[tuple[float, float]], pose: tuple[float, float, float], clearance: float, cfg: DriveConfig
) -> tuple[float, float] | None:
    """Pure-pursuit (v, ω) along ``path`` (waypoints within the lookahead are popped from it);
    None once the last waypoint is reached. ``clearance`` (metres to the nearest obstacle)
    slows the robot down near obstacles."""
    x, y, yaw = pose
    while len(path) > 1 and math.hypot(path[0][0] - x, path[0][1] - y) < cfg.lookahead:
        path.pop(0)
    tx, ty = path[0]
    dist = math.hypot(tx - x, ty - y)
    if len(path) == 1 and dist < 0.3:
        return None
    err = _angle(math.atan2(ty - y, tx - x) - yaw)
    if abs(err) > math.radians(cfg.turn_in_place_deg):
        return 0.0, math.copysign(1.0, err)
    # Slow down in turns and near obstacles: a skid-steer base slides outwards in fast
    # turns, the way a careful tele-operator would not let it.
    near = float(np.clip((clearance - 0.45) / 0.6, 0.3, 1.0))
    v = cfg.max_speed * max(0.25, math.cos(err)) ** 2 * min(1.0, dist / 0.8 + 0.3) * near
    return v, float(np.clip(2.0 * v * math.sin(err) / max(dist, 0.2) + 0.8 * err, -1.2, 1.2))


def _remaining(path: list[tuple[float, float]], x: float, y: float) -> float:
    d = math.hypot(path[0][0] - x, path[0][1] - y)
    return d + sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path[:-1], path[1:]))


def _plan(
    world: World, free: np.ndarray, cost: np.ndarray, rng: np.random.Generator, cfg: DriveConfig
) -> list[tuple[float, float]]:
    """An A* path (every other cell) from the robot to a random goal, preferably at least
    ``min_goal_distance`` away."""
    grid = world.grid
    s = world.robot.state()
    start = nearest_free(free, grid.world_to_cell(s.x, s.y))
    # Goals at least min_goal_distance away when the free floor allows it; in a small free
    # region, fall back to the farthest of the candidates drawn.
    candidates = [grid.sample_free(free, rng) for _ in range(12)]
    dists = [math.hypot(gx - s.x, gy - s.y) for gx, gy in candidates]
    far = [i for i, d in enumerate(dists) if d >= cfg.min_goal_distance]
    order = far or sorted(range(len(candidates)), key=lambda i: -dists[i])
    for i in order:
        if dists[i] < 0.5:
            break
        cells = astar(free, start, grid.world_to_cell(*candidates[i]), cost)
        if cells:
            # Follow the dense cell path (every other cell): A*'s clearance cost keeps it
            # mid-corridor, and pure pursuit's lookahead smooths the 8-connected zig-zag.
            keep = cells[2::2] if len(cells) % 2 else cells[2::2] + [cells[-1]]  # always end on the goal
            return [grid.cell_to_world(r, c) for r, c in keep]
    return []
