"""Named sensor models: lidars from their datasheets, camera imaging pipelines, and the sensor
presets that pair them (``realistic``, the default everywhere, and ``ideal``).

Every lidar preset reports the project's scan convention unless it says otherwise (360 beams, 1°,
beam 0 straight ahead, counter-clockwise): a denser or narrower scanner is resampled to it, as a
driver's scan downsampler would, so the same models and policies read every scanner. Figures are
from the manufacturers' datasheets; where a datasheet is silent (beam divergence of the
RPLIDARs and of the UST-10LX) the value is our estimate and says so.

- ``rplidar-a1`` — Slamtec RPLIDAR A1M8: 360° at ≤ 1°, 5.5 Hz, 0.15–12 m on white targets,
  laser triangulation, accuracy 1 % of the range up to 3 m (σ ≈ 1 % of range here). Divergence
  ≈ 5 mrad (estimate). The default robot's lidar.
- ``rplidar-a2`` — Slamtec RPLIDAR A2M8: 360° at 0.45°, 10 Hz, 0.15–12 m, triangulation, 1 % of range.
- ``tim571`` — SICK TiM571: 270° at 0.33°, 15 Hz, 0.05–25 m (8 m at 10 % reflectivity), ToF
  (HDDM+), systematic error ± 60 mm, statistical error 20 mm (1σ); multi-echo filtering drops edge
  returns rather than blending them.
- ``ust-10lx`` — Hokuyo UST-10LX: 270° at 0.25°, 40 Hz, 0.06–10 m, ToF, accuracy ± 40 mm.
  Divergence ≈ 4 mrad (estimate).
- ``authors-front90`` — the reading of the paper's public code, which feeds the network
  ``ranges[::-1][540:900]``: on a 0.25° scanner with 1440 beams from −180° that is 360 consecutive
  beams from +44.75° to −45°, left to right like the image columns — the front 90° that covers the
  camera. The scanner is modelled as a 360° UST-class ToF scanner at 0.25°, 40 Hz.
- ``ideal`` — infinitely thin rays cast at the observation instant, 1 cm Gaussian noise, 0.5 %
  uniform dropout: the project's first model, kept for comparison (bit-for-bit the old numbers).
"""

from __future__ import annotations

import dataclasses

from envs.camera_effects import IDEAL as IDEAL_IMAGING
from envs.camera_effects import REALISTIC as REALISTIC_IMAGING
from envs.camera_effects import ImagingConfig
from envs.config import ConfigError
from envs.specs import CameraConfig, LidarConfig

_IDEAL_LIDAR = LidarConfig(
    min_range=0.05,
    noise_std=0.01,
    noise_rel=0.0,
    dropout=0.005,
    rate_hz=0.0,
    phase_jitter=False,
    divergence_mrad=0.0,
    sub_rays=1,
    mixed_pixels="none",
    surface_returns=False,
)

#: The lidar presets by name (see the module docstring for each one's source).
LIDAR_PRESETS: dict[str, LidarConfig] = {
    "rplidar-a1": LidarConfig(),
    "rplidar-a2": LidarConfig(native_increment_deg=0.45, rate_hz=10.0),
    "tim571": LidarConfig(
        min_range=0.15,  # the footprint hides anything nearer; the datasheet's 0.05 m is inside the chassis
        native_increment_deg=1 / 3,
        fov_deg=270.0,
        rate_hz=15.0,
        noise_std=0.02,
        noise_rel=0.0,
        divergence_mrad=8.7,
        mixed_pixels="drop",
        rated_range_m=24.0,  # 8 m at 10 % → a white (0.9) target at 24 m gives the same power
    ),
    "ust-10lx": LidarConfig(
        native_increment_deg=0.25,
        fov_deg=270.0,
        rate_hz=40.0,
        noise_std=0.02,  # ± 40 mm accuracy read as 2σ
        noise_rel=0.0,
        divergence_mrad=4.0,
        rated_range_m=10.0,
    ),
    "authors-front90": LidarConfig(
        angle_min_deg=44.75,
        angle_increment_deg=-0.25,
        native_increment_deg=0.25,
        rate_hz=40.0,
        noise_std=0.02,
        noise_rel=0.0,
        divergence_mrad=4.0,
        rated_range_m=10.0,
    ),
    "ideal": _IDEAL_LIDAR,
}

#: Camera imaging pipelines by name (:mod:`envs.camera_effects`).
IMAGING_PRESETS: dict[str, ImagingConfig] = {"realistic": REALISTIC_IMAGING, "ideal": IDEAL_IMAGING}


@dataclasses.dataclass(frozen=True)
class SensorPreset:
    """A lidar preset and a camera imaging preset, chosen together."""

    lidar: str
    imaging: str


#: Sensor presets: ``realistic`` (the default of every config) and ``ideal`` (the first models).
SENSOR_PRESETS: dict[str, SensorPreset] = {
    "realistic": SensorPreset("rplidar-a1", "realistic"),
    "ideal": SensorPreset("ideal", "ideal"),
}
DEFAULT_SENSORS = "realistic"


def _pick(table: dict, name: str, what: str):
    if not isinstance(name, str) or name not in table:
        raise ConfigError(f"unknown {what} {name!r}; valid: {', '.join(table)}")
    return table[name]


def lidar_preset(name: str) -> LidarConfig:
    """The :class:`LidarConfig` of a lidar preset (``rplidar-a1``, ``tim571``, ..., ``ideal``)."""
    return _pick(LIDAR_PRESETS, name, "lidar preset")


def imaging_preset(name: str) -> ImagingConfig:
    """The :class:`~envs.camera_effects.ImagingConfig` of an imaging preset (``realistic``, ``ideal``)."""
    return _pick(IMAGING_PRESETS, name, "imaging preset")


def sensor_preset(name: str) -> SensorPreset:
    """The :class:`SensorPreset` called ``name`` (``realistic`` or ``ideal``)."""
    return _pick(SENSOR_PRESETS, name, "sensor preset")


def sensors(name: str = DEFAULT_SENSORS, width: int = 160, height: int = 120) -> tuple[CameraConfig, LidarConfig]:
    """(camera, lidar) of sensor preset ``name`` at camera resolution ``width`` × ``height``."""
    preset = sensor_preset(name)
    camera = CameraConfig(width=width, height=height, imaging=imaging_preset(preset.imaging))
    return camera, lidar_preset(preset.lidar)


def preset_name(camera: CameraConfig, lidar: LidarConfig) -> str | None:
    """The sensor preset these configs are (resolution aside), or None for a custom pairing."""
    for name, preset in SENSOR_PRESETS.items():
        if camera.imaging == imaging_preset(preset.imaging) and lidar == lidar_preset(preset.lidar):
            return name
    return None
