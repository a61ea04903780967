"""A scripted reference agent: A* on the building's occupancy grid, then pure pursuit.

It uses privileged information — the env's public task (``env.unwrapped.task``: goal,
reachable floor, geodesic distance) and the robot's pose — so it measures the task and the
shield, not perception: with oracle perception and the shield it should almost always
arrive without touching anything. Tests and baselines use it.
"""

from __future__ import annotations

import numpy as np

from envs.planning import astar, clearance_cost, nearest_free
from envs.recording import DriveConfig, pursue


class ScriptedAgent:
    """Plans once per episode (and again when stuck) and follows the plan with pure pursuit."""

    def __init__(self, env, config: DriveConfig | None = None):
        self.env = env.unwrapped
        self.config = config or DriveConfig(max_speed=0.9)
        self.path: list[tuple[float, float]] = []
        self._best, self._since = np.inf, 0

    def reset(self) -> None:
        """Plan from the robot's pose to the goal (call after ``env.reset``)."""
        task, grid = self.env.task, self.env.task.grid
        s = self.env.world.robot.state()
        start = nearest_free(task.free, grid.world_to_cell(s.x, s.y))
        cells = astar(task.free, start, grid.world_to_cell(*task.goal), clearance_cost(grid)) or [start]
        self.path = [grid.cell_to_world(r, c) for r, c in cells[1::2]] + [tuple(task.goal)]
        self._best, self._since = np.inf, 0

    def act(self, obs=None) -> np.ndarray:
        """The normalised action for the current state."""
        env = self.env
        s = env.world.robot.state()
        if env.task.distance < self._best - 0.05:
            self._best, self._since = env.task.distance, 0
        else:
            self._since += 1
            if self._since > self.config.stuck_steps:
                self.reset()
        if not self.path or (len(self.path) > 1 and np.hypot(self.path[0][0] - s.x, self.path[0][1] - s.y) > 1.0):
            self.reset()  # no plan, or pushed off it (DAgger labels states another policy drove to)
        clearance = float(env.world.grid.clearance()[env.world.grid.world_to_cell(s.x, s.y)])
        command = pursue(self.path, (s.x, s.y, s.yaw), clearance, self.config)
        v, w = command if command is not None else (0.0, 0.0)
        rc = env.world.robot.config
        return np.array([v / rc.max_linear, w / rc.max_angular], dtype=np.float32)
