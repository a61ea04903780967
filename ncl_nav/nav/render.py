"""The composite frame of ``NCLIndoorNav-v0``'s ``render()``.

Three panels side by side: the camera with the observation's mask tinted over it (green:
free, red: not) and the footprint the shield last swept (green: admitted, red: rejected), the
lidar polar plot, and a top-down map with the robot, the goal and the travelled path.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from envs.planning import OccupancyGrid
from envs.render import polar_plot, topdown_map
from envs.specs import CameraConfig, LidarConfig
from envs.world import Frame
from ncl_nav.nav.shield import Shield
from ncl_nav.nav.task import NavTask

FREE_RGB, BLOCKED_RGB = np.array([60, 180, 75], np.float32), np.array([230, 40, 40], np.float32)
ADMITTED_RGB, REJECTED_RGB = (60, 220, 60), (230, 40, 40)


def composite(
    frame: Frame,
    mask: np.ndarray,
    pose,
    shield: Shield,
    task: NavTask,
    grid: OccupancyGrid,
    camera: CameraConfig,
    lidar: LidarConfig,
    footprint: tuple[float, float],
    height: int = 240,
) -> np.ndarray:
    """The frame (``height`` rows, uint8 RGB); ``mask`` is the observation's freespace (any size,
    non-zero = free) and ``pose`` the robot's (x, y, yaw)."""
    mask = cv2.resize(mask, (frame.rgb.shape[1], frame.rgb.shape[0]), interpolation=cv2.INTER_NEAREST)
    tint = np.where(mask[..., None] > 0, FREE_RGB, BLOCKED_RGB)
    cam = (0.65 * frame.rgb.astype(np.float32) + 0.35 * tint).astype(np.uint8)
    scale = height / cam.shape[0]
    cam = cv2.resize(cam, (int(cam.shape[1] * scale), height), interpolation=cv2.INTER_NEAREST)
    if shield.last_sweep is not None:
        draw_sweep(cam, scale, pose, shield, camera)
    polar = polar_plot(frame.scan, frame.scan_class, lidar.max_range, camera.hfov_deg, size=height)
    top = topdown_map(
        grid.occupied, grid.resolution, grid.origin, pose, task.goal, task.trail, size=height, footprint=footprint
    )
    top = np.pad(top, ((0, max(0, height - top.shape[0])), (0, 0), (0, 0)))[:height]
    sep = np.full((height, 4, 3), 255, np.uint8)
    return np.hstack([cam, sep, polar, sep, top])


def draw_sweep(img: np.ndarray, scale: float, pose, shield: Shield, camera: CameraConfig) -> None:
    """Outline the footprint at every other pose of the shield's last sweep, projected into the
    camera view ``img`` (the camera image scaled by ``scale``)."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = shield.half
    colour = REJECTED_RGB if shield.last_intervened else ADMITTED_RGB
    for px, py, pth in shield.last_sweep[::2]:
        dx, dy = px - x, py - y
        bx, by, bth = c * dx + s * dy, -s * dx + c * dy, pth - yaw
        cc, ss = math.cos(bth), math.sin(bth)
        corners = np.array(
            [[bx + cc * a - ss * b, by + ss * a + cc * b, 0.0] for a, b in ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))]
        )
        uv, z = camera.project(corners)
        if (z > camera.near).all():
            pts = np.round((uv + 0.5) * scale - 0.5).astype(np.int32)
            cv2.polylines(img, [pts], True, colour, 1, cv2.LINE_AA)
