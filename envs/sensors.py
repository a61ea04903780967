"""The robot's sensors: a front RGB camera with exact labels, and a 360-beam 1D lidar.

Conventions (also written into every dataset manifest):

- Robot base frame: x forward, y left, z up; origin at the footprint centre on the floor.
- Camera frame: OpenCV (x right, y down, z forward). Intrinsics are in pixel-index
  coordinates (the centre of the top-left pixel is (0, 0)).
- Lidar beam ``i`` points at angle ``2π i / num_beams`` counter-clockwise from the robot's
  forward axis. No return (or a dropout) reads ``max_range`` with hit class ``void``.
- Misregistration: the lidar is physically mounted with a yaw offset and a small
  translation that the data does not tell — the paper's "unregistered" depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from envs import semantics as sem
from envs.specs import CameraConfig, LidarConfig


@dataclass(frozen=True)
class Lighting:
    """Light for one render; ``color`` folds brightness and tint together."""

    direction: tuple[float, float, float] = (0.5, 0.3, 1.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.5
    specular: float = 0.05
    shadows: bool = False


class Camera:
    """Renders RGB and per-pixel class labels with PyBullet's CPU TinyRenderer."""

    def __init__(self, client: int, config: CameraConfig | None = None):
        self.client = client
        self.config = config or CameraConfig()
        c = self.config
        self._proj = p.computeProjectionMatrixFOV(c.vfov_deg, c.width / c.height, c.near, c.far)
        T = c.extrinsics
        self._eye_b, self._fwd_b, self._up_b = T[:3, 3], T[:3, 2], -T[:3, 1]

    def view_matrix(self, x: float, y: float, yaw: float) -> list[float]:
        """OpenGL view matrix for the robot at planar pose (x, y, yaw)."""
        cy, sy = math.cos(yaw), math.sin(yaw)
        R = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        eye = R @ self._eye_b + np.array([x, y, 0.0])
        return p.computeViewMatrix(eye.tolist(), (eye + R @ self._fwd_b).tolist(), (R @ self._up_b).tolist())

    def render(
        self,
        pose: tuple[float, float, float],
        light: Lighting,
        label_lut: np.ndarray,
        ceiling_rgb: tuple[int, int, int] = (200, 200, 200),
        rng: np.random.Generator | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Render (rgb uint8 H×W×3, labels uint8 H×W) from the robot at ``pose``.

        ``label_lut[body, link + 1]`` maps the segmentation buffer to class ids. Pixels that
        hit nothing look at the ceiling (buildings are closed), so they are labelled
        ``ceiling`` and filled with ``ceiling_rgb`` — cheaper than a ceiling body, which
        would also block the shadow light. ``rng`` adds sensor noise.
        """
        c = self.config
        _, _, rgba, _, seg = p.getCameraImage(
            c.width,
            c.height,
            self.view_matrix(*pose),
            self._proj,
            renderer=p.ER_TINY_RENDERER,
            shadow=int(light.shadows),
            lightDirection=list(light.direction),
            lightColor=list(light.color),
            lightAmbientCoeff=light.ambient,
            lightDiffuseCoeff=light.diffuse,
            lightSpecularCoeff=light.specular,
            flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            physicsClientId=self.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(c.height, c.width, 4)[:, :, :3].copy()
        labels = decode_segmentation(np.asarray(seg).reshape(c.height, c.width), label_lut)
        # A vertical gradient on the ceiling: lit near the lamps, darker towards the walls.
        mask = labels == sem.CEILING
        if mask.any():
            rows = np.linspace(1.0, 0.8, c.height, dtype=np.float32)[:, None, None]
            ceiling = np.clip(np.asarray(ceiling_rgb, np.float32) * rows, 0, 255).astype(np.uint8)
            rgb[mask] = np.broadcast_to(ceiling, rgb.shape)[mask]
        if rng is not None and c.noise_std > 0:
            img = rgb.astype(np.float32)
            img += c.noise_std * rng.standard_normal(img.shape, dtype=np.float32)
            rgb = np.clip(img, 0, 255, out=img).astype(np.uint8)
        return np.ascontiguousarray(rgb), labels


def lookup_class(label_lut: np.ndarray, body: np.ndarray, link1: np.ndarray) -> np.ndarray:
    """``label_lut[body, link + 1]``, with ids outside the table reading ``void``."""
    known = (body >= 0) & (body < label_lut.shape[0]) & (link1 >= 0) & (link1 < label_lut.shape[1])
    out = np.full(np.shape(body), sem.VOID, dtype=np.uint8)
    out[known] = label_lut[body[known], link1[known]]
    return out


def decode_segmentation(seg: np.ndarray, label_lut: np.ndarray) -> np.ndarray:
    """Class ids from PyBullet's object+link segmentation buffer (background → ceiling)."""
    background = seg < 0
    safe = np.where(background, 0, seg)
    labels = lookup_class(label_lut, safe & ((1 << 24) - 1), safe >> 24)  # >> 24: link index + 1
    labels[background] = sem.CEILING
    return labels


def footprint_exit_distance(
    angles: np.ndarray, origin: tuple[float, float], half_length: float, half_width: float
) -> np.ndarray:
    """Distance along each beam from ``origin`` to the edge of the robot's footprint box.

    Rays start just beyond it so the lidar never sees its own chassis or mast.
    """
    dx, dy = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(np.abs(dx) > 1e-9, (np.sign(dx) * half_length - origin[0]) / dx, np.inf)
        ty = np.where(np.abs(dy) > 1e-9, (np.sign(dy) * half_width - origin[1]) / dy, np.inf)
    return np.minimum(tx, ty)


class Lidar:
    """Casts ``num_beams`` rays in one horizontal plane with ``rayTestBatch``."""

    def __init__(
        self, client: int, config: LidarConfig | None = None, footprint_half: tuple[float, float] = (0.35, 0.30)
    ):
        self.client = client
        self.config = config or LidarConfig()
        self.footprint_half = footprint_half
        self.yaw_offset = 0.0
        self.offset_xy = (0.0, 0.0)
        self._update_geometry()

    def set_misregistration(self, yaw_offset_rad: float, offset_xy: tuple[float, float]) -> None:
        """Set the true mount error (unknown to the data consumer)."""
        self.yaw_offset, self.offset_xy = float(yaw_offset_rad), (float(offset_xy[0]), float(offset_xy[1]))
        self._update_geometry()

    def _update_geometry(self) -> None:
        c = self.config
        self._origin_b = np.array([c.mount_xy[0] + self.offset_xy[0], c.mount_xy[1] + self.offset_xy[1]])
        self._angles_b = c.angles + self.yaw_offset
        start = footprint_exit_distance(self._angles_b, tuple(self._origin_b), *self.footprint_half) + 0.01
        self._start = np.maximum(start, c.min_range)

    def scan(
        self, pose: tuple[float, float, float], label_lut: np.ndarray, rng: np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(ranges float32 [num_beams], hit classes uint8 [num_beams]) from the robot at ``pose``."""
        c = self.config
        x, y, yaw = pose
        cy, sy = math.cos(yaw), math.sin(yaw)
        ox = x + cy * self._origin_b[0] - sy * self._origin_b[1]
        oy = y + sy * self._origin_b[0] + cy * self._origin_b[1]
        a = self._angles_b + yaw
        d = np.stack([np.cos(a), np.sin(a)], axis=1)
        origin = np.array([ox, oy])
        starts = origin + d * self._start[:, None]
        ends = origin + d * c.max_range
        z = np.full((c.num_beams, 1), c.height)
        hits = p.rayTestBatch(
            np.hstack([starts, z]).tolist(), np.hstack([ends, z]).tolist(), numThreads=1, physicsClientId=self.client
        )
        body = np.array([h[0] for h in hits])
        link = np.array([h[1] for h in hits])
        frac = np.array([h[2] for h in hits])
        hit = body >= 0
        ranges = np.where(hit, self._start + frac * (c.max_range - self._start), c.max_range)
        classes = np.full(c.num_beams, sem.VOID, dtype=np.uint8)
        if hit.any():
            classes[hit] = lookup_class(label_lut, body[hit], link[hit] + 1)
        if rng is not None:
            if c.noise_std > 0:
                ranges = ranges + np.where(hit, rng.normal(0.0, c.noise_std, c.num_beams), 0.0)
            if c.dropout > 0:
                drop = rng.random(c.num_beams) < c.dropout
                ranges = np.where(drop, c.max_range, ranges)
                classes[drop] = sem.VOID
        return np.clip(ranges, c.min_range, c.max_range).astype(np.float32), classes
