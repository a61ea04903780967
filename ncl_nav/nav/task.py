"""The point-goal task of ``NCLIndoorNav-v0``: where an episode starts and ends, and how far along it is.

A :class:`Floor` is what navigation knows about one building — the robot-reachable cells and
the free space of the building's *map* — computed once per building. :meth:`Floor.sample`
draws a :class:`NavTask`: a start and a goal on the reachable floor whose A* distance lies in
the configured bounds. The task then tracks the robot: geodesic distance to the goal
(bilinear over the distance field, so progress does not jump per cell), the waypoint on the
map's shortest path, path length, success and SPL. The geometry itself is in
:mod:`envs.planning`; the scripted agent and the reports read the task's public attributes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from envs.config import ConfigError
from envs.planning import OccupancyGrid, astar, descend, distance_field, field_at, map_free_space

#: Object kinds a building's map does not know (they move between mapping and driving; people
#: walk, the rest are moved by hand — cf. ``ObjectSpec.mass``, what the robot can push).
MOVABLE = frozenset({"chair", "stool", "low_obstacle", "person"})
#: Clearance kept around the robot's covering disc on the reachable floor (metres).
FLOOR_CLEARANCE = 0.1
#: Start/goal draws before a building counts as too small for the distance bounds.
SAMPLE_TRIES = 50


@dataclass(frozen=True)
class Floor:
    """One building's floor as navigation sees it (the arrays are row = y, column = x).

    ``free``: cells the robot reaches with :data:`FLOOR_CLEARANCE` to spare, everything in
    place; ``map_free``: cells free on the building's map — walls and heavy furniture, not
    the :data:`MOVABLE` objects — and every reachable cell, shaped like ``grid``.
    """

    grid: OccupancyGrid
    free: np.ndarray
    map_free: np.ndarray
    name: str = ""  # the building's name in error messages

    @classmethod
    def of(cls, world) -> Floor:
        """The floor of an ``envs.world.World``'s building."""
        return cls.of_building(world.building, world.robot.config.radius)

    @classmethod
    def of_building(cls, building, robot_radius: float) -> Floor:
        """The floor of a drawn :class:`~envs.building.Building` (no simulator needed)."""
        b, grid = building, building.grid
        radius = robot_radius + FLOOR_CLEARANCE
        free = grid.free_space(radius)
        mapped = [o.footprint_corners() for o in b.objects if o.kind not in MOVABLE]
        known = map_free_space(b.plan.width, b.plan.depth, b.plan.walls, mapped, grid.resolution, radius)
        return cls(grid, free, known | free, f"{b.domain.name}/{b.seed}")

    def path(self, start, goal, on_map: bool = False) -> list[tuple[float, float]] | None:
        """A* path (world points, start to goal) over the reachable floor, or over the map's free
        space (``on_map``: the global planner's path, which does not know what moves); None if none."""
        grid = self.grid
        cells = astar(self.map_free if on_map else self.free, grid.world_to_cell(*start), grid.world_to_cell(*goal))
        return None if cells is None else [grid.cell_to_world(r, c) for r, c in cells]

    def task(self, start, goal, success_radius: float, lookahead: float) -> NavTask:
        """The task from a given start to a given goal (a fixed episode suite's), which must be
        connected on the reachable floor."""
        path = self.path(start, goal)
        if path is None:
            raise ConfigError(f"no path from {tuple(start)} to {tuple(goal)} on the reachable floor of {self.name}")
        length = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path[:-1], path[1:]))
        return NavTask(self, tuple(start), tuple(goal), max(length, self.grid.resolution), success_radius, lookahead)

    def sample(
        self,
        rng: np.random.Generator,
        min_distance: float,
        max_distance: float,
        success_radius: float,
        lookahead: float,
    ) -> NavTask:
        """A task whose start and goal are free cells with A* distance in [min_distance,
        max_distance] metres (the straight line is checked first: it bounds the A* length)."""
        grid = self.grid
        for _ in range(SAMPLE_TRIES):
            start = grid.sample_free(self.free, rng)
            goal = grid.sample_free(self.free, rng)
            if not min_distance <= math.hypot(goal[0] - start[0], goal[1] - start[1]) <= max_distance:
                continue
            cells = astar(self.free, grid.world_to_cell(*start), grid.world_to_cell(*goal))
            if cells is None:
                continue
            length = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(cells[:-1], cells[1:])) * grid.resolution
            if min_distance <= length <= max_distance:
                return NavTask(self, start, goal, length, success_radius, lookahead)
        raise ConfigError(
            f"no start/goal pair {min_distance}-{max_distance} m apart in {self.name}; lower min_goal_distance"
        )


