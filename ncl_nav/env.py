"""``NCLIndoorNav-v0``: point-goal navigation through generated buildings, seen through a
pluggable perception module.

Task, observation, rewards, perception plug-ins (``ncl_nav.perception``), the safety shield
(``ncl_nav.shield``) and the composite render live here; the scripted reference agent is in
``ncl_nav.agents`` and the benchmark in ``benchmarks/bench_env.py``.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from dataclasses import dataclass, field

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs import semantics as sem
from envs.building import generate_building
from envs.domains import Domain, resolve_domains
from envs.planning import astar, distance_field, floor_grid
from envs.render import polar_plot, topdown_map
from envs.robot import RobotConfig
from envs.sensors import CameraConfig, LidarConfig
from envs.world import Frame, World
from envs.recording import drive
from ncl_nav.perception import Perception, SupportFrame, make_perception
from ncl_nav.shield import Shield, ShieldConfig


#: Object kinds a building's map does not know (they move between mapping and driving).
MOVABLE = frozenset({"chair", "stool", "low_obstacle", "person"})


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the named reward terms (each term is reported in ``info["rewards"]``)."""

    progress: float = 1.0  # per metre of geodesic distance gained
    success: float = 10.0
    collision: float = -10.0
    time: float = -0.01  # per control step
    shield: float = -0.1  # per step the shield replaced the command


@dataclass(frozen=True)
class NavConfig:
    """Everything that defines an ``NCLIndoorNav-v0`` instance."""

    domains: str = "base"
    resolution: tuple[int, int] = (160, 120)  # camera width, height
    mask_size: tuple[int, int] = (40, 30)  # observation mask width, height
    scan_bins: int = 360  # lidar beams grouped into this many bins (minimum range per bin)
    include_rgb: bool = False
    perception: str | Perception = "oracle"  # a plug-in name or instance
    shield: str = "mask"  # mask | lidar | none
    shield_horizon: float = 1.0  # seconds swept
    shield_margin: float = 0.05  # metres around the footprint
    min_goal_distance: float = 4.0  # geodesic metres
    max_goal_distance: float = 15.0
    success_radius: float = 0.5
    terminate_on_collision: bool = True
    episodes_per_building: int = 20  # then a fresh building (and a fresh PyBullet client)
    support_shots: int = 1  # K labelled frames per domain for perceptions that adapt
    waypoint_lookahead: float = 1.5  # metres along the walls-only shortest path
    reward: RewardWeights = field(default_factory=RewardWeights)

    def __post_init__(self):
        if 360 % self.scan_bins:
            raise ValueError(f"scan_bins = {self.scan_bins} must divide 360")
        if not 0 < self.min_goal_distance < self.max_goal_distance:
            raise ValueError(f"need 0 < min_goal_distance < max_goal_distance, got "
                             f"{self.min_goal_distance}, {self.max_goal_distance}")
        if self.success_radius <= 0 or self.episodes_per_building < 1:
            raise ValueError("success_radius must be positive and episodes_per_building at least 1")


PRESETS: dict[str, NavConfig] = {
    "default": NavConfig(),
    "fast": NavConfig(resolution=(80, 60), mask_size=(40, 30), scan_bins=90),
    "paper": NavConfig(resolution=(640, 480), mask_size=(80, 60)),
}


