"""``NCLIndoorNav-v0``: point-goal navigation through generated buildings, seen through a
pluggable perception module.

The env is a short template over components, each usable on its own: the configuration
(``ncl_nav.nav.config``), the task — start/goal, progress, waypoint, SPL —
(``ncl_nav.nav.task``), the observation (``ncl_nav.nav.observation``), the support frames
perceptions adapt from (``ncl_nav.nav.support``), the perception plug-ins
(``ncl_nav.nav.perception``), the safety shield (``ncl_nav.nav.shield``) and the composite
render (``ncl_nav.nav.render``). The scripted reference agent is in ``ncl_nav.nav.agents`` and
the benchmark in ``benchmarks/bench_env.py``.
"""

from __future__ import annotations

import math
import os

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs import semantics as sem
from envs.building import generate_building
from envs.config import ConfigError
from envs.domains import Domain, resolve_domains
from envs.world import World
from ncl_nav.nav.config import NavConfig, make_config
from ncl_nav.nav.observation import observation_space, observe, registered_scan
from ncl_nav.nav.perception import (
    CheckedPerception,
    Perception,
    PerceptionSpec,
    make_perception,
    plugin_name,
)
from ncl_nav.nav.render import composite
from ncl_nav.nav.replan import StuckDetector, blocked_cells
from ncl_nav.nav.shield import Shield
from ncl_nav.nav.support import DomainAdapter
from ncl_nav.nav.task import Floor, NavTask

RESET_OPTIONS = ("domain", "episode")
#: Keys of the ``episode`` reset option (a fixed suite's episode, e.g. the gauntlet's).
EPISODE_KEYS = ("domain", "building", "start", "yaw", "goal")

_NO_COPY = (
    "NCLIndoorNavEnv cannot be copied or pickled: its PyBullet simulator would be shared with the copy; "
    "make another env with gym.make('NCLIndoorNav-v0', config=env.unwrapped.config) and reset it with the same "
    "seed (an episode is a function of its seed and options), and give a vector env a factory, not an env"
)


