"""A building instantiated in its own PyBullet client, with the robot and its sensors.

The world owns one DIRECT client (created here; every call passes its id), so many worlds
can live in one process or in worker processes. Physics runs at ``physics_hz`` (240 Hz);
:meth:`World.step` advances one control period (``control_hz``, 10 Hz) with the base
controller updated every physics step.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from envs import semantics as sem
from envs.building import Building
from envs.bullet import p
from envs.config import ConfigError
from envs.objects import spawn
from envs.robot import Robot, configure_physics
from envs.sensor_presets import lidar_preset
from envs.sensors import RENDERERS, Camera, Lidar, disconnect, load_egl
from envs.specs import CameraConfig, LidarConfig, RobotConfig

_SHAPE_ARRAY_MAX = 16


@dataclass
class Frame:
    """One synchronised observation with its ground truth."""

    rgb: np.ndarray  # uint8 H×W×3
    labels: np.ndarray  # uint8 H×W class ids
    scan: np.ndarray  # float32 [num_beams] metres
    scan_class: np.ndarray  # uint8 [num_beams] class of each hit
    pose: np.ndarray  # float32 (x, y, yaw)
    scan_age: float = 0.0  # seconds since the scan's last beam (a rotating lidar's latest complete scan)

    @property
    def freespace(self) -> np.ndarray:
        """uint8 0/1 mask of visible floor."""
        return sem.freespace(self.labels)


def _domain_lidar(domain, configured: LidarConfig) -> LidarConfig:
    """The scanner a domain's ``[lidar] preset`` names. It must report the configured scan
    convention (beams, bearings, range): the shield, the observation and the models read scans
    by the configured one."""
    lidar = lidar_preset(domain.lidar.preset)
    keys = ("num_beams", "angle_min_deg", "increment_deg", "max_range", "height")
    differ = [k for k in keys if getattr(lidar, k) != getattr(configured, k)]
    if differ:
        raise ConfigError(
            f"domain {domain.name!r}: lidar preset {domain.lidar.preset!r} reports another scan than the robot's "
            f"({', '.join(differ)} differ); a domain may change the scanner, not the scan convention"
        )
    return lidar


_EGL_WARNED = False


def _warn_no_egl() -> None:
    global _EGL_WARNED
    if not _EGL_WARNED:  # once per process: a vector env builds a world per building
        warnings.warn(
            "renderer = 'egl': PyBullet's eglRendererPlugin could not load here (no EGL library or driver); "
            "rendering with the TinyRenderer instead",
            RuntimeWarning,
            stacklevel=3,
        )
        _EGL_WARNED = True


class World:
    """One building, one robot, one camera and one lidar in a private PyBullet client.

    ``renderer`` is the camera's: ``"tiny"`` (PyBullet's CPU TinyRenderer, the default) or
    ``"egl"`` (OpenGL through the EGL plug-in; :attr:`renderer` says which one is in use, as it
    falls back to the TinyRenderer with a warning where the plug-in cannot load).

    A world cannot be copied or pickled (a ``TypeError``): the copy would drive the same client."""

    def __init__(
        self,
        building: Building,
        camera: CameraConfig | None = None,
        lidar: LidarConfig | None = None,
        robot: RobotConfig | None = None,
        physics_hz: int = 240,
        control_hz: int = 10,
        renderer: str = "tiny",
    ):
        if renderer not in RENDERERS:
            raise ConfigError(f"renderer = {renderer!r} is not one of: {', '.join(RENDERERS)}")
        if physics_hz % control_hz:
            raise ValueError(f"physics_hz ({physics_hz}) must be a multiple of control_hz ({control_hz})")
        if building.domain.lidar.preset is not None:  # this domain's robots carry another scanner
            lidar = _domain_lidar(building.domain, lidar or LidarConfig())  # (checked before any client exists)
        self.building = building
        self.physics_hz, self.control_hz = physics_hz, control_hz
        self.client = p.connect(p.DIRECT)
        configure_physics(self.client, physics_hz)
        if renderer == "egl" and not load_egl(self.client):
            _warn_no_egl()
            renderer = "tiny"
        self.renderer = renderer  # the one in use: "egl" falls back to "tiny" where it cannot load
        self._tmp: str | None = None  # mesh files the EGL plug-in loads
        self._classes: dict[int, list[int]] = {}
        self.floor_bodies: set[int] = set()
        self.last_contacts: dict[tuple[int, int], tuple[float, float]] = {}  # of the last step()
        self._build_floors()
        self._build_walls()
        self.object_bodies = [self._add(*spawn(self.client, o)) for o in building.objects]
        # Where each movable object (chair, stool, box) was put: reset_robot puts pushed ones back.
        self._layout_poses = {
            body: p.getBasePositionAndOrientation(body, physicsClientId=self.client)
            for body, spec in zip(self.object_bodies, building.objects)
            if spec.mass > 0
        }
        self.robot = Robot(self.client, robot)
        self._add(self.robot.body, [sem.ROBOT] * 6)
        self.camera = Camera(self.client, camera, renderer=self.renderer)
        half = tuple(0.5 * v for v in self.robot.config.footprint)
        self.lidar = Lidar(self.client, lidar, footprint_half=half)
        self.lidar.set_misregistration(building.lidar_yaw_offset, building.lidar_offset_xy)
        self.label_lut = self._make_lut()
        self._filter_static_collisions()
        for body in self._layout_poses:  # changing a body's collision filter may wake it: asleep again
            p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=self.client)
        # Rays only see bodies after a collision-detection pass has built the broadphase.
        p.performCollisionDetection(physicsClientId=self.client)
        self.grid = building.grid
        self.time = 0.0  # seconds since the robot was last put down (reset_robot)
        self._history: list[tuple[float, float, float, float]] = []  # (t, x, y, unwrapped yaw)
        self._scan: tuple[tuple, np.ndarray, np.ndarray] | None = None  # ((revolution, noiseless), ranges, classes)
        self._last_frame_time: float | None = None
        self._closed = False

    # -- construction -------------------------------------------------------------------------
    def _add(self, body: int, classes: list[int]) -> int:
        self._classes[body] = classes
        return body

    def _floor_visual(self, surface, z: float) -> int:
        tex = surface.texture()
        r = surface.rect
        verts = [[r.x0, r.y0, z], [r.x1, r.y0, z], [r.x1, r.y1, z], [r.x0, r.y1, z]]
        uvs = [[x / tex.metres, y / tex.metres] for x, y, _ in verts]
        if self.renderer == "egl":  # the EGL plug-in cannot convert an in-memory mesh (it crashes): a file
            vis = p.createVisualShape(p.GEOM_MESH, fileName=self._obj_file(verts, uvs), physicsClientId=self.client)
        else:
            vis = p.createVisualShape(
                p.GEOM_MESH,
                vertices=verts,
                indices=[0, 1, 2, 0, 2, 3],
                uvs=uvs,
                normals=[[0, 0, 1]] * 4,
                physicsClientId=self.client,
            )
        return vis, self._load_texture(tex.image)

    def _obj_file(self, verts, uvs) -> str:
        """A two-triangle Wavefront OBJ of a floor quad, in a folder deleted at :meth:`close` (the
        plug-in reads it when the body is created)."""
        if self._tmp is None:
            self._tmp = tempfile.mkdtemp(prefix="ncl-egl-")
        path = os.path.join(self._tmp, f"floor{len(os.listdir(self._tmp))}.obj")
        lines = [f"v {x} {y} {z}" for x, y, z in verts] + [f"vt {u} {v}" for u, v in uvs] + ["vn 0 0 1"]
        lines += ["f 1/1/1 2/2/1 3/3/1", "f 1/1/1 3/3/1 4/4/1"]
        with open(path, "w") as f:
            f.write("\n".join(lines) + "\n")
        return path

    def _load_texture(self, image: np.ndarray) -> int:
        """PyBullet loads textures from files only; the file is deleted right after."""
        fd, path = tempfile.mkstemp(suffix=".png")
        os.close(fd)
        try:
            cv2.imwrite(path, cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            return p.loadTexture(path, physicsClientId=self.client)
        finally:
            os.unlink(path)

    def _build_floors(self) -> None:
        base, *rooms = self.building.floors
        vis, tex = self._floor_visual(base, 0.0)
        col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self.client)
        body = p.createMultiBody(0, col, vis, physicsClientId=self.client)
        p.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=self.client)
        self._texture(body, tex)
        self.floor_bodies.add(self._add(body, [sem.FLOOR]))
        for i, surface in enumerate(rooms):
            vis, tex = self._floor_visual(surface, 0.0008 * (i + 1))  # above the base, no z-fighting
            body = p.createMultiBody(0, -1, vis, physicsClientId=self.client)
            self._texture(body, tex)
            self.floor_bodies.add(self._add(body, [sem.FLOOR]))

    def _texture(self, body: int, tex: int) -> None:
        p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=self.client)

    def _build_walls(self) -> None:
        """Walls as a few compound bodies: Bullet's per-step cost grows with the number of
        bodies, and walls need no per-part labels. PyBullet's shape arrays crash beyond 16
        shapes, hence the chunks."""
        h = self.building.plan.wall_height
        walls = self.building.plan.walls
        rgba = [*self.building.wall_rgb, 1.0]
        tex_id = self._load_texture(self.building.wall_texture().image) if self.building.wall_texture_seed else None
        self.wall_bodies = []
        for i in range(0, len(walls), _SHAPE_ARRAY_MAX):
            chunk = walls[i : i + _SHAPE_ARRAY_MAX]
            halves = [[w.width / 2, w.depth / 2, h / 2] for w in chunk]
            centres = [[*w.center, h / 2] for w in chunk]
            n = len(chunk)
            col = p.createCollisionShapeArray(
                [p.GEOM_BOX] * n, halfExtents=halves, collisionFramePositions=centres, physicsClientId=self.client
            )
            vis = p.createVisualShapeArray(
                [p.GEOM_BOX] * n,
                halfExtents=halves,
                visualFramePositions=centres,
                visualFrameOrientations=[[0, 0, 0, 1]] * n,
                rgbaColors=[rgba] * n,
                physicsClientId=self.client,
            )
            body = p.createMultiBody(0, col, vis, physicsClientId=self.client)
            if tex_id is not None:
                self._texture(body, tex_id)
            self.wall_bodies.append(self._add(body, [sem.WALL]))

    def _filter_static_collisions(self) -> None:
        """Fixed bodies collide only with the robot and movable objects, never with each other.

        Every table leg rests on the floor; without this Bullet computes those fixed-fixed
        contacts every physics step (most of the step time). Movable objects (chairs, stools,
        boxes: ``ObjectSpec.mass > 0``) collide with the robot and the floor only, so they stand on
        the floor and never jump out of an overlap with a table or a wall when woken; they start
        asleep, so their resting contacts cost nothing until the robot wakes them. Rays cast with
        Bullet's default filter group (1), which every body but the robot accepts — so the lidar
        sees the building but never its own chassis.
        """
        ray_group, robot_group, static_group, movable_group, structure_group = 1, 2, 4, 8, 16
        movable = self._layout_poses  # the movable objects' bodies (their layout poses)
        for body, classes in self._classes.items():
            if body == self.robot.body:
                group, mask = robot_group, static_group | movable_group | structure_group
            elif body in movable:
                # The floor only among the building's bodies: a chair tucked under a table overlaps
                # its top by design and one set against a wall may overlap it by a centimetre, and
                # a solver pushing them apart would make the chair jump when it wakes — beside the
                # robot, which wakes it. So a pushed chair passes through a table, a wall or another
                # chair (after a collision, which ends an episode by default).
                group, mask = movable_group, robot_group | ray_group | structure_group
            elif body in self.floor_bodies:
                group, mask = structure_group, robot_group | ray_group | movable_group
            else:  # walls and fixed furniture
                group, mask = static_group, robot_group | ray_group
            for link in range(-1, len(classes) - 1):
                p.setCollisionFilterGroupMask(body, link, group, mask, physicsClientId=self.client)

    def _make_lut(self) -> np.ndarray:
        n_links = max(len(v) for v in self._classes.values())
        lut = np.full((max(self._classes) + 1, n_links), sem.VOID, dtype=np.uint8)
        for body, classes in self._classes.items():
            lut[body, : len(classes)] = classes
        return lut

    # -- simulation ---------------------------------------------------------------------------
    def body_class(self, body: int, link: int = -1) -> int:
        """Semantic class of (body, link); unknown bodies are ``void``."""
        classes = self._classes.get(body, [])
        return classes[link + 1] if 0 <= link + 1 < len(classes) else sem.VOID

    def restore_objects(self, tolerance: float = 1e-3) -> int:
        """Put every movable object the robot pushed back where the layout put it, at rest and
        asleep; returns how many moved. Objects within ``tolerance`` metres of their place and
        at rest (settled into the floor, untouched) are left alone, so an episode nobody pushed
        anything in leaves the world exactly as it was. Called by :meth:`reset_robot`: episodes
        that share a building must not inherit each other's pushes (the map, the start and goal
        sampling and the gauntlet's legs are the layout's)."""
        moved = 0
        for body, (pos, orn) in self._layout_poses.items():
            now, now_orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
            lin, ang = p.getBaseVelocity(body, physicsClientId=self.client)
            shift = max(abs(a - b) for a, b in zip(now, pos))
            turn = max(abs(a - b) for a, b in zip(now_orn, orn))
            if shift <= tolerance and turn <= tolerance and max(map(abs, (*lin, *ang))) < 1e-3:
                continue
            p.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=self.client)
            p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
            p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=self.client)
            moved += 1
        return moved

    def reset_robot(self, x: float, y: float, yaw: float, settle_steps: int = 12) -> None:
        """Put the robot at rest at (x, y, yaw) and let it settle on its wheels; objects it
        pushed before go back to their places first (:meth:`restore_objects`).

        The clock restarts at 0 and the robot counts as having stood there before, so the lidar
        has a complete scan at once; the camera's imaging state (auto exposure) starts over.
        """
        self.restore_objects()
        self.robot.reset_pose(x, y, yaw)
        for _ in range(settle_steps):
            self.robot.update(1.0 / self.physics_hz)
            p.stepSimulation(physicsClientId=self.client)
        self.time, self._scan, self._last_frame_time = 0.0, None, None
        self._history = []
        self._record_pose()
        self.camera.reset()

    def _record_pose(self) -> None:
        """Append the base pose to the history a rotating lidar's beams are cast from."""
        if self.lidar.config.rate_hz <= 0:
            return
        pos, orn = p.getBasePositionAndOrientation(self.robot.body, physicsClientId=self.client)
        yaw = p.getEulerFromQuaternion(orn)[2]
        if self._history:  # unwrap, so interpolation never turns the long way round
            prev = self._history[-1][3]
            yaw = prev + (yaw - prev + np.pi) % (2 * np.pi) - np.pi
        self._history.append((self.time, pos[0], pos[1], yaw))
        # Keep two revolutions and a control period: all a scan completed now can need.
        horizon = self.time - 2.0 / self.lidar.config.rate_hz - 1.0 / self.control_hz
        while len(self._history) > 2 and self._history[1][0] < horizon:
            self._history.pop(0)

    def poses_at(self, times: np.ndarray) -> np.ndarray:
        """Robot poses (x, y, yaw) at ``times`` (seconds on this world's clock), interpolated
        from the physics-rate history; before the first record, the pose the robot was put at."""
        h = np.asarray(self._history, dtype=np.float64)
        return np.stack([np.interp(times, h[:, 0], h[:, k]) for k in (1, 2, 3)], axis=1)

    def step(self, v: float, omega: float) -> list[tuple[int, int]]:
        """Drive with body command (v, ω) for one control period.

        Returns the (body, link) pairs the robot touched during the period (floor excluded).
        """
        self.robot.command(v, omega)
        touched: dict[tuple[int, int], tuple[float, float]] = {}
        dt = 1.0 / self.physics_hz
        for _ in range(self.physics_hz // self.control_hz):
            self.robot.update(dt)
            p.stepSimulation(physicsClientId=self.client)
            for body, link, x, y in self.robot.contact_points(self.floor_bodies):
                touched.setdefault((body, link), (x, y))
            self.time += dt
            self._record_pose()
        # Where each part was first touched (world xy, on its surface): a contact that ended
        # within the period is gone from the simulator by its end.
        self.last_contacts = touched
        return sorted(touched)

    def latest_scan(self, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray, float]:
        """(ranges, classes, age in s) of the rotating lidar's latest complete revolution.

        Revolutions start at multiples of ``1 / rate_hz`` on this world's clock and are complete
        when their last beam has fired (a full turn, or 3/4 of one for a 270° scanner); each is cast once,
        its native beams from the poses the robot had when they fired (scan skew), and returned
        again, older, until the next one completes — the scan arrives at its own rate, not once
        per control step. Fixed bodies never move and movable ones only while the robot pushes
        them (a collision, which ends an episode by default; they go back to their places at the
        next reset), so casting a past revolution now sees what it saw but for what it is pushing.
        """
        rate = self.lidar.config.rate_hz
        sweep = self.lidar.config.fov_deg / 360.0  # a 270° scanner's last beam fires 3/4 into the turn
        # Revolution k - 1 spans [(k - 1) / rate, k / rate) and is complete once its last beam fired.
        k = int(np.floor(self.time * rate + (1.0 - sweep) + 1e-9))
        end = k / rate
        key = (k, rng is None)
        if self._scan is None or self._scan[0] != key:
            bearings, share = self.lidar.beam_times(rng)
            poses = self.poses_at(end - (1.0 - share) / rate)
            self._scan = (key, *self.lidar.revolution(poses, self.label_lut, rng, bearings))
        return self._scan[1], self._scan[2], self.time - (end - (1.0 - sweep) / rate)

    def observe(self, rng: np.random.Generator | None = None) -> Frame:
        """Render the camera and read the lidar at the robot's current pose and time."""
        s = self.robot.state()
        pose = (s.x, s.y, s.yaw)
        light = self.building.light_at(s.x, s.y)
        dt = 0.0 if self._last_frame_time is None else self.time - self._last_frame_time
        self._last_frame_time = self.time
        rgb, labels = self.camera.render(
            pose, light, self.label_lut, self.building.ceiling_rgb, rng=rng, motion=(s.v, s.omega, dt)
        )
        age = 0.0
        if self.lidar.config.rate_hz > 0:
            if not self._history:  # never put down through reset_robot: it has stood here
                self._record_pose()
            scan, scan_class, age = self.latest_scan(rng)
        else:
            scan, scan_class = self.lidar.scan(pose, self.label_lut, rng)
        return Frame(rgb, labels, scan, scan_class, np.array(pose, dtype=np.float32), age)

    def close(self) -> None:
        """Disconnect the client; safe to call twice."""
        if not self._closed:
            if self.renderer == "egl":
                disconnect(self.client)
            else:
                p.disconnect(self.client)
            if self._tmp is not None:
                shutil.rmtree(self._tmp, ignore_errors=True)
            self._closed = True

    def __reduce_ex__(self, protocol):
        raise TypeError(
            "a World cannot be copied or pickled: a copy would drive the same PyBullet client (stepping it moves "
            "this robot, closing it disconnects this world); build another: World(world.building, camera=..., ...)"
        )

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