def make_config(config: str | NavConfig | None = None, **overrides) -> NavConfig:
    """A preset (by name) or a config, with keyword overrides; unknown names are errors."""
    if config is None:
        config = "default"
    if isinstance(config, str):
        if config not in PRESETS:
            raise KeyError(f"unknown preset {config!r}; valid: {', '.join(PRESETS)}")
        config = PRESETS[config]
    names = {f.name for f in dataclasses.fields(NavConfig)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise TypeError(f"unknown NCLIndoorNav-v0 argument {unknown[0]!r}; valid: {', '.join(sorted(names))}")
    return dataclasses.replace(config, **overrides)


class NCLIndoorNavEnv(gym.Env):
    """Point-goal navigation for a skid-steer robot in a procedurally generated building.

    ## Description
    The robot starts on free floor and must reach a goal at least ``min_goal_distance``
    (geodesic) away. It sees the world through a perception module that turns its RGB image
    and 360-beam lidar scan into a freespace mask; that mask is the policy's main input.

    ## Action Space
    ``Box(-1, 1, (2,), float32)``: normalised (v, ω), scaled to the robot's limits (1 m/s,
    1.5 rad/s). Values outside [-1, 1] are clipped; NaN/inf or a wrong shape is an error.

    ## Observation Space
    | key | space | meaning |
    |---|---|---|
    | ``freespace`` | ``Box(0, 255, (1, h, w), uint8)`` | perception mask at ``mask_size`` (255 = free) |
    | ``scan`` | ``Box(0, 1, (scan_bins,), float32)`` | lidar range / 5 m, minimum per bin |
    | ``goal`` | ``Box([0, -1, -1], [100, 1, 1], float32)`` | geodesic distance (m), cos and sin of the bearing |
    | ``waypoint`` | ``Box([0, -1, -1], [2, 1, 1], float32)`` | distance (m), cos and sin of the bearing of a point ``waypoint_lookahead`` m ahead on the shortest path through the building's *map* (walls and heavy furniture, no movable objects) |
    | ``velocity`` | ``Box([-1, -1.5], [1, 1.5], float32)`` | current (v, ω) |
    | ``rgb`` (``include_rgb``) | ``Box(0, 255, (H, W, 3), uint8)`` | the camera image |

    The waypoint plays the global planner of a navigation stack: it knows the building's map
    — walls, tables, cabinets, shelves — but not what moves (``MOVABLE``: chairs, stools,
    boxes, people), so those must be seen by perception and avoided by the policy: the part
    this benchmark measures, chair legs above all.

    ## Rewards
    ``progress`` (geodesic metres gained), ``success`` (on arrival), ``collision`` (on a
    contact step), ``time`` (every step), ``shield`` (a step the shield replaced the
    command), each weighted by ``RewardWeights``; the unweighted terms are in
    ``info["rewards"]``.

    ## Safety shield
    ``shield="mask"`` (default) sweeps the footprint along the command for
    ``shield_horizon`` seconds and rejects it if the sweep meets an obstacle of the mask
    (or, outside the camera's view, of the lidar); ``"lidar"`` uses the scan only; ``"none"``
    executes every command. ``info`` reports ``proposed_action``, ``executed_action`` and
    ``shield_intervened``.

    ## Starting State
    A building of one of ``domains`` (new every ``episodes_per_building`` episodes), start
    and goal drawn on the robot-reachable floor with the geodesic distance in
    [``min_goal_distance``, ``max_goal_distance``], a random start heading.

    ## Episode End
    Terminated on success (within ``success_radius`` of the goal) or, with
    ``terminate_on_collision``, on any contact with a non-floor body. Truncation is left to
    ``TimeLimit`` (registered with ``max_episode_steps``); the env returns ``truncated=False``.

    ## Perception
    ``perception`` names a plug-in of ``ncl_nav.perception`` (``oracle``, ``none``, ``ncl``,
    ``vision``, ``panet``) or is a ``Perception`` instance. A plug-in that adapts gets
    ``support_shots`` labelled frames of each domain, once, from a separate building.

    ## Arguments
    ``gym.make("NCLIndoorNav-v0", config="default" | "fast" | "paper" | NavConfig, **overrides)``
    where overrides are any ``NavConfig`` field (``perception="none"``, ``domains="novel"``).
    ``reset(options={"domain": name_or_file})`` switches the domain for the next episode.

    ## Version History
    - v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: str | NavConfig | None = None, render_mode: str | None = None, **overrides):
        self.config = make_config(config, **overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported; valid: rgb_array or None")
        self.render_mode = render_mode
        self.domains: list[Domain] = resolve_domains(self.config.domains)
        self.perception: Perception = make_perception(self.config.perception)
        self.camera = CameraConfig(*self.config.resolution)
        self.lidar = LidarConfig()
        c = self.config
        w, h = c.mask_size
        obs = {
            "freespace": spaces.Box(0, 255, (1, h, w), np.uint8),
            "scan": spaces.Box(0.0, 1.0, (c.scan_bins,), np.float32),
            "goal": spaces.Box(np.array([0, -1, -1], np.float32), np.array([100, 1, 1], np.float32)),
            "waypoint": spaces.Box(np.array([0, -1, -1], np.float32), np.array([2, 1, 1], np.float32)),
            "velocity": spaces.Box(np.array([-1.0, -1.5], np.float32), np.array([1.0, 1.5], np.float32)),
        }
        if c.include_rgb:
            obs["rgb"] = spaces.Box(0, 255, (self.camera.height, self.camera.width, 3), np.uint8)
        self.observation_space = spaces.Dict(obs)
        self.shield = Shield(ShieldConfig(c.shield, c.shield_horizon, margin=c.shield_margin), self.camera,
                             RobotConfig(), self.lidar, c.mask_size)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.world: World | None = None
        self._episodes_here = 0
        self._next_domain: Domain | None = None
        self._frame: Frame | None = None
        self._adapted: set[str] = set()
        self._support_seed = 12345  # support buildings do not depend on the episode seeds

    # -- episode set-up -----------------------------------------------------------------------
    def _new_world(self, domain: Domain) -> None:
        if self.world is not None:
            self.world.close()
        seed = int(self.np_random.integers(2**31))
        self.world = World(generate_building(domain, seed), camera=self.camera, lidar=self.lidar)
        self.domain = domain
        self._adapt(domain)
        self._free = self.world.grid.free_space(self.world.robot.config.radius + 0.1)
        b = self.world.building
        mapped = [o.footprint_corners() for o in b.objects if o.kind not in MOVABLE]
        _, known = floor_grid(b.plan.width, b.plan.depth, b.plan.walls, mapped, resolution=self.world.grid.resolution)
        # The map's free space (walls + heavy furniture), shaped like the world's grid.
        self._wall_free = known.free_space(self.world.robot.config.radius + 0.1) | self._free
        self._episodes_here = 0

    def _adapt(self, domain: Domain) -> None:
        """Adapt the perception to ``domain`` once, from ``support_shots`` frames recorded with
        ground truth in a separate building of that domain — as an operator labels a few
        frames when the robot arrives somewhere new. Cached per domain."""
        if not self.perception.needs_support:
            return
        if domain.name in self._adapted:
            self.perception.select(domain.name)
            return
        seed = int(np.random.SeedSequence([self._support_seed, len(self._adapted)]).generate_state(1)[0])
        with World(generate_building(domain, seed), camera=self.camera, lidar=self.lidar) as support_world:
            rng = np.random.default_rng(seed)
            frames = list(drive(support_world, rng, self.config.support_shots * 20))[::20]
        support = [SupportFrame(f.rgb, f.scan, f.freespace) for f in frames]
        if "key" in inspect.signature(self.perception.adapt).parameters:
            self.perception.adapt(support, key=domain.name)
        else:  # a plug-in written before per-domain keys
            self.perception.adapt(support)
        self._adapted.add(domain.name)

    def _sample_task(self) -> None:
        grid, c = self.world.grid, self.config
        for _ in range(50):
            start = grid.sample_free(self._free, self.np_random)
            goal = grid.sample_free(self._free, self.np_random)
            if not c.min_goal_distance <= math.hypot(goal[0] - start[0], goal[1] - start[1]) <= c.max_goal_distance:
                continue
            cells = astar(self._free, grid.world_to_cell(*start), grid.world_to_cell(*goal))
            if cells is None:
                continue
            length = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(cells[:-1], cells[1:])) * grid.resolution
            if c.min_goal_distance <= length <= c.max_goal_distance:
                self.start, self.goal, self.shortest = start, goal, length
                self._field = distance_field(self._free, grid.world_to_cell(*goal), grid.resolution)
                self._wall_field = distance_field(self._wall_free, grid.world_to_cell(*goal), grid.resolution)
                return
        raise RuntimeError(f"no start/goal pair {c.min_goal_distance}-{c.max_goal_distance} m apart in "
                           f"{self.domain.name}/{self.world.building.seed}; lower min_goal_distance")

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = sorted(set(options) - {"domain"})
        if unknown:
            raise KeyError(f"unknown reset option {unknown[0]!r}; valid: domain")
        if "domain" in options:
            self._next_domain = resolve_domains(options["domain"])[0]
        if (self.world is None or seed is not None or self._next_domain is not None
                or self._episodes_here >= self.config.episodes_per_building):
            domain = self._next_domain or self.domains[int(self.np_random.integers(len(self.domains)))]
            self._next_domain = None
            self._new_world(domain)
        self._episodes_here += 1
        self._sample_task()
        yaw = float(self.np_random.uniform(-math.pi, math.pi))
        self.world.reset_robot(*self.start, yaw)
        state = self.world.robot.state()
        self._distance = self._geodesic(state)
        self._path_length = 0.0
        self.shield.reset()
        self._trail: list[tuple[float, float]] = []
        self._intervened = False
        obs = self._observe(state)
        zero = np.zeros(2, np.float32)
        return obs, self._info(False, [], 0.0, zero, zero, False, {})

    # -- stepping -----------------------------------------------------------------------------
    def _geodesic(self, s) -> float:
        """Geodesic distance to the goal from robot state ``s``, bilinear between cell centres:
        a per-cell value would make the progress reward jump in 10 cm steps."""
        grid = self.world.grid
        fx = (s.x - grid.origin[0]) / grid.resolution - 0.5
        fy = (s.y - grid.origin[1]) / grid.resolution - 0.5
        c0 = int(np.clip(math.floor(fx), 0, self._field.shape[1] - 2))
        r0 = int(np.clip(math.floor(fy), 0, self._field.shape[0] - 2))
        tx, ty = float(np.clip(fx - c0, 0, 1)), float(np.clip(fy - r0, 0, 1))
        f = self._field[r0 : r0 + 2, c0 : c0 + 2]
        return float((1 - ty) * ((1 - tx) * f[0, 0] + tx * f[0, 1]) + ty * ((1 - tx) * f[1, 0] + tx * f[1, 1]))

    def _waypoint(self, s) -> tuple[float, float]:
        """The point ``waypoint_lookahead`` metres down the walls-only geodesic field from the
        robot (steepest descent over 8-neighbours), or the goal if that is closer."""
        grid, field_ = self.world.grid, self._wall_field
        r, c = grid.world_to_cell(s.x, s.y)
        steps = int(round(self.config.waypoint_lookahead / grid.resolution))
        h, w = field_.shape
        for _ in range(steps):
            best, nxt = field_[r, c], None
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    rr, cc = r + dr, c + dc
                    if (dr or dc) and 0 <= rr < h and 0 <= cc < w and field_[rr, cc] < best:
                        best, nxt = field_[rr, cc], (rr, cc)
            if nxt is None:
                break
            r, c = nxt
        if field_[r, c] <= 0.5 * grid.resolution or math.hypot(self.goal[0] - s.x, self.goal[1] - s.y) < \
                self.config.waypoint_lookahead:
            return self.goal
        return (grid.origin[0] + (c + 0.5) * grid.resolution, grid.origin[1] + (r + 0.5) * grid.resolution)

    def _observe(self, s) -> dict:
        """Observation at robot state ``s`` (read once per step by the caller)."""
        rng = self.np_random
        self._frame = f = self.world.observe(rng)
        truth = f.labels if self.perception.needs_truth else None
        mask = self.perception.predict(f.rgb, f.scan, truth=truth)
        w, h = self.config.mask_size
        # A mask cell is free only if all of its pixels are: a 1-px chair leg must survive
        # the downsampling as an obstacle.
        small = cv2.resize(mask.astype(np.uint8) * 255, (w, h), interpolation=cv2.INTER_AREA) > 250
        self._mask = small.astype(np.uint8)
        self._trail.append((s.x, s.y))
        self.shield.observe(small, f.scan, (s.x, s.y, s.yaw))
        bins = f.scan.reshape(self.config.scan_bins, -1).min(axis=1) / self.lidar.max_range
        bearing = math.atan2(self.goal[1] - s.y, self.goal[0] - s.x) - s.yaw
        # The shield's fallback heads for the waypoint, not the goal: towards the goal may be
        # through a wall, and a robot the shield keeps turning towards a wall never gets out.
        self._waypoint_xy = wx, wy = self._waypoint(s)
        wd = math.hypot(wx - s.x, wy - s.y)
        wb = math.atan2(wy - s.y, wx - s.x) - s.yaw
        obs = {
            "freespace": small[None].astype(np.uint8) * 255,
            "scan": np.clip(bins, 0.0, 1.0).astype(np.float32),
            "goal": np.array([min(self._distance, 100.0), math.cos(bearing), math.sin(bearing)], np.float32),
            "waypoint": np.array([min(wd, 2.0), math.cos(wb), math.sin(wb)], np.float32),
            "velocity": np.clip(np.array([s.v, s.omega], np.float32), [-1.0, -1.5], [1.0, 1.5]).astype(np.float32),
        }
        if self.config.include_rgb:
            obs["rgb"] = f.rgb
        return obs

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,) (normalised v, omega), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action {a.tolist()} contains NaN or inf")
        a = np.clip(a, -1.0, 1.0)
        rc = self.world.robot.config
        before = self.world.robot.state()
        v, w, intervened = self.shield.filter(float(a[0]) * rc.max_linear, float(a[1]) * rc.max_angular,
                                              (before.x, before.y, before.yaw), self._waypoint_xy)
        executed = np.array([v / rc.max_linear, w / rc.max_angular], np.float32)
        self._intervened = intervened
        touched = self.world.step(v, w)
        after = self.world.robot.state()
        self._path_length += math.hypot(after.x - before.x, after.y - before.y)
        distance = self._geodesic(after)
        progress, self._distance = self._distance - distance, distance
        success = math.hypot(self.goal[0] - after.x, self.goal[1] - after.y) <= self.config.success_radius
        collision = bool(touched)
        terms = {"progress": progress, "success": float(success), "collision": float(collision), "time": 1.0,
                 "shield": float(intervened)}
        weights = dataclasses.asdict(self.config.reward)
        reward = sum(weights[k] * terms[k] for k in terms)
        terminated = success or (collision and self.config.terminate_on_collision)
        obs = self._observe(after)
        info = self._info(success, touched, float(collision), a.astype(np.float32), executed, intervened, terms,
                          terminated)
        return obs, float(reward), bool(terminated), False, info

    def _info(self, success, touched, cost, proposed, executed, intervened, terms, done=False) -> dict:
        classes = sorted({self.world.body_class(b, link) for b, link in touched})
        info = {
            "is_success": bool(success), "collision": bool(touched),
            "collision_class": sem.class_name(classes[0]) if classes else None,
            "collision_classes": [sem.class_name(c) for c in classes],
            "cost": cost, "shield_intervened": bool(intervened), "proposed_action": proposed,
            "executed_action": executed,
            "distance_to_goal": self._distance, "path_length": self._path_length, "domain": self.domain.name,
            "rewards": terms,
        }
        if done:
            info["spl"] = float(success) * self.shortest / max(self._path_length, self.shortest)
        return info

    def render(self):
        """One composite frame: the camera with the mask overlaid and the footprint the shield
        swept (green: admitted, red: rejected), the lidar polar plot, and a top-down map with
        the robot, goal and travelled path."""
        if self.render_mode != "rgb_array" or self._frame is None:
            return None
        f = self._frame
        height = 240
        mask = cv2.resize(self._mask, (f.rgb.shape[1], f.rgb.shape[0]), interpolation=cv2.INTER_NEAREST)
        cam = f.rgb.astype(np.float32)
        tint = np.where(mask[..., None] > 0, np.array([60, 180, 75], np.float32), np.array([230, 40, 40], np.float32))
        cam = (0.65 * cam + 0.35 * tint).astype(np.uint8)
        scale = height / cam.shape[0]
        cam = cv2.resize(cam, (int(cam.shape[1] * scale), height), interpolation=cv2.INTER_NEAREST)
        s = self.world.robot.state()
        if self.shield.last_sweep is not None:
            self._draw_sweep(cam, scale, (s.x, s.y, s.yaw))
        polar = polar_plot(f.scan, f.scan_class, self.lidar.max_range, self.camera.hfov_deg, size=height)
        grid = self.world.grid
        top = topdown_map(grid.occupied, grid.resolution, grid.origin, (s.x, s.y, s.yaw), self.goal, self._trail,
                          size=height, footprint=self.world.robot.config.footprint)
        top = np.pad(top, ((0, max(0, height - top.shape[0])), (0, 0), (0, 0)))[:height]
        sep = np.full((height, 4, 3), 255, np.uint8)
        return np.hstack([cam, sep, polar, sep, top])

    def _draw_sweep(self, img: np.ndarray, scale: float, pose) -> None:
        """Outline the footprint at each swept pose, projected into the (scaled) camera view."""
        x, y, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        hl, hw = self.shield.half
        colour = (230, 40, 40) if self._intervened else (60, 220, 60)
        for px, py, pth in self.shield.last_sweep[::2]:
            dx, dy = px - x, py - y
            bx, by, bth = c * dx + s * dy, -s * dx + c * dy, pth - yaw
            cc, ss = math.cos(bth), math.sin(bth)
            corners = np.array([[bx + cc * a - ss * b, by + ss * a + cc * b, 0.0]
                                for a, b in ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))])
            uv, z = self.camera.project(corners)
            if (z > self.camera.near).all():
                pts = np.round((uv + 0.5) * scale - 0.5).astype(np.int32)
                cv2.polylines(img, [pts], True, colour, 1, cv2.LINE_AA)

    def close(self):
        if self.world is not None:
            self.world.close()
            self.world = None