class NCLIndoorNavEnv(gym.Env):
    """Point-goal navigation for a skid-steer robot in a procedurally generated building.

    ## Description
    The robot starts on free floor and must reach a goal at least ``min_goal_distance``
    (geodesic) away. It sees the world through a perception module that turns its RGB image
    and 360-beam lidar scan into a freespace mask; that mask is the policy's main input.
    The episode's task is public as ``env.unwrapped.task`` (a ``ncl_nav.nav.task.NavTask``:
    ``start``, ``goal``, ``shortest``, ``free``, ``distance``, ``waypoint``, ``path_length``).

    ## Action Space
    ``Box(-1, 1, (2,), float32)``: normalised (v, ω), scaled to the robot's limits (1 m/s,
    1.5 rad/s). Values outside [-1, 1] are clipped; NaN/inf, complex or non-numeric values or a
    wrong shape are an error.

    ## Observation Space
    | key | space | meaning |
    |---|---|---|
    | ``freespace`` | ``Box(0, 255, (1, h, w), uint8)`` | perception mask at ``mask_size`` (255 = free) |
    | ``scan`` | ``Box(0, 1, (scan_bins,), float32)`` | lidar range / 5 m, minimum per bin |
    | ``goal`` | ``Box([0, -1, -1], [100, 1, 1], float32)`` | geodesic distance (m), cos and sin of the bearing |
    | ``waypoint`` | ``Box([0, -1, -1], [2, 1, 1], float32)`` | distance (m), cos, sin of the map waypoint's bearing |
    | ``velocity`` | ``Box([-1, -1.5], [1, 1.5], float32)`` | current (v, ω) |
    | ``rgb`` (``include_rgb``) | ``Box(0, 255, (H, W, 3), uint8)`` | the camera image |

    The waypoint plays the global planner of a navigation stack: it knows the building's map
    — walls, tables, cabinets, shelves — but not what moves (``ncl_nav.nav.task.MOVABLE``:
    chairs, stools, boxes, people), so those must be seen by perception and avoided by the
    policy: the part this benchmark measures, chair legs above all. When the shield has held the
    robot for ``replan_after`` seconds without progress, the route is replanned around the
    shield's costmap obstacles (``ncl_nav.nav.replan``; ``info["replanned"]``), as nav2 replans
    on its global costmap.

    ## Rewards
    ``progress`` (geodesic metres gained), ``success`` (on arrival), ``collision`` (on a
    contact step), ``time`` (every step), ``shield`` (a step the shield replaced the
    command), each weighted by ``RewardWeights``; the unweighted terms are in
    ``info["rewards"]``.

    ## Safety shield
    ``shield="mask"`` (default) sweeps the footprint along the command for
    ``shield_horizon`` seconds and rejects it if the sweep meets an obstacle of the mask
    (or, outside the camera's view, of the lidar); ``"lidar"`` uses the scan only; ``"none"``
    executes every command. The shield takes the perception's mask at camera resolution and
    reduces it to its own grid (``ShieldConfig.cells``), so its verdict does not depend on the
    observation's ``mask_size``. A rejected command becomes the admissible candidate nearest
    to it (``Shield._fallback``: slower, or turning differently). ``info`` reports
    ``proposed_action``, ``executed_action``, ``shield_intervened`` and ``shield_slowed`` (the
    speed capped within ``ShieldConfig.slow_zone`` of an obstacle).

    ## Starting State
    A building of one of ``domains`` (new every ``episodes_per_building`` episodes and on
    every seeded reset), start and goal drawn on the robot-reachable floor with the geodesic
    distance in [``min_goal_distance``, ``max_goal_distance``], a random start heading.

    ## Episode End
    Terminated on success (within ``success_radius`` of the goal) or, with
    ``terminate_on_collision``, on any contact with a non-floor body. Truncation is left to
    ``TimeLimit`` (registered with ``max_episode_steps``); the env returns ``truncated=False``.
    ``info["spl"]`` is reported at termination. A ``step()`` after termination, before the first
    ``reset()`` or after ``close()`` raises ``gymnasium.error.ResetNeeded``.

    ## Perception
    ``perception`` is a spec of ``ncl_nav.nav.perception`` (``oracle``, ``none``, ``ncl``,
    ``vision``, ``panet``, ``cwt``, ``bam``, a weights file, an import path), a
    ``PerceptionSpec`` or a ``Perception`` instance; it runs once per step and its mask feeds
    both the observation and the shield. A plug-in that adapts gets ``support_shots``
    labelled frames of each domain, once, from a separate building (``ncl_nav.nav.support``).
    Every mask is checked (``ncl_nav.nav.perception.check_mask``: a numpy array of the camera's
    H×W, uint8 or bool, 0 = obstacle, 1 = free); one out of that convention, or an exception from
    the plug-in's ``adapt``, ``select`` or ``predict``, is a one-line
    ``ncl_nav.nav.perception.PerceptionError`` naming the plug-in, chained to the plug-in's own
    exception (a ``ConfigError`` the plug-in raised stays a ``ConfigError``, naming it).

    ## Copying
    The env owns a PyBullet simulator, so ``copy.copy``, ``copy.deepcopy`` and ``pickle`` refuse it
    (a ``TypeError``): a copy would share the simulator. Make another env with the same config
    (``env.unwrapped.config`` pickles) and reset it with the same seed; vector envs take factories.

    ## Arguments
    ``gym.make("NCLIndoorNav-v0", config="default" | "fast" | "paper" | NavConfig, render_mode=None |
    "rgb_array", **overrides)`` where overrides are any ``NavConfig`` field (``perception="none"``,
    ``domains="novel"``, ``mask_size=(40, 30)``, ``camera=CameraConfig(...)``) or a flat keyword of
    ``ncl_nav.nav.config.ALIASES`` (``resolution=(80, 60)``, ``shield="lidar"``,
    ``shield_horizon``, ``shield_margin``). A bad value is an ``envs.config.ConfigError``.
    ``reset(options={"domain": d})`` switches the domain for the next episode: ``d`` is a domain
    name (looked up among the env's own ``domains`` first, then the built-ins), a domain file
    path or a ``Domain``. ``reset(seed=s, options={"episode": {...}})`` runs a suite's fixed
    episode; a seeded reset always starts in a new simulator (of the same drawn building, if the
    env is in it), so an episode is a function of its seed and options alone, not of the episodes
    before it.

    ## Version History
    - v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: str | NavConfig | None = None, render_mode: str | None = None, **overrides):
        self.config = c = make_config(config, **overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode {render_mode!r} is not supported; valid: rgb_array or None")
        self.render_mode = render_mode
        self.perception: Perception = make_perception(c.perception, device=c.device)
        name = c.perception.name if isinstance(c.perception, PerceptionSpec) else plugin_name(self.perception)
        self._plugin = CheckedPerception(self.perception, name, (c.camera.height, c.camera.width))
        self.adapter = DomainAdapter(self._plugin, c.support_shots, c.camera, c.lidar, c.robot, renderer=c.renderer)
        self.shield = Shield(c.shield, c.camera, c.robot, c.lidar)
        self._stuck = StuckDetector(0)  # sized in control steps once the world exists
        self.observation_space = observation_space(c)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.world: World | None = None
        self.domain: Domain | None = None
        self.floor: Floor | None = None  # of the current building
        self.task: NavTask | None = None  # of the current episode
        self._episodes_here = 0
        self._shown = None  # (frame, observed freespace) of the last observation, for render()
        self._ended = "before the first reset()"  # why step() must wait for a reset; None: it need not

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if options is None:
            options = {}
        if not isinstance(options, dict):
            raise ConfigError(f"reset options = {options!r} must be a dict with keys from: {', '.join(RESET_OPTIONS)}")
        # Bad options fail before anything changes (the random generator included).
        domain = self._domain_option(options)
        episode = self._episode_option(options)
        super().reset(seed=seed)
        c = self.config
        self._ended = "after a reset() that failed"
        if episode is not None:  # a fixed episode: its building, start, heading and goal
            self._new_world(episode["domain"], episode["building"], fresh=seed is not None)
            self._episodes_here += 1
            self.task = self.floor.task(episode["start"], episode["goal"], c.success_radius, c.waypoint_lookahead)
            yaw = episode["yaw"]
        else:
            rebuild = self.world is None or seed is not None or self._episodes_here >= c.episodes_per_building
            if domain is None and rebuild:
                domain = c.domains[int(self.np_random.integers(len(c.domains)))]
            if domain is not None:
                self._new_world(domain)
            self._episodes_here += 1
            self.task = self.floor.sample(
                self.np_random, c.min_goal_distance, c.max_goal_distance, c.success_radius, c.waypoint_lookahead
            )
            yaw = float(self.np_random.uniform(-math.pi, math.pi))
        self.world.reset_robot(*self.task.start, yaw)
        state = self.world.robot.state()
        self.task.begin(state.x, state.y)
        self.shield.reset((state.x, state.y, state.yaw))
        self._stuck = StuckDetector(int(round(c.replan_after * self.world.control_hz)))
        self._stuck.reset((state.x, state.y))
        zero = np.zeros(2, np.float32)
        obs, info = self._observe(state), self._info([], zero, zero, False, {})
        self._ended = None
        return obs, info

    def step(self, action):
        if self._ended is not None:
            raise gym.error.ResetNeeded(f"step() {self._ended}: call reset() before step()")
        proposed, rc = self._check_action(action), self.config.robot
        before = self.world.robot.state()
        v, w, intervened = self.shield.filter(
            float(proposed[0]) * rc.max_linear,
            float(proposed[1]) * rc.max_angular,
            (before.x, before.y, before.yaw),
            self.task.waypoint,
            velocity=(before.v, before.omega, before.v_lat),
        )
        touched = self.world.step(v, w)
        after = self.world.robot.state()
        progress = self.task.update(after.x, after.y)
        # The back-up recovery's own steps do not count toward being stuck (Shield.recover).
        stuck = self._stuck.update((after.x, after.y), intervened and not self.shield.last_recovered)
        if stuck:  # nav2's recoveries: back up a little, and replan around what the costmap holds
            self.shield.recover()
        replanned = stuck and self._replan(after)
        obs = self._observe(after)
        collision = bool(touched)
        terms = {
            "progress": progress,
            "success": float(self.task.success),
            "collision": float(collision),
            "time": 1.0,
            "shield": float(intervened),
        }
        reward = self.config.reward.total(terms)
        terminated = self.task.success or (collision and self.config.terminate_on_collision)
        executed = np.array([v / rc.max_linear, w / rc.max_angular], np.float32)
        info = self._info(touched, proposed.astype(np.float32), executed, intervened, terms, terminated)
        info["replanned"] = replanned
        if terminated:
            self._ended = "after the episode ended (terminated)"
        return obs, float(reward), bool(terminated), False, info

    # -- the template's steps -------------------------------------------------------------------
    def _domain_option(self, options: dict) -> Domain | None:
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ConfigError(f"unknown reset option {unknown[0]!r}; valid: {', '.join(RESET_OPTIONS)}")
        if "domain" not in options:
            return None
        if "episode" in options:
            raise ConfigError("reset options domain and episode exclude each other (an episode names its domain)")
        return self._resolve_domain(options["domain"], "reset option domain")

    def _episode_option(self, options: dict) -> dict | None:
        if "episode" not in options:
            return None
        ep = options["episode"]
        if not isinstance(ep, dict) or sorted(ep) != sorted(EPISODE_KEYS):
            raise ConfigError(f"reset option episode = {ep!r} must be a dict with the keys {', '.join(EPISODE_KEYS)}")
        try:
            start, goal = tuple(float(v) for v in ep["start"]), tuple(float(v) for v in ep["goal"])
            yaw, building = float(ep["yaw"]), int(ep["building"])
        except (TypeError, ValueError) as e:
            raise ConfigError(
                f"reset option episode = {ep!r}: start/goal are (x, y), yaw a number, building an int"
            ) from e
        if len(start) != 2 or len(goal) != 2 or not all(map(math.isfinite, (*start, *goal, yaw))):
            raise ConfigError(f"reset option episode = {ep!r}: start and goal must be finite (x, y) pairs")
        domain = self._resolve_domain(ep["domain"], "reset option episode's domain")
        return {"domain": domain, "building": building, "start": start, "goal": goal, "yaw": yaw}

    def _resolve_domain(self, spec, what: str) -> Domain:
        if not isinstance(spec, (str, os.PathLike, Domain)):
            raise ConfigError(f"{what} = {spec!r} must be a domain name, a domain file or a Domain")
        # The env's own domains first: a domain read from a file is then passed on by its name.
        if isinstance(spec, str):
            for d in self.config.domains:
                if d.name == spec.strip():
                    return d
        found = resolve_domains(spec)
        if len(found) != 1:
            raise ConfigError(
                f"{what} = {spec!r} names {len(found)} domains ({', '.join(d.name for d in found)}); pass one"
            )
        return found[0]

    def _new_world(self, domain: Domain, building: int | None = None, fresh: bool = False) -> None:
        """Enter a new building of ``domain`` (seed ``building``, else drawn). A fixed episode in
        the building the env is in keeps its drawn layout, and keeps the simulator too unless
        ``fresh``: a seeded reset wants a new one (see :meth:`reset`)."""
        c = self.config
        seed = int(self.np_random.integers(2**31)) if building is None else int(building)
        world = self.world
        here = building is not None and world is not None and (self.domain, world.building.seed) == (domain, seed)
        if here and not fresh:
            return
        drawn = world.building if here else generate_building(domain, seed)
        if world is not None:
            world.close()
        # A new PyBullet client, not the old one with the robot teleported back: the solver keeps
        # state that resetting the bodies does not clear (contact caches, sleeping bodies; setting
        # deterministicOverlappingPairs was not enough), and an episode that followed another in
        # the same building parted from itself run alone (gauntlet lab 6: 133 steps against 129).
        self.world = World(drawn, camera=c.camera, lidar=c.lidar, robot=c.robot, renderer=c.renderer)
        mount = np.asarray(c.lidar.mount_xy, float)
        if c.lidar_calibration == "calibrated":  # the robot knows its lidar's true mount
            self.shield.set_mount(self.world.lidar.yaw_offset, mount + self.world.lidar.offset_xy)
        else:
            self.shield.set_mount(0.0, mount)
        if here:  # the same layout: the same floor, no new domain to adapt to
            return
        self.domain = domain
        self.adapter.enter(domain)
        self.floor = Floor.of(self.world)
        self._episodes_here = 0

    @staticmethod
    def _check_action(action) -> np.ndarray:
        raw = np.asarray(action)
        if raw.dtype.kind not in "biuf":  # complex, strings, objects: never silently cast
            raise ValueError(f"action {action!r} must be 2 real numbers (normalised v, omega), got dtype {raw.dtype}")
        a = raw.astype(np.float64)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,) (normalised v, omega), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action {a.tolist()} contains NaN or inf")
        return np.clip(a, -1.0, 1.0)

    def _replan(self, state) -> bool:
        """Stuck: route the waypoint around the obstacles in the shield's costmap
        (:mod:`ncl_nav.nav.replan`), inflated by the footprint's half-width and the shield's margin."""
        self._stuck.reset((state.x, state.y))
        inflation = self.config.robot.collision_footprint[1] / 2 + self.config.shield.margin
        blocked = blocked_cells(self.task.grid, self.shield.costmap.obstacle_points(), inflation)
        return self.task.replan(blocked, state.x, state.y, inflation)

    def _observe(self, state) -> dict:
        """Sense at robot state ``state``, run the perception once, and hand its mask to the
        observation and to the shield."""
        frame = self.world.observe(self.np_random)
        truth = frame.labels if self._plugin.needs_truth else None
        mask = self._plugin.predict(frame.rgb, frame.scan, truth=truth)
        yaw = self.shield.mount_yaw
        obs = observe(self.config, frame, mask, self.task, state, registered_scan(frame.scan, yaw, self.config))
        self.shield.observe(mask, frame.scan, (state.x, state.y, state.yaw))
        self._shown = (frame, obs["freespace"][0])
        return obs

    def _info(self, touched, proposed, executed, intervened, terms, done=False) -> dict:
        classes = sorted({self.world.body_class(b, link) for b, link in touched})
        task = self.task
        info = {
            "is_success": bool(task.success),
            "collision": bool(touched),
            "collision_class": sem.class_name(classes[0]) if classes else None,
            "collision_classes": [sem.class_name(c) for c in classes],
            # (class, body, link) of every part touched this step: tells one chair leg from another
            "contacts": [(sem.class_name(self.world.body_class(b, link)), int(b), int(link)) for b, link in touched],
            "cost": float(bool(touched)),
            "shield_intervened": bool(intervened),
            "shield_slowed": bool(self.shield.last_slowed),  # speed capped near an obstacle (not an intervention)
            "shield_recovery": bool(self.shield.last_recovered),  # the stuck robot's back-up recovery
            "replanned": False,  # set by step(): the waypoint was rerouted this step
            "proposed_action": proposed,
            "executed_action": executed,
            "distance_to_goal": task.distance,
            "path_length": task.path_length,
            "domain": self.domain.name,
            "rewards": terms,
            # seconds since the last beam of the scan in this observation (a rotating lidar's
            # latest complete revolution; 0 for an instantaneous scan)
            "scan_age": float(self._shown[0].scan_age) if self._shown is not None else 0.0,
        }
        if done:
            info["spl"] = task.spl
        return info

    def render(self):
        """One composite frame (``ncl_nav.nav.render``): the camera with the mask overlaid and the
        footprint the shield swept, the lidar polar plot, and a top-down map."""
        if self.render_mode != "rgb_array" or self._shown is None:
            return None
        frame, mask = self._shown
        s = self.world.robot.state()
        c = self.config
        return composite(
            frame,
            mask,
            (s.x, s.y, s.yaw),
            self.shield,
            self.task,
            self.world.grid,
            c.camera,
            c.lidar,
            self.world.robot.config.footprint,
        )

    def __reduce_ex__(self, protocol):
        raise TypeError(_NO_COPY)

    def close(self):
        self._ended, self._shown = "after close()", None
        if self.world is not None:
            self.world.close()
            self.world = None
