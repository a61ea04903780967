"""The robot's and its sensors' specifications: geometry, limits, noise — pure, no PyBullet.

Conventions (also written into every dataset manifest):

- Robot base frame: x forward, y left, z up; origin at the footprint centre on the floor.
- Camera frame: OpenCV (x right, y down, z forward). Intrinsics are in pixel-index
  coordinates (the centre of the top-left pixel is (0, 0)).
- Lidar beam ``i`` points at bearing ``angle_min + i * increment`` counter-clockwise from the
  robot's forward axis (by default ``2π i / num_beams``). No return (or a dropout) reads
  ``max_range`` with hit class ``void``.

The shield, the observation and the few-shot models use these without a simulator, so
this module imports numpy only; :mod:`envs.sensors` and :mod:`envs.robot` simulate them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from envs.camera_effects import REALISTIC, ImagingConfig
from envs.config import ConfigError, check_bounds


@dataclass(frozen=True)
class CameraConfig:
    """Front RGB camera: resolution, field of view, mount on the robot and imaging pipeline.

    ``imaging`` is how light becomes the 8-bit image (:mod:`envs.camera_effects`: supersampling,
    motion blur, auto exposure, vignetting, shot and read noise, JPEG); the default is the
    realistic pipeline. ``noise_std`` is the Gaussian noise of the ideal pipeline only (the
    realistic one has its own noise model).
    """

    width: int = field(default=160, metadata={"min": 8})
    height: int = field(default=120, metadata={"min": 8})
    hfov_deg: float = field(default=80.0, metadata={"min": 20.0, "max": 150.0})
    mount_xyz: tuple[float, float, float] = (0.30, 0.0, 0.52)  # in the base frame
    pitch_deg: float = 20.0  # downwards, so the floor ahead fills the lower image
    near: float = 0.05
    far: float = 15.0
    noise_std: float = field(default=2.0, metadata={"min": 0.0})  # sensor noise in 8-bit levels
    imaging: ImagingConfig = REALISTIC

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


MIXED_PIXELS = ("none", "blend", "drop")


@dataclass(frozen=True)
class CalibratedCamera(CameraConfig):
    """A camera known by its calibration (a real robot's): pinhole matrix ``K`` (9 numbers, row
    major) and the 4×4 ``base_from_camera`` transform (16 numbers, OpenCV camera axes: x right,
    y down, z forward) in place of the simulated camera's field of view and mount. Use
    :meth:`from_matrices`; everything that projects (the shield) reads :attr:`intrinsics` and
    :attr:`extrinsics`, so it works unchanged."""

    K: tuple[float, ...] = ()
    base_from_camera: tuple[float, ...] = ()

    def __post_init__(self):
        super().__post_init__()
        if len(self.K) != 9 or len(self.base_from_camera) != 16:
            raise ConfigError(
                f"a calibrated camera needs K (9 numbers, got {len(self.K)}) and base_from_camera "
                f"(16 numbers, got {len(self.base_from_camera)})"
            )
        if not np.isfinite(np.r_[self.K, self.base_from_camera]).all():
            raise ConfigError("a calibrated camera's K and base_from_camera must be finite")

    @classmethod
    def from_matrices(cls, width: int, height: int, K, base_from_camera) -> CalibratedCamera:
        """The camera of a ``width``×``height`` image with pinhole ``K`` (3×3) and ``base_from_camera`` (4×4)."""
        K = np.asarray(K, float).reshape(3, 3)
        T = np.asarray(base_from_camera, float).reshape(4, 4)
        hfov = math.degrees(2 * math.atan(width / (2 * K[0, 0]))) if K[0, 0] > 0 else 0.0
        return cls(
            width=int(width),
            height=int(height),
            hfov_deg=min(max(hfov, 20.0), 150.0),  # informative only: K is what projects
            mount_xyz=tuple(float(v) for v in T[:3, 3]),
            K=tuple(float(v) for v in K.ravel()),
            base_from_camera=tuple(float(v) for v in T.ravel()),
        )

    @property
    def intrinsics(self) -> np.ndarray:
        return np.asarray(self.K, float).reshape(3, 3)

    @property
    def extrinsics(self) -> np.ndarray:
        return np.asarray(self.base_from_camera, float).reshape(4, 4)


@dataclass(frozen=True)
class LidarConfig:
    """A planar 1D lidar: the scan it reports, and the scanner that measures it.

    The defaults are an RPLIDAR A1-class triangulation scanner (:data:`envs.sensor_presets.LIDAR_PRESETS`
    holds it and the other datasheet presets, and ``ideal``, the thin-ray model without any effect).

    *The reported scan* (what the env, the dataset and the models see): ``num_beams`` ranges, beam ``i``
    at bearing ``angle_min_deg + i * increment`` counter-clockwise from the robot's forward axis
    (``angle_increment_deg = 0`` means ``360 / num_beams``), clipped to ``[min_range, max_range]``;
    no return reads ``max_range`` with hit class ``void``. ``max_range`` is the processing range:
    returns beyond it are no returns.

    *The scanner*: native beams every ``native_increment_deg`` (0: the reported spacing) over
    ``fov_deg`` centred on forward, resampled to the reported beams by the nearest reported bearing
    (a bin keeps its nearest return, as a scan downsampler would); one revolution takes
    ``1 / rate_hz`` s, swept counter-clockwise from behind the robot, every beam cast from the pose
    the robot had when it fired (scan skew; ``rate_hz = 0``: an instantaneous scan at the
    observation); each revolution starts at a random phase within one native step
    (``phase_jitter``), so a thin leg between two beams is hit in some scans only. A beam is a cone
    of ``divergence_mrad`` cast as ``sub_rays`` rays; where they disagree by more than
    ``mixed_gap_m`` (an edge), ``mixed_pixels`` returns their ``blend`` (a phantom point between the
    surfaces, as triangulation and ToF scanners do at edges), ``drop``s it, or (``none``) keeps the
    nearest. Range noise is ``noise_std`` m plus ``noise_rel`` of the range (triangulation: it grows
    with range). With ``surface_returns`` a return needs enough power: the surface's reflectivity
    and specular lobe (:data:`envs.semantics.CLASSES`) times the cosine of incidence, over the
    squared range, against a white target at ``rated_range_m`` (the datasheet's range); dark legs far
    away and any surface at grazing incidence drop out. ``dropout`` is a uniform extra loss.
    """

    num_beams: int = field(default=360, metadata={"min": 4})
    angle_min_deg: float = field(default=0.0, metadata={"min": -360.0, "max": 360.0})
    angle_increment_deg: float = field(default=0.0, metadata={"min": -360.0, "max": 360.0})
    height: float = 0.35  # above low boxes (≤ 0.20 m), below chair seats and table tops
    min_range: float = field(default=0.15, metadata={"min": 0.0})
    max_range: float = field(default=5.0, metadata={"min": 0.0})
    noise_std: float = field(default=0.0, metadata={"min": 0.0, "max": 1.0})  # metres
    noise_rel: float = field(default=0.01, metadata={"min": 0.0, "max": 0.5})  # of the range
    dropout: float = field(default=0.002, metadata={"min": 0.0, "max": 0.999})  # uniform extra loss
    mount_xy: tuple[float, float] = (0.0, 0.0)
    native_increment_deg: float = field(default=0.0, metadata={"min": 0.0, "max": 10.0})
    fov_deg: float = field(default=360.0, metadata={"min": 1.0, "max": 360.0})
    rate_hz: float = field(default=5.5, metadata={"min": 0.0, "max": 1000.0})
    phase_jitter: bool = True
    divergence_mrad: float = field(default=5.0, metadata={"min": 0.0, "max": 100.0})
    sub_rays: int = field(default=3, metadata={"min": 1, "max": 16})
    mixed_pixels: str = field(default="blend", metadata={"choices": MIXED_PIXELS})
    mixed_gap_m: float = field(default=0.10, metadata={"min": 0.0})
    surface_returns: bool = True
    rated_range_m: float = field(default=12.0, metadata={"min": 0.1})

    def __post_init__(self):
        check_bounds(self)
        if not 0 < self.min_range < self.max_range:
            raise ConfigError(f"need 0 < min_range < max_range, got {self.min_range}, {self.max_range}")

    @property
    def increment_deg(self) -> float:
        """Signed bearing step between reported beams (degrees)."""
        return self.angle_increment_deg or 360.0 / self.num_beams

    @property
    def angles(self) -> np.ndarray:
        """Reported beam bearings (radians, CCW from forward)."""
        if self.angle_min_deg == 0.0 and self.angle_increment_deg == 0.0:
            return np.arange(self.num_beams) * (2 * math.pi / self.num_beams)  # exactly as ever (ideal is bit-exact)
        return np.radians(self.angle_min_deg + np.arange(self.num_beams) * self.increment_deg)

    @property
    def native_step_deg(self) -> float:
        """Bearing step between the scanner's own beams (degrees)."""
        return self.native_increment_deg or abs(self.increment_deg)

    @property
    def native_beams(self) -> int:
        """Beams per revolution; a scanner short of 360° has beams at both ends (811 at 1/3° over 270°)."""
        return int(round(self.fov_deg / self.native_step_deg)) + (self.fov_deg < 360.0)

    @property
    def full_circle(self) -> bool:
        """Whether the reported beams cover 360° (so bearings wrap)."""
        return abs(abs(self.increment_deg) * self.num_beams - 360.0) < 1e-6

    @property
    def ideal(self) -> bool:
        """Thin rays, one per reported beam, cast at once with no surface model: the simple scanner."""
        return (
            self.rate_hz == 0
            and self.noise_rel == 0
            and not self.phase_jitter
            and self.sub_rays == 1
            and not self.surface_returns
            and self.native_increment_deg in (0.0, abs(self.increment_deg))
            and self.fov_deg == 360.0
            and self.full_circle
        )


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
    # The PI loop integrates only while the error is below these (conditional anti-windup).
    integral_band_linear: float = field(default=0.15, metadata={"min": 0.0})  # m/s
    integral_band_angular: float = field(default=0.1, metadata={"min": 0.0})  # rad/s
    max_wheel_speed: float = field(default=25.0, metadata={"min": 1e-6})  # rad/s
    max_linear: float = field(default=1.0, metadata={"min": 1e-6})  # m/s
    max_angular: float = field(default=1.5, metadata={"min": 1e-6})  # rad/s
    mast_height: float = field(default=0.55, metadata={"min": 1e-6})  # top of the camera mast above the ground

    def __post_init__(self):
        check_bounds(self)

    @property
    def footprint(self) -> tuple[float, float]:
        """(length, width) of the outer footprint, wheels included (as drawn: wheel width)."""
        return (max(self.chassis_size[0], self.wheel_base + 2 * self.wheel_radius), self.track + self.wheel_width)

    @property
    def collision_footprint(self) -> tuple[float, float]:
        """(length, width) of what the physics can touch: the wheels' collision shapes are spheres
        (a stable skid-steer contact in Bullet), which bulge ``wheel_radius`` sideways from each
        wheel centre, past the drawn wheel width. The shield sweeps this."""
        length, width = self.footprint
        return (length, max(width, self.chassis_size[1], self.track + 2 * self.wheel_radius))

    @property
    def radius(self) -> float:
        """Radius of the disc that covers the footprint."""
        length, width = self.footprint
        return 0.5 * math.hypot(length, width)