class NavTask:
    """One episode: reach ``goal`` from ``start`` on ``floor``.

    Fixed: ``start``, ``goal`` (world x, y), ``shortest`` (the A* path length, metres, SPL's
    reference), ``field`` (geodesic distance to the goal per cell through ``floor.free``).
    ``map_field``: the same through ``floor.map_free``, the waypoint's, until :meth:`replan`
    routes it around what the robot found in the way. Tracked by :meth:`begin` and
    :meth:`update`: ``position``, ``distance`` (geodesic metres to go), ``waypoint``,
    ``path_length``, ``trail`` (positions seen) and ``success``.
    """

    def __init__(
        self,
        floor: Floor,
        start: tuple[float, float],
        goal: tuple[float, float],
        shortest: float,
        success_radius: float,
        lookahead: float,
    ):
        self.floor, self.start, self.goal, self.shortest = floor, start, goal, shortest
        self.success_radius, self.lookahead = success_radius, lookahead
        grid = floor.grid
        cell = grid.world_to_cell(*goal)
        self.field = distance_field(floor.free, cell, grid.resolution)
        self.map_field = distance_field(floor.map_free, cell, grid.resolution)
        self.position = start
        self.distance = self.geodesic(*start)
        self.waypoint = goal
        self.path_length = 0.0
        self.trail: list[tuple[float, float]] = []
        self.success = False

    @property
    def free(self) -> np.ndarray:
        """The robot-reachable cells (``floor.free``)."""
        return self.floor.free

    @property
    def grid(self) -> OccupancyGrid:
        """The building's planning grid (``floor.grid``)."""
        return self.floor.grid

    def geodesic(self, x: float, y: float) -> float:
        """Geodesic distance (metres) from (x, y) to the goal, bilinear between cell centres."""
        return field_at(self.field, self.floor.grid, x, y)

    def waypoint_at(self, x: float, y: float) -> tuple[float, float]:
        """The point ``lookahead`` metres down the map's geodesic field from (x, y), or the goal
        if that is closer. It plays a navigation stack's global planner: the map's shortest
        path, which knows walls and heavy furniture but not what moves."""
        grid = self.floor.grid
        r, c = descend(self.map_field, grid.world_to_cell(x, y), int(round(self.lookahead / grid.resolution)))
        if (
            self.map_field[r, c] <= 0.5 * grid.resolution
            or math.hypot(self.goal[0] - x, self.goal[1] - y) < self.lookahead
        ):
            return self.goal
        return grid.cell_to_world(r, c)

    def replan(self, blocked: np.ndarray, x: float, y: float, reach: float) -> bool:
        """Route the waypoint around ``blocked`` cells (the grid's shape; e.g.
        :func:`ncl_nav.nav.replan.blocked_cells` of the costmap's obstacles) as well as the map's
        walls, for a robot at (x, y) standing at most ``reach`` metres from unblocked floor (the
        blocked cells' inflation); returns whether the route changed. Kept when the goal would be
        blocked or cut off from the robot (the blocked cells may be a segmenter's false obstacles
        across a doorway: better the map's route than none). Progress and success are unchanged:
        they are measured on the true floor."""
        grid = self.floor.grid
        free = self.floor.map_free & ~blocked
        goal = grid.world_to_cell(*self.goal)
        if not free[goal]:
            return False
        _, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=8)
        # The robot may stand inside the inflation: the goal's region must come within reach of it.
        r, c = grid.world_to_cell(x, y)
        k = int(math.ceil(reach / grid.resolution)) + 1
        window = labels[max(r - k, 0) : r + k + 1, max(c - k, 0) : c + k + 1]
        if not (window == labels[goal]).any():
            return False
        self.map_field = distance_field(free, goal, grid.resolution)
        self.waypoint = self.waypoint_at(x, y)
        return True

    def begin(self, x: float, y: float) -> None:
        """Start tracking with the robot at (x, y) (where it settled at the start)."""
        self.position, self.path_length, self.trail, self.success = (x, y), 0.0, [], False
        self.distance = self.geodesic(x, y)
        self._moved_to(x, y)

    def update(self, x: float, y: float) -> float:
        """The robot moved to (x, y): returns the progress (geodesic metres gained)."""
        self.path_length += math.hypot(x - self.position[0], y - self.position[1])
        self.position = (x, y)
        distance = self.geodesic(x, y)
        progress, self.distance = self.distance - distance, distance
        self.success = math.hypot(self.goal[0] - x, self.goal[1] - y) <= self.success_radius
        self._moved_to(x, y)
        return progress

    def _moved_to(self, x: float, y: float) -> None:
        self.trail.append((x, y))
        self.waypoint = self.waypoint_at(x, y)

    @property
    def spl(self) -> float:
        """Success weighted by path length: shortest / max(travelled, shortest) on success, else 0."""
        return float(self.success) * self.shortest / max(self.path_length, self.shortest)
