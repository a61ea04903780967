"""Replanning when the robot is stuck: the global planner learns what the local costmap holds.

The waypoint of ``NCLIndoorNav-v0`` comes from the building's *map*, which does not know what moves
(chairs, stools, boxes). A chair standing on the map's shortest path makes that path a dead end: the
policy steers at it, the shield refuses, the robot turns back toward the waypoint, and so on until
the episode times out — the "frozen" episodes of the safety benchmark. nav2 escapes the same trap
by replanning on its global costmap, whose obstacle layer is fed by the sensors; here, after the
robot has been held by the shield without getting anywhere for ``NavConfig.replan_after`` seconds,
the waypoint's distance field is recomputed with the shield's costmap obstacles — built from the
perception's mask and the lidar, so a segmenter's misses and false obstacles shape the detour as
they shape the shield's verdicts.
"""

from __future__ import annotations

import math
from collections import deque

import cv2
import numpy as np

from envs.planning import OccupancyGrid

#: Metres the robot must have moved over the stuck window to count as getting somewhere.
STUCK_DISTANCE = 0.3
#: Share of the window's steps the shield must have replaced the command in.
STUCK_INTERVENTIONS = 0.5


class StuckDetector:
    """Whether the robot has been stuck behind the shield for ``steps`` control steps: it moved
    under :data:`STUCK_DISTANCE` metres and the shield intervened in at least
    :data:`STUCK_INTERVENTIONS` of them. ``steps`` 0 never reports stuck."""

    def __init__(self, steps: int):
        self.steps = int(steps)
        self._trail: deque = deque(maxlen=self.steps + 1)
        self._held: deque = deque(maxlen=self.steps)

    def reset(self, xy) -> None:
        """A new episode (or a replan made): forget the window and start from ``xy``."""
        self._trail.clear()
        self._held.clear()
        self._trail.append((float(xy[0]), float(xy[1])))

    def update(self, xy, intervened: bool) -> bool:
        """The robot is at ``xy`` after a step the shield did (not) intervene in: stuck now?"""
        if self.steps <= 0:
            return False
        self._trail.append((float(xy[0]), float(xy[1])))
        self._held.append(bool(intervened))
        if len(self._held) < self.steps:
            return False
        (x0, y0), (x1, y1) = self._trail[0], self._trail[-1]
        return math.hypot(x1 - x0, y1 - y0) < STUCK_DISTANCE and sum(self._held) >= STUCK_INTERVENTIONS * self.steps


def blocked_cells(grid: OccupancyGrid, points: np.ndarray, inflation: float) -> np.ndarray:
    """Cells of ``grid`` (its shape, True = blocked) within ``inflation`` metres of any world point
    in ``points`` (N × 2): the obstacle layer of a global costmap, inflated so that a path through
    an unblocked cell keeps the robot's half-width off the obstacle."""
    shape = grid.occupied.shape
    blocked = np.zeros(shape, np.uint8)
    if len(points):
        cols = ((points[:, 0] - grid.origin[0]) / grid.resolution).astype(int)
        rows = ((points[:, 1] - grid.origin[1]) / grid.resolution).astype(int)
        inside = (rows >= 0) & (rows < shape[0]) & (cols >= 0) & (cols < shape[1])
        blocked[rows[inside], cols[inside]] = 1
        r = inflation / grid.resolution
        k = int(math.floor(r + 1e-9))
        if k > 0:
            # An exact disc (OpenCV's elliptic element reaches past the radius at the diagonals).
            yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
            disc = (xx**2 + yy**2 <= r * r + 1e-9).astype(np.uint8)
            blocked = cv2.dilate(blocked, disc)
    return blocked.astype(bool)
