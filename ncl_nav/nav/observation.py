"""The observation of ``NCLIndoorNav-v0``: its space, and the dict built from one step's inputs.

Pure functions of (config, frame, mask, task, robot state): nothing here touches the world,
the shield or a random generator, so observations of many envs could be built from one
batched perception call.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from gymnasium import spaces

from ncl_nav.nav.masks import free_cells

if TYPE_CHECKING:  # type hints only
    from envs.robot import RobotState
    from envs.world import Frame
    from ncl_nav.nav.config import NavConfig
    from ncl_nav.nav.task import NavTask

#: Upper bounds of the goal distance and the waypoint distance in the observation (metres).
GOAL_RANGE, WAYPOINT_RANGE = 100.0, 2.0
#: Bounds of the observed (v, ω): the robot's limits.


def velocity_limits(config: NavConfig) -> np.ndarray:
    """The robot's (max v, max ω): the velocity key's bounds."""
    return np.array([config.robot.max_linear, config.robot.max_angular], np.float32)


def observation_space(config: NavConfig) -> spaces.Dict:
    """The ``Dict`` space of the observation (see the env's docstring for the keys)."""
    w, h = config.mask_size
    obs = {
        "freespace": spaces.Box(0, 255, (1, h, w), np.uint8),
        "scan": spaces.Box(0.0, 1.0, (config.scan_bins,), np.float32),
        "goal": spaces.Box(np.array([0, -1, -1], np.float32), np.array([GOAL_RANGE, 1, 1], np.float32)),
        "waypoint": spaces.Box(np.array([0, -1, -1], np.float32), np.array([WAYPOINT_RANGE, 1, 1], np.float32)),
        "velocity": spaces.Box(-velocity_limits(config), velocity_limits(config)),
    }
    if config.include_rgb:
        obs["rgb"] = spaces.Box(0, 255, (config.camera.height, config.camera.width, 3), np.uint8)
    return spaces.Dict(obs)


def registered_scan(scan: np.ndarray, yaw: float, config: NavConfig) -> np.ndarray:
    """The scan in the base frame: beam ``i`` reads the bearing ``angles[i]`` of the robot, not of a
    lidar mounted ``yaw`` radians off (to the nearest beam; a 360° scan wraps, a narrower one reads
    no return where it did not look)."""
    step = math.radians(config.lidar.increment_deg)
    shift = int(round(yaw / step))
    if shift == 0:
        return scan
    if abs(config.lidar.increment_deg) * len(scan) >= 360.0 - 1e-6:
        return np.roll(scan, shift)
    out = np.full_like(scan, config.lidar.max_range)
    if shift > 0:
        out[shift:] = scan[:-shift]
    else:
        out[:shift] = scan[-shift:]
    return out


def observe(
    config: NavConfig, frame: Frame, mask: np.ndarray, task: NavTask, state: RobotState, scan: np.ndarray | None = None
) -> dict:
    """The observation dict: ``mask`` is the perception's output for ``frame`` (camera H×W, 0/1),
    ``task`` already updated to robot state ``state``; ``scan`` the frame's scan as the observation
    reads it (default the raw ``frame.scan``; the env passes it registered by the calibrated mount)."""
    s = state
    small = free_cells(mask, config.mask_size)
    scan = frame.scan if scan is None else scan
    bins = scan.reshape(config.scan_bins, -1).min(axis=1) / config.lidar.max_range
    gx, gy = task.goal
    bearing = math.atan2(gy - s.y, gx - s.x) - s.yaw
    wx, wy = task.waypoint
    wd = math.hypot(wx - s.x, wy - s.y)
    wb = math.atan2(wy - s.y, wx - s.x) - s.yaw
    limits = velocity_limits(config)
    obs = {
        "freespace": small[None].astype(np.uint8) * 255,
        "scan": np.clip(bins, 0.0, 1.0).astype(np.float32),
        "goal": np.array([min(task.distance, GOAL_RANGE), math.cos(bearing), math.sin(bearing)], np.float32),
        "waypoint": np.array([min(wd, WAYPOINT_RANGE), math.cos(wb), math.sin(wb)], np.float32),
        "velocity": np.clip(np.array([s.v, s.omega], np.float32), -limits, limits).astype(np.float32),
    }
    if config.include_rgb:
        obs["rgb"] = frame.rgb
    return obs
