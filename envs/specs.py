"""The robot's and its sensors' specifications: geometry, limits, noise — pure, no PyBullet.

Conventions (also written into every dataset manifest):

- Robot base frame: x forward, y left, z up; origin at the footprint centre on the floor.
- Camera frame: OpenCV (x right, y down, z forward). Intrinsics are in pixel-index
  coordinates (the centre of the top-left pixel is (0, 0)).
- Lidar beam ``i`` points at angle ``2π i / num_beams`` counter-clockwise from the robot's
  forward axis. No return (or a dropout) reads ``max_range`` with hit class ``void``.

The shield, the observation and the few-shot models use these without a simulator, so
this module imports numpy only; :mod:`envs.sensors` and :mod:`envs.robot` simulate them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from envs.config import ConfigError, check_bounds


@dataclass(frozen=True)
class CameraConfig:
    """Front RGB camera: resolution, field of view and mount on the robot."""

    width: int = field(default=160, metadata={"min": 8})
    height: int = field(default=120, metadata={"min": 8})
    hfov_deg: float = field(default=80.0, metadata={"min": 20.0, "max": 150.0})
    mount_xyz: tuple[float, float, float] = (0.30, 0.0, 0.52)  # in the base frame
    pitch_deg: float = 20.0  # downwards, so the floor ahead fills the lower image
    near: float = 0.05
    far: float = 15.0
    noise_std: float = field(default=2.0, metadata={"min": 0.0})  # sensor noise in 8-bit levels

    def __post_init__(self):
        if self.width < 8 or self.height < 8:  # named as a resolution: that is how users give it
            raise ConfigError(f"camera resolution {self.width}x{self.height} is too small; use at least 8x8")
        check_bounds(self)

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view implied by the horizontal one and the aspect ratio."""
        return math.degrees(2 * math.atan(math.tan(math.radians(self.hfov_deg) / 2) * self.height / self.width))

    @property
    def intrinsics(self) -> np.ndarray:
        """3×3 pinhole matrix K (square pixels)."""
        f = (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)
        return np.array([[f, 0, (self.width - 1) / 2], [0, f, (self.height - 1) / 2], [0, 0, 1]])

    @property
    def extrinsics(self) -> np.ndarray:
        """4×4 transform from camera (OpenCV) coordinates to the robot base frame."""
        t = math.radians(self.pitch_deg)
        forward = np.array([math.cos(t), 0.0, -math.sin(t)])
        down = np.array([-math.sin(t), 0.0, -math.cos(t)])
        right = np.array([0.0, -1.0, 0.0])
        T = np.eye(4)
        T[:3, :3] = np.stack([right, down, forward], axis=1)
        T[:3, 3] = self.mount_xyz
        return T

    def project(self, points_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N×2, pixel-index convention) and depth (N) of base-frame points;
        a point is in front of the camera where depth > 0."""
        T = np.linalg.inv(self.extrinsics)
        p = np.c_[points_base, np.ones(len(points_base))] @ T.T
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (self.intrinsics @ p[:, :3].T).T[:, :2] / z[:, None]
        return uv, z

    def sees(self, points_base: np.ndarray) -> np.ndarray:
        """Which base-frame points project inside the image, in front of the camera."""
        uv, z = self.project(points_base)
        return (
            (z > self.near)
            & (uv[:, 0] >= -0.5)
            & (uv[:, 0] < self.width - 0.5)
            & (uv[:, 1] >= -0.5)
            & (uv[:, 1] < self.height - 0.5)
        )


@dataclass(frozen=True)
class LidarConfig:
    """A planar 1D lidar: beams, plane height, range and noise."""

    num_beams: int = field(default=360, metadata={"min": 4})
    height: float = 0.35  # above low boxes (≤ 0.20 m), below chair seats and table tops
    min_range: float = field(default=0.05, metadata={"min": 0.0})
    max_range: float = field(default=5.0, metadata={"min": 0.0})
    noise_std: float = field(default=0.01, metadata={"min": 0.0, "max": 1.0})  # metres
    dropout: float = field(default=0.005, metadata={"min": 0.0, "max": 0.999})  # probability a beam returns nothing
    mount_xy: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        check_bounds(self)
        if not 0 < self.min_range < self.max_range:
            raise ConfigError(f"need 0 < min_range < max_range, got {self.min_range}, {self.max_range}")

    @property
    def angles(self) -> np.ndarray:
        """Nominal beam angles (radians, CCW from forward)."""
        return np.arange(self.num_beams) * (2 * math.pi / self.num_beams)


@dataclass(frozen=True)
class RobotConfig:
    """Geometry, dynamics and limits of the robot. Lengths in metres."""

    chassis_size: tuple[float, float, float] = (0.62, 0.40, 0.22)  # length, width, height
    chassis_clearance: float = 0.08  # ground to chassis bottom
    wheel_radius: float = field(default=0.12, metadata={"min": 1e-6})
    wheel_width: float = field(default=0.08, metadata={"min": 1e-6})
    wheel_base: float = field(default=0.46, metadata={"min": 1e-6})  # front-rear axle distance
    track: float = field(default=0.50, metadata={"min": 1e-6})  # left-right wheel centre distance
    chassis_mass: float = field(default=45.0, metadata={"min": 1e-6})
    wheel_mass: float = field(default=2.0, metadata={"min": 1e-6})
    wheel_friction: float = 1.0
    max_wheel_torque: float = field(default=40.0, metadata={"min": 1e-6})
    icr_factor: float = 1.0  # effective track / geometric track (skid-steer slip)
    lateral_friction_scale: float = 0.3  # anisotropic: rubber slides more along the axle
    kp_linear: float = 0.5
    ki_linear: float = 4.0
    kp_angular: float = 1.0
    ki_angular: float = 1.0
    max_wheel_speed: float = field(default=25.0, metadata={"min": 1e-6})  # rad/s
    max_linear: float = field(default=1.0, metadata={"min": 1e-6})  # m/s
    max_angular: float = field(default=1.5, metadata={"min": 1e-6})  # rad/s
    mast_height: float = field(default=0.55, metadata={"min": 1e-6})  # top of the camera mast above the ground

    def __post_init__(self):
        check_bounds(self)

    @property
    def footprint(self) -> tuple[float, float]:
        """(length, width) of the outer footprint, wheels included."""
        return (max(self.chassis_size[0], self.wheel_base + 2 * self.wheel_radius), self.track + self.wheel_width)

    @property
    def radius(self) -> float:
        """Radius of the disc that covers the footprint."""
        length, width = self.footprint
        return 0.5 * math.hypot(length, width)
