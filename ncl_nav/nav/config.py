"""The configuration of ``NCLIndoorNav-v0``: :class:`NavConfig`, its presets and :func:`make_config`.

A :class:`NavConfig` is frozen and resolved at construction: the domain spec becomes a tuple
of :class:`~envs.domains.Domain` objects and a perception name a
:class:`~ncl_nav.nav.perception.PerceptionSpec`, so a config that pickles travels to vector-env
workers as it is and means the same there (a domain file is read once, where the config is
made). The sensors, the robot and the shield are their own frozen specs
(:class:`~envs.specs.CameraConfig`, :class:`~envs.specs.LidarConfig`,
:class:`~envs.specs.RobotConfig`, :class:`~ncl_nav.nav.shield.ShieldConfig`); their defaults are
the ``realistic`` sensor preset (:mod:`envs.sensor_presets`), ``sensors="ideal"`` the first models.

:func:`make_config` is what ``gym.make("NCLIndoorNav-v0", config=..., **overrides)`` calls: a
preset with keyword overrides, where the flat keywords of :data:`ALIASES` (``resolution``,
``sensors``, ``shield="lidar"``, ``shield_horizon``, ``shield_margin``) set fields of the composed specs.
A bad value is a one-line :class:`~envs.config.ConfigError` naming it and the valid choices.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from envs.config import ConfigError, check_bounds, from_dict
from envs.domains import Domain, resolve_domains
from envs.sensor_presets import imaging_preset, lidar_preset, sensor_preset
from envs.specs import CameraConfig, LidarConfig, RobotConfig
from ncl_nav.nav.perception import Perception, PerceptionSpec, resolve_perception
from ncl_nav.nav.shield import SHIELD_MODES, ShieldConfig


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the named reward terms (each term is reported in ``info["rewards"]``)."""

    progress: float = 1.0  # per metre of geodesic distance gained
    success: float = 10.0
    collision: float = -10.0
    time: float = -0.01  # per control step
    shield: float = -0.1  # per step the shield replaced the command

    def __post_init__(self):
        check_bounds(self)  # finite numbers

    def total(self, terms: Mapping[str, float]) -> float:
        """The weighted sum of ``terms`` (term name → unweighted value), in the terms' order."""
        return sum(getattr(self, k) * v for k, v in terms.items())


@dataclass(frozen=True)
class NavConfig:
    """Everything that defines an ``NCLIndoorNav-v0`` instance (see the env's docstring).

    ``domains`` accepts a domain spec (names, groups, ``.toml``/``.json`` files, comma-separated),
    a :class:`~envs.domains.Domain` or a sequence of them, and holds the resolved tuple;
    ``perception`` accepts a spec string, a :class:`~ncl_nav.nav.perception.PerceptionSpec` or a
    :class:`~ncl_nav.nav.perception.Perception` instance, and holds the spec (or the instance).
    """

    domains: tuple[Domain, ...] | str = "base"
    perception: PerceptionSpec | Perception | str = "oracle"
    camera: CameraConfig = field(default_factory=CameraConfig)
    lidar: LidarConfig | str = field(default_factory=LidarConfig)  # a config or a lidar preset name
    robot: RobotConfig = field(default_factory=RobotConfig)
    shield: ShieldConfig = field(default_factory=ShieldConfig)  # a mode name is ShieldConfig(mode)
    mask_size: tuple[int, int] = (40, 30)  # observation mask width, height
    scan_bins: int = field(default=360, metadata={"min": 1})  # lidar beams grouped (minimum range per bin)
    include_rgb: bool = False
    min_goal_distance: float = field(default=4.0, metadata={"min": 0.1})  # geodesic metres
    max_goal_distance: float = field(default=15.0, metadata={"min": 0.1})
    success_radius: float = field(default=0.5, metadata={"min": 0.05})
    terminate_on_collision: bool = True
    episodes_per_building: int = field(default=20, metadata={"min": 1})  # then a fresh building and client
    support_shots: int = field(default=1, metadata={"min": 1})  # K labelled frames per domain to adapt from
    waypoint_lookahead: float = field(default=1.5, metadata={"min": 0.0})  # metres along the map's path
    # Seconds held by the shield without getting anywhere before the waypoint is replanned around
    # the shield's costmap obstacles (ncl_nav.nav.replan; 0: never, the map's route throughout).
    replan_after: float = field(default=3.0, metadata={"min": 0.0, "max": 60.0})
    # How the shield and the observation's ``scan`` read the lidar: "calibrated" with the robot's
    # calibrated mount (the building's true lidar yaw and offset: a deployed robot is calibrated),
    # "nominal" as if mounted exactly as designed (the misregistration experiments). The segmenters
    # always get the raw scan: registering it is their job (the paper's learned registration).
    lidar_calibration: str = field(default="calibrated", metadata={"choices": ("calibrated", "nominal")})
    reward: RewardWeights = field(default_factory=RewardWeights)
    # Where a learned perception runs (ncl.devices: "cpu", "cuda", "auto" = CUDA when available).
    device: str = field(default="cpu", metadata={"choices": ("cpu", "cuda", "auto")})
    # PyBullet's renderer: "tiny" (TinyRenderer, CPU, the default every figure was measured with)
    # or "egl" (eglRendererPlugin, OpenGL; falls back to tiny with a warning where it cannot load).
    renderer: str = field(default="tiny", metadata={"choices": ("tiny", "egl")})

    def __post_init__(self):
        # Resolved here, once: dataclasses.replace passes resolved values back in, which are kept.
        object.__setattr__(self, "domains", tuple(resolve_domains(self.domains)))
        if not isinstance(self.perception, Perception):
            object.__setattr__(self, "perception", resolve_perception(self.perception))
        if isinstance(self.shield, str):
            if self.shield not in SHIELD_MODES:
                raise ConfigError(f"shield = {self.shield!r} is not one of: {', '.join(SHIELD_MODES)}")
            object.__setattr__(self, "shield", ShieldConfig(self.shield))
        if isinstance(self.lidar, str):
            object.__setattr__(self, "lidar", lidar_preset(self.lidar))
        if isinstance(self.reward, Mapping):
            object.__setattr__(self, "reward", from_dict(RewardWeights, dict(self.reward), "reward"))
        for name, kind in (
            ("camera", CameraConfig),
            ("lidar", LidarConfig),
            ("robot", RobotConfig),
            ("shield", ShieldConfig),
            ("reward", RewardWeights),
        ):
            if not isinstance(getattr(self, name), kind):
                raise ConfigError(f"{name} = {getattr(self, name)!r} must be a {kind.__name__}")
        check_bounds(self)
        if len(self.mask_size) != 2 or min(self.mask_size) < 1:
            raise ConfigError(f"mask_size = {self.mask_size!r} must be two positive integers (width, height)")
        beams = self.lidar.num_beams
        if beams % self.scan_bins:
            valid = ", ".join(str(d) for d in range(1, beams + 1) if beams % d == 0)
            raise ConfigError(f"scan_bins = {self.scan_bins} must divide the lidar's {beams} beams; valid: {valid}")
        if not self.min_goal_distance < self.max_goal_distance:
            raise ConfigError(
                f"need min_goal_distance < max_goal_distance, got {self.min_goal_distance}, {self.max_goal_distance}"
            )

    @property
    def resolution(self) -> tuple[int, int]:
        """Camera (width, height)."""
        return (self.camera.width, self.camera.height)


