"""A post-posed safety shield (Alshiekh et al. 2018) driven by the perception mask.

Before a command executes, the robot's footprint is swept along the commanded (v, ω) for a
short horizon against a rolling local costmap in the world frame
(:class:`~ncl_nav.nav.costmap.RollingCostmap`): every mask pixel is projected onto the floor with
the known camera geometry (a homography: the mask is about the floor); a free one clears its cell,
and an obstacle's lower edge in the image — where it stands on the floor — marks its cell (the
pixels above the edge would land behind the obstacle); an obstacle the camera sees over (a box:
free floor above it in the image) is marked beyond its lower edge up to where the floor shows
again, at most ``ShieldConfig.seen_over`` metres, so more of a box than its near face is in the
costmap. Every lidar beam clears the cells it crosses
and marks the one it ends in.
What is out of view is kept until it is seen again or falls out of the window — the floor right in
front of the bumper is below the camera's view. A command whose swept footprint holds an obstacle
cell is rejected and replaced by the admissible candidate nearest it (slower, steering, turning in
place, backing up, stop). Nothing looks behind the robot but the lidar, whose plane passes over low boxes,
so a reverse is admitted only onto floor the camera saw free or the robot drove over; a refused
reverse turns the robot in place, one way, until it has looked (nav2's spin recovery). Within
``ShieldConfig.slow_zone`` of an obstacle — now or along the command's next
``ShieldConfig.slow_lookahead`` seconds — the speed is capped (nav2 collision monitor's slowdown
zone): the sweep's unicycle model is not the skid-steer robot, and near an obstacle the difference
is a collision. The sweep carries the robot's measured sideways slide, dying away
(``ShieldConfig.slip_decay``), because a skid-steer base leaving a fast turn slides toward its
outside.

Modes: ``mask`` (above; where the camera looks the mask rules, so the verdict depends on the
segmenter: one that misses a chair leg lets the robot hit it), ``lidar`` (scan only — the classic
baseline), ``none``.

The shield takes the perception's mask at camera resolution, optionally reduces it to its own grid
(``ShieldConfig.cells``; default every pixel), whatever the policy's observation uses, so the verdict does not
change with the observation's ``mask_size``. The scan is read with the robot config's lidar mount
(the calibrated one), as the observation's ``scan`` is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from envs.config import ConfigError, check_bounds
from envs.specs import CameraConfig, LidarConfig, RobotConfig
from ncl_nav.nav.costmap import RollingCostmap
from ncl_nav.nav.masks import free_cells

SHIELD_MODES: tuple[str, ...] = ("mask", "lidar", "none")
#: Shares of a rejected command's forward speed the fallback tries (0: turning in place).
FALLBACK_SPEEDS: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1, 0.0)
#: Turn-rate offsets (shares of the top rate) from a rejected command's ω that the fallback tries.
FALLBACK_TURNS: tuple[float, ...] = (0.0, -0.25, 0.25, -0.5, 0.5, -1.0, 1.0)
#: Fallback candidates checked per batch (:meth:`Shield._admissible_ahead`): a batch holding the
#: answer early wastes its later checks, one at a time each check pays numpy's overhead
#: (measured: benchmarks/bench_shield.py, docs/results/shield-bench.md).
FALLBACK_CHUNK = 6
#: Share of the top turn rate of the turn in place that looks behind before a refused reverse.
LOOK_RATE = 0.5
#: The back-up recovery of a stuck robot (:meth:`Shield.recover`, nav2's BackUp behaviour): control
#: steps, and its speed (share of the top speed) onto floor known to be free and, where the floor
#: behind was never seen, by the sweep alone at a crawl.
RECOVERY_STEPS, RECOVERY_SPEED, BLIND_RECOVERY_SPEED = 20, 0.25, 0.1
#: Control steps of blind crawl an episode allows (0.4 m at the crawl): a robot stuck again and again
#: does not back up over floor it never saw metre after metre.
BLIND_RECOVERY_BUDGET = 40


@dataclass(frozen=True)
class ShieldConfig:
    """Shield parameters: mode, sweep horizon, footprint margin, mask grid, costmap and range."""

    mode: str = field(default="mask", metadata={"choices": SHIELD_MODES})
    horizon: float = field(default=1.0, metadata={"min": 0.05, "max": 10.0})  # seconds of motion swept
    samples: int = field(default=11, metadata={"min": 2})  # poses along the sweep
    margin: float = field(default=0.05, metadata={"min": 0.0, "max": 1.0})  # metres added around the footprint
    # Seconds the robot keeps its current (v, ω) before a new command takes hold (its velocity
    # loop needs about one 0.1 s control period to reach a command, e.g. 9 cm to stop from 1 m/s):
    # every sweep starts with it, so "turn in place" at speed is judged with the drift it has.
    latency: float = field(default=0.1, metadata={"min": 0.0, "max": 1.0})
    # The shield's own precision: the mask is reduced to this grid (width, height) before its
    # blocked cells are projected onto the floor; a cell is free only if all its pixels are. None:
    # every pixel (a coarser grid marks the floor in front of an obstacle with the cell's near part,
    # which a costmap keeps: corridors narrow and the robot freezes).
    cells: tuple[int, int] | None = None
    # Floor points projected per mask cell and axis: a far cell covers more floor than one costmap cell.
    cell_samples: int = field(default=1, metadata={"min": 1, "max": 8})
    max_range: float = field(default=4.0, metadata={"min": 0.0})  # ignore projected mask points beyond (metres)
    # Metres beyond an obstacle's lower edge that an obstacle the camera sees over (free floor above it
    # in the image: lower than the camera, a box) is marked, up to where the floor shows again: its top
    # and the floor it hides (0: off, only lower edges mark). A box seen from one side is otherwise
    # only its near face, and a robot swinging round it meets what was never marked. Bounded, because
    # a chair seat has floor above it in the image too, and its run projects metres behind the chair:
    # 1.5 m (results version 7) froze more episodes than it saved; 0.3 m is the default since
    # version 13 (docs/results/safety.md).
    seen_over: float = field(default=0.3, metadata={"min": 0.0, "max": 10.0})
    # nav2 collision monitor's slowdown zone: with an obstacle cell this close to the bare footprint
    # (metres) the command's speed is capped at ``slow_speed`` of the top speed. The sweep is a unicycle
    # model on 5-cm cells; a skid-steer robot sliding past a box at full speed strays from it by more
    # than the margin (the collisions left at results version 9: docs/results/safety.md). 0: off.
    slow_zone: float = field(default=0.15, metadata={"min": 0.0, "max": 2.0})
    slow_speed: float = field(default=0.35, metadata={"min": 0.05, "max": 1.0})
    # Seconds of the command's sweep (after the latency) that the slow zone looks along: a fast turn
    # that will bring the footprint's flank within ``slow_zone`` of an obstacle is slowed before it
    # gets there, not once it is alongside and sliding (a skid-steer base slides sideways in a fast
    # turn: docs/results/safety.md, results version 13). 0: the robot's pose now only.
    slow_lookahead: float = field(default=0.5, metadata={"min": 0.0, "max": 10.0})
    # Time constant (s) with which the robot's measured sideways slide dies away along the sweep:
    # the sweep is a unicycle model, and a skid-steer base leaving a fast turn slides 2-3 cm per
    # control step toward the outside of it. 0: the slide is ignored.
    slip_decay: float = field(default=0.3, metadata={"min": 0.0, "max": 5.0})
    costmap_size: float = field(default=8.0, metadata={"min": 1.0, "max": 100.0})  # metres, square window
    costmap_resolution: float = field(default=0.05, metadata={"min": 0.005, "max": 0.5})  # metres per cell

    def __post_init__(self):
        check_bounds(self)
        if self.cells is not None and (len(self.cells) != 2 or min(self.cells) < 1):
            raise ConfigError(f"shield cells = {self.cells!r} must be two positive integers (width, height)")


def _to_world(points: np.ndarray, pose) -> np.ndarray:
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    return points @ np.array([[c, s], [-s, c]]) + np.array([x, y])


class Shield:
    """Filters (v, ω) commands against the obstacles of a rolling costmap fed by mask and scan."""

    def __init__(self, config: ShieldConfig, camera: CameraConfig, robot: RobotConfig, lidar: LidarConfig):
        self.config, self.camera, self.robot, self.lidar = config, camera, robot, lidar
        # What the physics can touch (the wheels' sphere shapes included), not the drawn footprint.
        length, width = robot.collision_footprint
        self.half = (length / 2 + config.margin, width / 2 + config.margin)
        self.cells = tuple(config.cells) if config.cells else (camera.width, camera.height)
        self._ground = self._mask_ground_points(self.cells, config.cell_samples)
        # The floor point of every grid cell's centre (NaN where its ray misses the floor in range):
        # only the seen-over marking (``seen_over`` > 0) needs it.
        self._cell_xy = None
        if config.seen_over > 0:
            pts, hits, _ = self._mask_ground_points(self.cells, 1)
            self._cell_xy = np.full((self.cells[1] * self.cells[0], 2), np.nan)
            self._cell_xy[hits] = pts
            self._cell_xy = self._cell_xy.reshape(self.cells[1], self.cells[0], 2)
        self.costmap = RollingCostmap(config.costmap_size, config.costmap_resolution)
        # Only obstacles the longest sweep can reach matter to a verdict.
        # (The velocity loop overshoots max_linear by up to ~15 %.)
        travel = (config.horizon + config.latency) * 1.2 * robot.max_linear
        self._reach = travel + math.hypot(*self.half) + config.costmap_resolution
        # Sample times of a sweep: the latency's (its last is the horizon's first pose), the
        # horizon's, and each pose's time from now, in the order :meth:`_sweeps` lays them out.
        self._lag_t = np.linspace(0.0, config.latency, 3) if config.latency > 0 else np.zeros(0)
        self._horizon_t = np.linspace(0.0, config.horizon, config.samples)
        self._tau = np.concatenate([self._lag_t[:-1], config.latency + self._horizon_t])
        # The robot's measured body-frame (v, ω, sideways v) when the next verdict is made (a
        # (v, ω) pair set directly is read as without slide).
        self.velocity = (0.0, 0.0, 0.0)
        self._points = np.zeros((0, 2))  # obstacle cell centres near the robot, world frame
        self.mount_yaw, self.mount_xy = 0.0, np.zeros(2)  # the lidar's calibrated mount (base frame)
        self.last_sweep: np.ndarray | None = None  # (n, 3) poses of the last verdict (latency, then horizon)
        self.last_intervened = False  # whether the last verdict replaced the command
        self.last_slowed = False  # whether it capped the speed near an obstacle (slow_zone)
        self._look = 0.0  # direction (±1) of a turn looking behind for a refused reverse; 0: none
        self._recovery = 0  # control steps of back-up recovery left (recover())
        self._blind_left = BLIND_RECOVERY_BUDGET  # blind-crawl steps left this episode
        self.last_recovered = False  # whether the last verdict was the back-up recovery's

    def _mask_ground_points(self, cells, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Floor points (robot frame) at ``k``×``k`` sample positions inside each grid cell, which
        of them see the floor within range, and the (flat) grid cell each belongs to."""
        w, h = cells
        cam = self.camera
        us = (np.arange(w * k) + 0.5) * cam.width / (w * k) - 0.5
        vs = (np.arange(h * k) + 0.5) * cam.height / (h * k) - 0.5
        u, v = np.meshgrid(us, vs)
        rays = np.linalg.inv(cam.intrinsics) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
        T = cam.extrinsics
        d = T[:3, :3] @ rays
        t = T[:3, 3]
        with np.errstate(divide="ignore"):
            s = -t[2] / d[2]
        hits = (d[2] < 0) & (s * np.hypot(d[0], d[1]) < self.config.max_range)
        pts = (t[:2, None] + s * d[:2]).T
        cell = (np.arange(h * k) // k)[:, None] * w + (np.arange(w * k) // k)[None, :]
        return pts[hits], hits, cell.ravel()[hits]

    def set_mount(self, yaw: float, xy=(0.0, 0.0)) -> None:
        """The lidar's calibrated mount: its yaw (radians) and position on the base (metres)."""
        self.mount_yaw, self.mount_xy = float(yaw), np.asarray(xy, float)

    def reset(self, pose=(0.0, 0.0, 0.0)) -> None:
        """Forget every obstacle (a new episode) and centre the costmap on ``pose``."""
        self.costmap.reset(pose[:2])
        self._points = np.zeros((0, 2))
        self.last_sweep, self.last_intervened, self.last_slowed = None, False, False
        self._look, self._recovery, self.last_recovered = 0.0, 0, False
        self._blind_left = BLIND_RECOVERY_BUDGET

    def observe(self, mask: np.ndarray, scan: np.ndarray, pose) -> None:
        """Take in the perception's mask (the camera's H×W, non-zero = free) and the scan seen at
        ``pose``."""
        if mask.shape != (self.camera.height, self.camera.width):
            raise ValueError(
                f"the shield takes the mask at camera resolution {self.camera.height}x"
                f"{self.camera.width}, got shape {mask.shape}"
            )
        mode = self.config.mode
        if mode == "none":
            return
        costmap = self.costmap
        costmap.follow(pose[:2])
        # The scan first, so that where the camera looks the mask has the last word.
        angles = self.lidar.angles + self.mount_yaw
        hit = scan < self.lidar.max_range - 1e-3
        # A beam without a return says nothing (a dark leg may swallow it): it neither clears nor marks.
        pts = np.stack([scan[hit] * np.cos(angles[hit]), scan[hit] * np.sin(angles[hit])], axis=1) + self.mount_xy
        marks = np.ones(len(pts), bool)
        if mode == "mask":
            marks = ~self.camera.sees(np.c_[pts, np.zeros(len(pts))])  # in view, the mask marks
        costmap.update_lidar(_to_world(self.mount_xy[None], pose)[0], _to_world(pts, pose), marks)
        if mode == "mask":
            ground, _, cell = self._ground
            grid = mask != 0 if self.cells == (self.camera.width, self.camera.height) else free_cells(mask, self.cells)
            # Only an obstacle's lower edge in the image (free below it, or the bottom row) is where it
            # stands on the floor; the cells above it are its higher parts, which the floor homography
            # would put behind it — in the room behind a wall, where the costmap would keep them.
            edge = ~grid
            edge[:-1] &= grid[1:]
            if self.config.seen_over > 0:
                edge |= self._seen_over(grid)
            state = np.where(grid, 1, np.where(edge, 0, -1)).reshape(-1)[cell]  # 1 free, 0 mark, -1 nothing
            costmap.update_camera(_to_world(ground[state >= 0], pose), state[state >= 0] == 1)
        # The robot stands on its footprint: nothing can be there (nav2's footprint clearing).
        costmap.clear_box(pose, *(v / 2 for v in self.robot.collision_footprint))
        # Gathered once per observation: filter() checks its candidates against it.
        self._points = costmap.obstacle_points(pose[:2], self._reach)

    def _seen_over(self, free: np.ndarray) -> np.ndarray:
        """Obstacle cells of the shield's grid (rows top to bottom) in a vertical run with free floor
        right above it — an obstacle the camera sees over — whose floor point lies within
        ``seen_over`` metres of the run's lower edge's.

        A low box shows its near face and its top, then the floor beyond it. Only the lower edge
        is where it stands; its top projects onto the floor a little behind its true place, up to
        where the floor shows again — its depth and the floor it hides. Marking the run, up to the
        bound, keeps more of the box than its near face in the costmap (a lower edge alone is its
        near face: a robot swinging round its end would hit what was never marked; a box deeper
        than the bound keeps its far part unmarked). A run that reaches the image's top, or has no
        free cell above it (a wall, a cabinet), marks only its lower edge as before."""
        obstacle = ~free
        h = obstacle.shape[0]
        over = np.zeros_like(obstacle)
        for r in range(1, h):  # top down: the run continues up to a free cell
            over[r] = obstacle[r] & np.where(obstacle[r - 1], over[r - 1], free[r - 1])
        bottom = np.zeros(obstacle.shape, int)  # row of each obstacle cell's run's lower edge
        bottom[h - 1] = h - 1
        for r in range(h - 2, -1, -1):
            bottom[r] = np.where(obstacle[r + 1], bottom[r + 1], r)
        cols = np.broadcast_to(np.arange(obstacle.shape[1]), obstacle.shape)
        xy = self._cell_xy
        depth = np.hypot(*(xy - xy[bottom, cols]).transpose(2, 0, 1))
        with np.errstate(invalid="ignore"):
            return over & (depth <= self.config.seen_over)

    @staticmethod
    def _arcs(vs: np.ndarray, omegas: np.ndarray, pose, t: np.ndarray) -> np.ndarray:
        """Poses (candidates × len(t) × 3) of the unicycle model from ``pose`` under each (v, ω)."""
        x, y, yaw = pose
        v, w = np.asarray(vs, float)[:, None], np.asarray(omegas, float)[:, None]
        t = np.asarray(t, float)[None, :]
        th = yaw + w * t
        straight = np.abs(w) < 1e-6
        turn = np.where(straight, 1.0, w)  # any non-zero: the straight rows take the other branch
        px = np.where(straight, x + v * t * math.cos(yaw), x + v / turn * (np.sin(th) - math.sin(yaw)))
        py = np.where(straight, y + v * t * math.sin(yaw), y - v / turn * (np.cos(th) - math.cos(yaw)))
        return np.stack([px, py, np.broadcast_to(th, px.shape)], axis=2)

    def _sweeps(self, vs: np.ndarray, omegas: np.ndarray, pose) -> np.ndarray:
        """Poses (candidates × samples × 3, world frame) of the unicycle model: the robot's current
        velocity (:attr:`velocity`) for ``latency`` seconds, then each (v, ω) over the horizon —
        all shifted by the robot's sideways slide, dying away over ``slip_decay``."""
        c = self.config
        first = pose
        lag = np.zeros((0, 3))
        if c.latency > 0:
            lag = self._arcs([self.velocity[0]], [self.velocity[1]], pose, self._lag_t)[0]
            first = tuple(lag[-1])
            lag = lag[:-1]
        arcs = self._arcs(vs, omegas, first, self._horizon_t)
        sweeps = np.concatenate([np.broadcast_to(lag, (len(arcs), *lag.shape)), arcs], axis=1)
        slide = self.velocity[2] if len(self.velocity) > 2 else 0.0
        if c.slip_decay > 0 and slide != 0.0:
            # The slide carries on and dies away: its offset at time τ along the sweep is
            # v_lat · decay · (1 − e^(−τ/decay)), sideways from the heading now (it is over within a
            # few tenths of a second, in which the heading turns little).
            off = slide * c.slip_decay * (1.0 - np.exp(-self._tau / c.slip_decay))
            yaw = pose[2]
            sweeps[:, :, 0] -= off * math.sin(yaw)
            sweeps[:, :, 1] += off * math.cos(yaw)
        return sweeps

    def sweep(self, v: float, omega: float, pose) -> np.ndarray:
        """Poses (samples × 3, world frame) of :meth:`_sweeps` for one (v, ω): the robot's current
        velocity (:attr:`velocity`) for ``latency`` seconds, then (v, ω) over the horizon."""
        return self._sweeps([v], [omega], pose)[0]

    def recover(self) -> None:
        """The robot is stuck (the env's stuck detector): for the next ``RECOVERY_STEPS`` verdicts
        the command is replaced by a straight back-up, while one is admissible — onto floor known
        to be free at ``RECOVERY_SPEED``, else by the sweep alone (lidar and camera marks, nothing
        known about a box below the scan plane) at ``BLIND_RECOVERY_SPEED``, for at most
        ``BLIND_RECOVERY_BUDGET`` steps an episode. The back-up's steps are interventions (the
        shield replaced the command) but the env's stuck detector does not count them, or 2 s of
        backing up would make the robot "stuck" again before the policy has turned.

        Stuck is the robot nose-in where no turn gets it out and the policy keeps pushing (the
        fallback turns it a little each way), or placed facing a wall with the floor behind never
        seen: the frozen episodes on unseen buildings (docs/results/safety.md). A few decimetres
        back give the policy room to turn; the blind crawl is the one motion the shield allows onto
        unseen floor, and only here."""
        if self.config.mode != "none":
            self._recovery = RECOVERY_STEPS

    def _back_up(self, pose) -> tuple[float, float] | None:
        vmax = self.robot.max_linear
        if self.admissible(-RECOVERY_SPEED * vmax, 0.0, pose):
            return -RECOVERY_SPEED * vmax, 0.0
        if self._blind_left > 0 and self.admissible(-BLIND_RECOVERY_SPEED * vmax, 0.0, pose, rear=False):
            self._blind_left -= 1
            return -BLIND_RECOVERY_SPEED * vmax, 0.0
        return None

    def admissible(self, v: float, omega: float, pose, rear: bool = True) -> bool:
        """True if the footprint swept by (v, ω) stays clear of every obstacle point, and a reverse
        only backs onto floor known to be free.

        An obstacle already inside the margin now (the robot cannot always keep it out: the
        costmap's cells are 5 cm) would make every candidate fail, stopping included, and freeze
        the robot for good; for such a point a motion is admissible only if it never brings the
        point closer to the bare footprint than it is now — the robot may turn or back away from
        it, never close on it.

        Backing up: the camera looks forward and the lidar's plane passes over low boxes, so the
        floor behind the robot is known only where the camera saw it free or the footprint drove
        over it (:meth:`~ncl_nav.nav.costmap.RollingCostmap.floor_known_free`). A reverse whose
        rear edge (margin included) would cross any other cell is refused."""
        if self.config.mode == "none":
            return True
        poses = None
        if v < 0.0 and rear:  # rear=False: the back-up recovery's blind crawl (recover())
            poses = self.sweep(v, omega, pose)
            if not self._rear_known(poses):
                return False
        points = self._points
        if len(points) == 0:
            return True
        if poses is None:
            poses = self.sweep(v, omega, pose)
        return bool(self._clear(poses[None], pose)[0])

    def _clear(self, sweeps: np.ndarray, pose) -> np.ndarray:
        """Per sweep (sweeps × samples × 3 poses from ``pose``): its footprint, margin included,
        meets no obstacle point, and none already inside the margin comes closer to the bare
        footprint (the rules of :meth:`admissible`)."""
        k, n = sweeps.shape[:2]
        hx, hy = self.half
        lx, ly = self._local(self._points, sweeps.reshape(-1, 3))
        lx, ly = lx.reshape(k, n, -1), ly.reshape(k, n, -1)
        lx0, ly0 = self._local(self._points, np.asarray(pose, float)[None])
        close = ((lx0 <= hx) & (ly0 <= hy))[0]  # inside the margin now
        far = ~close
        ok = ~((lx[:, :, far] <= hx) & (ly[:, :, far] <= hy)).any(axis=(1, 2))
        if close.any():
            gap = self._gap(lx[:, :, close], ly[:, :, close])
            gap0 = self._gap(lx0[:, close], ly0[:, close])
            # A millimetre of slack: the sweep's samples of a motion that keeps its distance (an arc
            # around the point) would otherwise fail on rounding.
            ok &= ((gap >= gap0[None] - 1e-3) & (gap > 0.0)).all(axis=(1, 2))
        return ok

    def _admissible_ahead(self, vs: np.ndarray, omegas: np.ndarray, pose) -> np.ndarray:
        """:meth:`admissible` of many candidates at once, none of them a reverse (the fallback
        checks up to ~30 per rejected command, and one at a time they cost more than the rest of
        the step): the same :meth:`_sweeps` (:meth:`sweep` is its one-candidate case) and the same
        :meth:`_clear`, so the same verdicts."""
        if self.config.mode == "none" or len(self._points) == 0 or len(vs) == 0:
            return np.ones(len(vs), bool)
        if (vs < 0.0).any():
            raise ValueError("_admissible_ahead takes no reverse: a reverse also needs the floor behind")
        return self._clear(self._sweeps(vs, omegas, pose), pose)

    def _gap(self, lx: np.ndarray, ly: np.ndarray) -> np.ndarray:
        """Metres from the bare footprint (margin left out) to points at body-frame |x|, |y|."""
        m = self.config.margin
        return np.hypot(np.maximum(lx - (self.half[0] - m), 0.0), np.maximum(ly - (self.half[1] - m), 0.0))

    @staticmethod
    def _local(points: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """|x|, |y| (poses × points) of world points in each pose's body frame."""
        dx = points[None, :, 0] - poses[:, None, 0]
        dy = points[None, :, 1] - poses[:, None, 1]
        c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
        return np.abs(c * dx + s * dy), np.abs(-s * dx + c * dy)

    def _rear_known(self, poses: np.ndarray) -> bool:
        """Whether the rear edge of the footprint, at every pose of a sweep, lies on floor known to be
        free. The edge is the margin's behind the robot, but the bare footprint's wide, less half a
        cell: driving forward clears the cells whose centres the bare footprint covers, so the
        margin's sides and the outermost half cell are never known from the robot's own track."""
        hx = self.half[0]
        res = self.config.costmap_resolution
        hy = self.robot.collision_footprint[1] / 2 - res / 2
        edge_y = np.linspace(-hy, hy, int(math.ceil(2 * hy / (res / 2))) + 1)
        c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
        wx = poses[:, 0:1] + c * -hx - s * edge_y[None, :]
        wy = poses[:, 1:2] + s * -hx + c * edge_y[None, :]
        return bool(self.costmap.floor_known_free(np.stack([wx.ravel(), wy.ravel()], axis=1)).all())

    def filter(self, v: float, omega: float, pose, goal_xy, velocity=None) -> tuple[float, float, bool]:
        """(v, ω, intervened): the command if admissible, else the admissible candidate nearest
        it (:meth:`_fallback`), else stop — then slowed near obstacles (:meth:`_slow_down`;
        :attr:`last_slowed`). ``velocity``: the robot's measured body-frame (v, ω) now, optionally
        with its sideways velocity (default: at rest)."""
        if velocity is None:
            velocity = (0.0, 0.0)
        self.velocity = (float(velocity[0]), float(velocity[1]), float(velocity[2]) if len(velocity) > 2 else 0.0)
        self.last_recovered = False
        if self._recovery > 0:
            self._recovery -= 1
            back = self._back_up(pose)
            if back is not None:
                self.last_sweep = self.sweep(*back, pose)
                self.last_intervened, self.last_slowed, self.last_recovered = True, False, True
                self._look = 0.0
                return back[0], back[1], True
            self._recovery = 0  # nothing behind is admissible: the policy's turn again
        self.last_sweep = self.sweep(v, omega, pose)
        rejected = not self.admissible(v, omega, pose)
        if not rejected or v >= 0.0:
            self._look = 0.0
        cv, cw = self._fallback(v, omega, pose, goal_xy) if rejected else (v, omega)
        slowed = self._slow_down(cv, cw, pose)
        capped = slowed != (cv, cw)
        if capped and not self.admissible(*slowed, pose):
            # The slower arc is a prefix of the admitted one, but its sweep's samples fall between
            # the admitted sweep's: where they find what those stepped over, the slowed command is
            # judged like any other (the fallback's candidates are all within the cap).
            rejected = True
            slowed = self._fallback(*slowed, pose, goal_xy)
        # A speed cap is not a rejection: interventions (and their reward term) count replaced commands.
        self.last_slowed, self.last_intervened = capped, rejected
        return slowed[0], slowed[1], rejected

    def clearance(self, pose) -> float:
        """Metres from the bare footprint at ``pose`` to the nearest obstacle point gathered by the
        last :meth:`observe` (inf if none)."""
        if len(self._points) == 0:
            return math.inf
        lx, ly = self._local(self._points, np.asarray(pose, float)[None])
        return float(self._gap(lx, ly).min())

    def _slow_down(self, v: float, omega: float, pose) -> tuple[float, float]:
        """(v, ω) scaled down together to ``slow_speed`` of the top speed when an obstacle lies within
        ``slow_zone`` of the footprint, now or along the next ``slow_lookahead`` seconds of the
        sweep. Scaling both keeps the arc: the slower motion covers the first part of the admitted
        one (:meth:`filter` still checks it: the sweep is sampled)."""
        c = self.config
        cap = c.slow_speed * self.robot.max_linear
        if (
            c.mode == "none"
            or c.slow_zone <= 0
            or abs(v) <= cap
            or self._swept_clearance(v, omega, pose) >= c.slow_zone
        ):
            return v, omega
        f = cap / abs(v)
        return v * f, omega * f

    def _swept_clearance(self, v: float, omega: float, pose) -> float:
        """Metres from the bare footprint to the nearest obstacle point, the least over the pose now
        and the sweep of (v, ω) up to ``slow_lookahead`` seconds past the latency (inf if none)."""
        c = self.config
        if len(self._points) == 0:
            return math.inf
        poses = np.asarray(pose, float)[None]
        if c.slow_lookahead > 0:
            # The sweep's first pose is the pose now (τ = 0, no slide yet). A microsecond of slack:
            # linspace puts 0.3 s at 0.30000000000000004.
            poses = self.sweep(v, omega, pose)[self._tau <= c.latency + c.slow_lookahead + 1e-6]
        lx, ly = self._local(self._points, poses)
        return float(self._gap(lx, ly).min())

    def _fallback(self, v: float, omega: float, pose, goal_xy) -> tuple[float, float]:
        """The admissible candidate nearest the rejected (v, ω), else a back-up, else stop.

        Candidates: the command slowed (``FALLBACK_SPEEDS`` of v) on a lattice of turn rates around
        ω, and turning in place. Nearest is in units of the robot's limits, the policy's intent
        kept as far as safety allows (a shield's minimal interference, Alshiekh et al. 2018) —
        steering back at the waypoint instead fights a policy lining up for a doorway, and the
        robot turns to and fro on the spot; the waypoint only breaks ties. Standing still is the
        last resort: a policy that keeps pushing into an obstacle would stand there for good.
        Backing up comes before it, and only when nothing ahead or in place is admissible (nav2's
        back-up recovery) — onto floor the robot knows is free (admissible()). (Turning in place
        slower than a quarter of the top rate counts as standing still: a policy's small heading
        corrections would otherwise pin the robot turning on the spot.)"""
        rc = self.robot
        vmax, wmax = rc.max_linear, rc.max_angular
        if v < 0.0:
            look = self._look_behind(omega, pose, goal_xy)
            if look is not None:
                return look
        forward = max(v, 0.0)
        rates = {float(np.clip(omega + d * wmax, -wmax, wmax)) for d in FALLBACK_TURNS}
        rates |= {s * f * wmax for s in (-1.0, 1.0) for f in (0.25, 0.5, 1.0)}
        # dict.fromkeys: a rejected reverse collapses every speed share to 0, and each candidate
        # needs checking once (the order, and so the choice, is unchanged).
        moving = list(dict.fromkeys((forward * f, w) for f in FALLBACK_SPEEDS for w in sorted(rates)))
        moving = [(cv, cw) for cv, cw in moving if (cv > 1e-6 or abs(cw) >= 0.25 * wmax) and (cv, cw) != (v, omega)]
        back = -0.25 * vmax
        reverse = [(back, 0.0), (back, 0.5 * wmax), (back, -0.5 * wmax)]
        for group in (moving, reverse):
            costs = []
            for cv, cw in group:
                end = self._arcs([cv], [cw], pose, [self.config.horizon])[0, -1]
                to_goal = math.hypot(goal_xy[0] - end[0], goal_xy[1] - end[1])
                change = ((cv - v) / vmax) ** 2 + ((cw - omega) / wmax) ** 2
                costs.append((change, to_goal, cv, cw))
            ranked = [(cv, cw) for *_, cv, cw in sorted(costs)]
            if group is moving:
                # In chunks: the nearest few usually hold the answer, and checking all ~30 at once
                # costs more than stopping early.
                for i in range(0, len(ranked), FALLBACK_CHUNK):
                    chunk = ranked[i : i + FALLBACK_CHUNK]
                    ok = self._admissible_ahead(*np.array(chunk).T, pose)
                    if ok.any():
                        return chunk[int(np.argmax(ok))]
                continue
            for cv, cw in ranked:
                if self.admissible(cv, cw, pose):
                    return cv, cw
        return 0.0, 0.0

    def _look_behind(self, omega: float, pose, goal_xy) -> tuple[float, float] | None:
        """A refused reverse: turn in place (``LOOK_RATE`` of the top rate) to bring the floor
        behind into the camera's view, in one direction until a command is admitted again — toward
        the waypoint, or the policy's ω if the waypoint is ahead — or None if neither turn is
        admissible.

        The nearest candidate to a refused reverse is a turn in place at the policy's own small ω,
        whose sign a policy facing an unseen floor flips every step: the robot turns to and fro on
        the spot, never sees what is behind it, and the episode freezes (most frozen episodes on
        unseen buildings, docs/results/safety.md). A latched turn is nav2's spin recovery: once the
        floor is seen the reverse is admitted, or the policy drives forward at what it now faces."""
        if self._look == 0.0:
            bearing = math.atan2(goal_xy[1] - pose[1], goal_xy[0] - pose[0]) - pose[2]
            bearing = math.atan2(math.sin(bearing), math.cos(bearing))
            ahead = abs(bearing) < math.pi / 4
            self._look = math.copysign(1.0, (omega or 1.0) if ahead else bearing)
        for d in (self._look, -self._look):
            w = d * LOOK_RATE * self.robot.max_angular
            if self.admissible(0.0, w, pose):
                self._look = d
                return 0.0, w
        return None
