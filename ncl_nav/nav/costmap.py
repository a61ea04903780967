"""A rolling local costmap in the world frame, as nav2's obstacle layer keeps one.

Two layers share one grid, because the camera and the lidar see different things:

- the **camera layer** holds the perception mask projected onto the floor: a floor point the mask
  calls free clears its cell, an obstacle's floor contact marks it (the shield decides which
  points those are). Only the camera clears it — a lidar ray
  passing over a box lower than the scan plane says nothing about the box;
- the **lidar layer** holds the scan: each beam clears the cells it crosses and marks the cell it
  ends in. Where the camera looks, the mask rules: a floor point the mask calls free clears the
  lidar layer too (so a segmenter that misses a chair leg lets the robot hit it, and every
  collision left with a sound shield is the perception's).

What is out of view keeps its state until it is seen again or the window rolls past it, so an
obstacle that has slipped under the camera's lower field of view is still there when the bumper
reaches it. Cells never seen are *unknown* and count as free (nav2's default,
``track_unknown_space: false``): the robot may turn into space it has never looked at.

The window is square, centred on the robot and re-centred in whole cells when the robot has moved a
quarter of it, so cells keep their world position.
"""

from __future__ import annotations

import math

import numpy as np

UNKNOWN, FREE, LETHAL = -1, 0, 1