def _resolution(config: NavConfig, value) -> dict:
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise ConfigError(f"resolution = {value!r} must be (width, height), e.g. (160, 120)")
    width, height = value
    return {"camera": dataclasses.replace(config.camera, width=width, height=height)}


def _sensors(config: NavConfig, value) -> dict:
    preset = sensor_preset(value)
    return {
        "camera": dataclasses.replace(config.camera, imaging=imaging_preset(preset.imaging)),
        "lidar": lidar_preset(preset.lidar),
    }


def _shield(config: NavConfig, value) -> dict:
    if isinstance(value, ShieldConfig):
        return {"shield": value}
    if value not in SHIELD_MODES:
        raise ConfigError(f"shield = {value!r} is not one of: {', '.join(SHIELD_MODES)}")
    return {"shield": dataclasses.replace(config.shield, mode=value)}


#: Flat ``make_config`` keywords that set a field of a composed spec: name → (config, value) → fields.
ALIASES: dict[str, Any] = {
    "resolution": _resolution,  # camera width, height
    "sensors": _sensors,  # a sensor preset (realistic | ideal): the camera's imaging and the lidar
    "shield": _shield,  # a mode (mask | lidar | none) or a ShieldConfig
    "shield_horizon": lambda c, v: {"shield": dataclasses.replace(c.shield, horizon=v)},  # seconds swept
    "shield_margin": lambda c, v: {"shield": dataclasses.replace(c.shield, margin=v)},  # metres around the footprint
}

#: The named presets, the one registry of them.
PRESETS: dict[str, NavConfig] = {
    "default": NavConfig(),
    # PPO training and the safety benchmark (the shipped policy's preset).
    "fast": NavConfig(camera=CameraConfig(80, 60), mask_size=(40, 30), scan_bins=90),
    # The paper's camera; the shield keeps a grid as fine as the observation's mask.
    "paper": NavConfig(camera=CameraConfig(640, 480), mask_size=(80, 60), shield=ShieldConfig(cells=(80, 60))),
}


def make_config(config: str | NavConfig | None = None, **overrides) -> NavConfig:
    """A preset (by name) or a config, with keyword overrides: any :class:`NavConfig` field or
    :data:`ALIASES` keyword. An unknown preset is a :class:`~envs.config.ConfigError`, an unknown
    keyword a ``TypeError`` (as for any function), both naming the valid ones."""
    if config is None:
        config = "default"
    if isinstance(config, str):
        if config not in PRESETS:
            raise ConfigError(f"unknown preset {config!r}; valid: {', '.join(PRESETS)}")
        config = PRESETS[config]
    if not isinstance(config, NavConfig):
        raise ConfigError(f"config = {config!r} must be a preset name ({', '.join(PRESETS)}) or a NavConfig")
    names = {f.name for f in dataclasses.fields(NavConfig)} | set(ALIASES)
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise TypeError(f"unknown NCLIndoorNav-v0 argument {unknown[0]!r}; valid: {', '.join(sorted(names))}")
    # A sensor preset first, so that explicit camera= and lidar= override what it sets
    # (sensors="ideal" with lidar="tim571": the ideal camera and a TiM571).
    if "sensors" in overrides:
        config = dataclasses.replace(config, **_sensors(config, overrides["sensors"]))
    config = dataclasses.replace(config, **{k: v for k, v in overrides.items() if k not in ALIASES})
    # ``shield`` before its fields, so that shield="lidar" and shield_horizon=2.0 combine in any order.
    rest = sorted((k for k in overrides if k in ALIASES and k != "sensors"), key=lambda k: k != "shield")
    for name in rest:
        config = dataclasses.replace(config, **ALIASES[name](config, overrides[name]))
    return config
