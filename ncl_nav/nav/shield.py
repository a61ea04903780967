"""A post-posed safety shield (Alshiekh et al. 2018) driven by the perception mask.

Before a command executes, the robot's footprint is swept along the commanded (v, ω) for a
short horizon. Obstacles come from the mask — every non-free mask cell is projected onto
the floor with the known camera geometry (a homography: the mask is about the floor) and
remembered for a few steps in the world frame, since the floor right in front of the
bumper is below the camera's view — and, outside the camera's view, from the lidar. A
command whose swept footprint holds an obstacle point is rejected and replaced by the most
goal-directed admissible candidate (slower, turning, stop).

Modes: ``mask`` (above), ``lidar`` (scan only — the classic baseline), ``none``. The verdict
depends on the mask: a segmenter that misses a chair leg lets the robot hit it.

The shield takes the perception's mask at camera resolution and reduces it to its own grid
(``ShieldConfig.cells``), whatever the policy's observation uses, so the verdict does not
change with the observation's ``mask_size``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from envs.config import ConfigError, check_bounds
from envs.specs import CameraConfig, LidarConfig, RobotConfig
from ncl_nav.nav.masks import free_cells

SHIELD_MODES: tuple[str, ...] = ("mask", "lidar", "none")


@dataclass(frozen=True)
class ShieldConfig:
    """Shield parameters: mode, sweep horizon, footprint margin, mask grid, memory and range."""

    mode: str = field(default="mask", metadata={"choices": SHIELD_MODES})
    horizon: float = field(default=1.0, metadata={"min": 0.05, "max": 10.0})  # seconds of motion swept
    samples: int = field(default=11, metadata={"min": 2})  # poses along the sweep
    margin: float = field(default=0.05, metadata={"min": 0.0, "max": 1.0})  # metres added around the footprint
    # The shield's own precision: the mask is reduced to this grid (width, height) before its
    # blocked cells are projected onto the floor; a cell is free only if all its pixels are.
    cells: tuple[int, int] = (40, 30)
    memory_steps: int = field(default=20, metadata={"min": 1})  # control steps mask obstacles are remembered (2 s)
    max_range: float = field(default=4.0, metadata={"min": 0.0})  # ignore projected mask points beyond (metres)

    def __post_init__(self):
        check_bounds(self)
        if len(self.cells) != 2 or min(self.cells) < 1:
            raise ConfigError(f"shield cells = {self.cells!r} must be two positive integers (width, height)")


def _to_world(points: np.ndarray, pose) -> np.ndarray:
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    return points @ np.array([[c, s], [-s, c]]) + np.array([x, y])


class Shield:
    """Filters (v, ω) commands against obstacles seen in the mask and the scan."""

    def __init__(self, config: ShieldConfig, camera: CameraConfig, robot: RobotConfig, lidar: LidarConfig):
        self.config, self.camera, self.robot, self.lidar = config, camera, robot, lidar
        length, width = robot.footprint
        self.half = (length / 2 + config.margin, width / 2 + config.margin)
        self._ground = self._mask_ground_points(config.cells)
        self._memory: deque[np.ndarray] = deque(maxlen=config.memory_steps)
        self._scan_points = np.zeros((0, 2))
        self._points = self._scan_points  # memory + scan, world frame
        self.last_sweep: np.ndarray | None = None  # (samples, 3) poses of the last verdict
        self.last_intervened = False  # whether the last verdict replaced the command

    def _mask_ground_points(self, cells) -> tuple[np.ndarray, np.ndarray]:
        """Floor point (robot frame) of each grid cell's centre, and which cells see the floor."""
        w, h = cells
        cam = self.camera
        us = (np.arange(w) + 0.5) * cam.width / w - 0.5
        vs = (np.arange(h) + 0.5) * cam.height / h - 0.5
        u, v = np.meshgrid(us, vs)
        rays = np.linalg.inv(cam.intrinsics) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
        T = cam.extrinsics
        d = T[:3, :3] @ rays
        t = T[:3, 3]
        with np.errstate(divide="ignore"):
            s = -t[2] / d[2]
        hits = (d[2] < 0) & (s * np.hypot(d[0], d[1]) < self.config.max_range)
        pts = (t[:2, None] + s * d[:2]).T
        return pts, hits

    def reset(self) -> None:
        """Forget remembered obstacles (a new episode)."""
        self._memory.clear()
        self._scan_points = np.zeros((0, 2))
        self._points = self._scan_points
        self.last_sweep, self.last_intervened = None, False

    def observe(self, mask: np.ndarray, scan: np.ndarray, pose) -> None:
        """Take in the perception's mask (the camera's H×W, non-zero = free) and the scan seen at
        ``pose``."""
        if mask.shape != (self.camera.height, self.camera.width):
            raise ValueError(
                f"the shield takes the mask at camera resolution {self.camera.height}x"
                f"{self.camera.width}, got shape {mask.shape}"
            )
        if self.config.mode == "mask":
            pts, hits = self._ground
            blocked = hits & ~free_cells(mask, self.config.cells).reshape(-1)
            self._memory.append(_to_world(pts[blocked], pose))
        angles = self.lidar.angles
        near = scan < self.lidar.max_range - 1e-3
        pts = np.stack([scan[near] * np.cos(angles[near]), scan[near] * np.sin(angles[near])], axis=1)
        if self.config.mode == "mask":
            pts = pts[~self.camera.sees(np.c_[pts, np.zeros(len(pts))])]  # the mask rules where the camera looks
        self._scan_points = _to_world(pts, pose)
        # Gathered once per observation: filter() checks up to eight candidates against it.
        self._points = np.concatenate([*self._memory, self._scan_points])

    def sweep(self, v: float, omega: float, pose) -> np.ndarray:
        """Poses (samples × 3, world frame) of the unicycle model over the horizon."""
        t = np.linspace(0.0, self.config.horizon, self.config.samples)
        x, y, yaw = pose
        th = yaw + omega * t
        if abs(omega) < 1e-6:
            px, py = x + v * t * math.cos(yaw), y + v * t * math.sin(yaw)
        else:
            px = x + v / omega * (np.sin(th) - math.sin(yaw))
            py = y - v / omega * (np.cos(th) - math.cos(yaw))
        return np.stack([px, py, th], axis=1)

    def admissible(self, v: float, omega: float, pose) -> bool:
        """True if no obstacle point lies in the footprint swept by (v, ω)."""
        if self.config.mode == "none":
            return True
        points = self._points
        if len(points) == 0:
            return True
        poses = self.sweep(v, omega, pose)
        dx = points[None, :, 0] - poses[:, None, 0]
        dy = points[None, :, 1] - poses[:, None, 1]
        c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        return not bool(((np.abs(lx) <= self.half[0]) & (np.abs(ly) <= self.half[1])).any())

    def filter(self, v: float, omega: float, pose, goal_xy) -> tuple[float, float, bool]:
        """(v, ω, intervened): the command if admissible, else the most goal-directed
        admissible candidate (ending nearest the goal), else stop."""
        self.last_sweep = self.sweep(v, omega, pose)
        self.last_intervened = not self.admissible(v, omega, pose)
        if not self.last_intervened:
            return v, omega, False
        rc = self.robot
        candidates = [
            (v * 0.5, omega),
            (v * 0.25, omega),
            (0.0, omega),
            (0.0, 0.5 * rc.max_angular),
            (0.0, -0.5 * rc.max_angular),
            (0.0, rc.max_angular),
            (0.0, -rc.max_angular),
        ]
        best, best_d = (0.0, 0.0), math.inf
        for cv, cw in candidates:
            if self.admissible(cv, cw, pose):
                end = self.sweep(cv, cw, pose)[-1]
                d = math.hypot(goal_xy[0] - end[0], goal_xy[1] - end[1]) - 0.1 * math.cos(
                    math.atan2(goal_xy[1] - end[1], goal_xy[0] - end[0]) - end[2]
                )
                if d < best_d:
                    best, best_d = (cv, cw), d
        return best[0], best[1], True
