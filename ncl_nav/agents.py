"""A scripted reference agent: A* on the building's occupancy grid, then pure pursuit.

It uses privileged information (the map and the robot's pose), so it measures the task and
the shield, not perception: with oracle perception and the shield it should almost always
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
        env, grid = self.env, self.env.world.grid
        s = env.world.robot.state()
        free = env._free
        start = nearest_free(free, grid.world_to_cell(s.x, s.y))
        cells = astar(free, start, grid.world_to_cell(*env.goal), clearance_cost(grid)) or [start]
        self.path = [grid.cell_to_world(r, c) for r, c in cells[1::2]] + [tuple(env.goal)]
        self._best, self._since = np.inf, 0

    def act(self, obs=None) -> np.ndarray:
        """The normalised action for the current state."""
        env = self.env
        s = env.world.robot.state()
        if env._distance < self._best - 0.05:
            self._best, self._since = env._distance, 0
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