class RollingCostmap:
    """Camera and lidar occupancy layers on a robot-centred window (``size`` metres square,
    ``resolution`` metres per cell) in the world frame."""

    def __init__(self, size: float = 8.0, resolution: float = 0.05):
        self.resolution = float(resolution)
        self.cells = int(math.ceil(size / resolution))
        self.camera = np.full((self.cells, self.cells), UNKNOWN, np.int8)  # [row = y, col = x]
        self.lidar = np.full((self.cells, self.cells), UNKNOWN, np.int8)
        self.origin = np.zeros(2, np.int64)  # world cell index of grid cell (0, 0), (ix, iy)

    # -- window ----------------------------------------------------------------------------
    def reset(self, xy=(0.0, 0.0)) -> None:
        """Forget everything and centre the window on ``xy``."""
        self.camera.fill(UNKNOWN)
        self.lidar.fill(UNKNOWN)
        self.origin = self._world_cell(np.asarray(xy, float)[None])[0] - self.cells // 2

    def follow(self, xy) -> None:
        """Re-centre the window on ``xy`` (in whole cells) once the robot is a quarter off centre."""
        centre = self._world_cell(np.asarray(xy, float)[None])[0] - self.cells // 2
        shift = centre - self.origin
        if np.abs(shift).max() < self.cells // 4:
            return
        if np.abs(shift).max() >= self.cells:  # jumped past the whole window: nothing carries over
            self.camera.fill(UNKNOWN)
            self.lidar.fill(UNKNOWN)
            self.origin = centre
            return
        for layer in (self.camera, self.lidar):
            moved = np.full_like(layer, UNKNOWN)
            sx, sy = int(shift[0]), int(shift[1])
            n = self.cells
            src = layer[max(sy, 0) : n + min(sy, 0), max(sx, 0) : n + min(sx, 0)]
            moved[max(-sy, 0) : max(-sy, 0) + src.shape[0], max(-sx, 0) : max(-sx, 0) + src.shape[1]] = src
            layer[...] = moved
        self.origin = centre

    def _world_cell(self, xy: np.ndarray) -> np.ndarray:
        return np.floor(xy / self.resolution).astype(np.int64)

    def _index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, inside) of world points."""
        c = self._world_cell(xy) - self.origin
        inside = (c[:, 0] >= 0) & (c[:, 0] < self.cells) & (c[:, 1] >= 0) & (c[:, 1] < self.cells)
        return c[inside, 1], c[inside, 0], inside

    # -- updates ---------------------------------------------------------------------------
    def update_camera(self, floor_xy: np.ndarray, free: np.ndarray) -> None:
        """Floor points (world frame, N×2) the camera saw, and whether the mask called each free.

        Free points clear both layers first; non-free points then mark the camera layer, so a cell
        holding both (a leg's edge) is an obstacle."""
        r, c, _ = self._index(floor_xy[free])
        self.camera[r, c] = FREE
        self.lidar[r, c] = FREE
        r, c, _ = self._index(floor_xy[~free])
        self.camera[r, c] = LETHAL

    def update_lidar(self, origin_xy, end_xy: np.ndarray, hit: np.ndarray) -> None:
        """Beams from ``origin_xy`` to ``end_xy`` (world, N×2): every beam clears the cells it
        crosses (the lidar layer only); a beam with ``hit`` marks its end cell."""
        if len(end_xy) == 0:
            return
        origin = np.asarray(origin_xy, float)
        length = np.hypot(*(end_xy - origin).T)
        # Samples at half a cell along each beam, stopping a cell short of its end: beam i takes the
        # first n[i] steps of one shared grid, gathered flat (a beams × longest-beam block would
        # compute and then drop most of its 72k points: short beams indoors).
        half = self.resolution / 2
        steps = np.arange(0.0, max(float(length.max()), 0.0), half)
        n = np.searchsorted(steps, length - self.resolution, side="left")
        if n.sum():
            beam = np.repeat(np.arange(len(length)), n)
            at = steps[np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)]
            frac = at / np.maximum(length[beam], 1e-9)
            pts = origin + frac[:, None] * (end_xy - origin)[beam]
            r, c, _ = self._index(pts)
            self.lidar[r, c] = FREE
        r, c, _ = self._index(end_xy[hit])
        self.lidar[r, c] = LETHAL

    def clear_box(self, pose, half_length: float, half_width: float) -> None:
        """Clear both layers inside a rectangle (centre and heading ``pose``, half extents)."""
        x, y, yaw = pose
        reach = math.hypot(half_length, half_width)
        lo = self._world_cell(np.array([[x - reach, y - reach]]))[0] - self.origin
        hi = self._world_cell(np.array([[x + reach, y + reach]]))[0] - self.origin
        lo, hi = np.clip(lo, 0, self.cells - 1), np.clip(hi, 0, self.cells - 1)
        cols, rows = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        cx = (cols + self.origin[0] + 0.5) * self.resolution - x
        cy = (rows + self.origin[1] + 0.5) * self.resolution - y
        c, s = math.cos(yaw), math.sin(yaw)
        inside = (np.abs(c * cx + s * cy) <= half_length) & (np.abs(-s * cx + c * cy) <= half_width)
        self.camera[rows[inside], cols[inside]] = FREE
        self.lidar[rows[inside], cols[inside]] = FREE

    # -- queries ---------------------------------------------------------------------------
    def lethal(self) -> np.ndarray:
        """Bool grid: an obstacle in either layer."""
        return (self.camera == LETHAL) | (self.lidar == LETHAL)

    def obstacle_points(self, near_xy=None, radius: float | None = None) -> np.ndarray:
        """World coordinates (N×2) of the lethal cells' centres, optionally within ``radius`` of
        ``near_xy``."""
        rows, cols = np.nonzero(self.lethal())
        pts = (np.stack([cols, rows], axis=1) + self.origin + 0.5) * self.resolution
        if near_xy is not None and radius is not None:
            pts = pts[np.hypot(*(pts - np.asarray(near_xy, float)).T) <= radius]
        return pts

    def floor_known_free(self, xy: np.ndarray) -> np.ndarray:
        """Bool per world point (N×2): the camera layer holds its cell as free floor — seen free by
        the camera or driven over by the footprint. The lidar's free says nothing about a box below
        its scan plane, so it does not count; outside the window nothing is known."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        r, c, inside = self._index(xy)
        known = np.zeros(len(xy), bool)
        known[inside] = self.camera[r, c] == FREE
        return known

    def value_at(self, xy) -> tuple[int, int]:
        """(camera, lidar) state of the cell holding world point ``xy`` (UNKNOWN outside)."""
        r, c, inside = self._index(np.asarray(xy, float)[None])
        if not inside[0]:
            return UNKNOWN, UNKNOWN
        return int(self.camera[r[0], c[0]]), int(self.lidar[r[0], c[0]])
