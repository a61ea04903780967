"""Occupancy grid of a building floor, an A* planner and geodesic distance fields on it.

Used to drive collision-free recording trajectories (like the paper's tele-operated runs),
for the navigation task's geodesic start/goal distances, progress and waypoint, and by the
scripted reference agent. The grid marks walls and the full footprint of every furniture
object as occupied; it is inflated by the robot's radius so that planning a point path is
planning the robot. Everything here is pure numpy/OpenCV.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import cv2
import numpy as np

_SQRT2 = math.sqrt(2.0)
_NEIGHBOURS = (
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, _SQRT2),
    (1, -1, _SQRT2),
    (-1, 1, _SQRT2),
    (-1, -1, _SQRT2),
)


@dataclass
class OccupancyGrid:
    """A boolean grid (row = y, column = x) over the building; True means occupied."""

    occupied: np.ndarray
    resolution: float = 0.1
    origin: tuple[float, float] = (0.0, 0.0)
    clearance_map: np.ndarray | None = None  # precise clearance, set by :meth:`coarsen`

    @classmethod
    def empty(cls, width: float, depth: float, resolution: float = 0.1, margin: float = 0.5) -> OccupancyGrid:
        """An all-free grid covering [-margin, width+margin] × [-margin, depth+margin]."""
        nx = int(math.ceil((width + 2 * margin) / resolution))
        ny = int(math.ceil((depth + 2 * margin) / resolution))
        return cls(np.zeros((ny, nx), dtype=bool), resolution, (-margin, -margin))

    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the cell holding world point (x, y), clipped into the grid."""
        c = int((x - self.origin[0]) / self.resolution)
        r = int((y - self.origin[1]) / self.resolution)
        return (min(max(r, 0), self.occupied.shape[0] - 1), min(max(c, 0), self.occupied.shape[1] - 1))

    def cell_to_world(self, r: int, c: int) -> tuple[float, float]:
        """World coordinates of the centre of cell (r, c)."""
        return (self.origin[0] + (c + 0.5) * self.resolution, self.origin[1] + (r + 0.5) * self.resolution)

    def fill_rect(self, x0: float, y0: float, x1: float, y1: float) -> None:
        """Mark an axis-aligned rectangle occupied (cells it touches)."""
        r0, c0 = self.world_to_cell(x0, y0)
        r1, c1 = self.world_to_cell(x1, y1)
        self.occupied[r0 : r1 + 1, c0 : c1 + 1] = True

    def fill_polygon(self, corners: np.ndarray) -> None:
        """Mark a convex polygon (N×2 world corners) occupied."""
        pts = (corners - np.asarray(self.origin)) / self.resolution
        cv2.fillConvexPoly(self.occupied.view(np.uint8), np.round(pts - 0.5).astype(np.int32), 1)

    def clearance(self) -> np.ndarray:
        """Distance in metres from each cell to the nearest occupied cell.

        For a grid made by :meth:`coarsen`, the smallest distance from any point of the cell,
        measured on the fine grid — a lower bound wherever in the cell the robot stands.
        """
        if self.clearance_map is not None:
            return self.clearance_map
        free = (~self.occupied).astype(np.uint8)
        return cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * self.resolution

    def coarsen(self, factor: int) -> OccupancyGrid:
        """A grid ``factor`` times coarser for fast planning that keeps this grid's precision.

        A coarse cell is occupied if any fine cell in it is, and its clearance is the minimum
        fine clearance over its block. Rasterising obstacles on a coarse grid instead errs by
        up to a cell, enough for a robot planned with a 10 cm margin to graze a wall.
        """
        h, w = self.occupied.shape
        ny, nx = -(-h // factor) * factor, -(-w // factor) * factor
        clear = np.zeros((ny, nx), dtype=np.float32)  # padding beyond the building counts as occupied
        clear[:h, :w] = self.clearance()
        # Block minimum as an erosion (a min filter) anchored at each block's corner, then
        # subsampled: an order of magnitude faster than numpy reductions over small axes.
        kernel = np.ones((factor, factor), np.uint8)
        clear = cv2.erode(clear, kernel, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT, borderValue=0)
        clear = np.ascontiguousarray(clear[::factor, ::factor])
        # A coarse cell holds an occupied fine cell exactly where its minimum clearance is 0.
        return OccupancyGrid(clear <= 0.0, self.resolution * factor, self.origin, clear)

    def free_space(self, radius: float) -> np.ndarray:
        """Cells where a disc of ``radius`` fits, restricted to the largest connected region."""
        ok = (self.clearance() > radius).astype(np.uint8)
        # 4-connectivity: A* never cuts corners, so a diagonal-only link is no passage.
        n, comp, stats, _ = cv2.connectedComponentsWithStats(ok, connectivity=4)
        if n <= 1:
            return np.zeros_like(ok, dtype=bool)
        largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        return comp == largest

    def sample_free(self, free: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
        """A uniformly random world point in the ``free`` cell set."""
        rows, cols = np.nonzero(free)
        if rows.size == 0:
            raise RuntimeError("no free cell to sample: the building has no navigable floor")
        i = int(rng.integers(rows.size))
        return self.cell_to_world(int(rows[i]), int(cols[i]))


def nearest_free(free: np.ndarray, cell: tuple[int, int]) -> tuple[int, int]:
    """``cell`` if it is free, else the nearest free cell (a robot nudged off the free set)."""
    if free[cell]:
        return cell
    rows, cols = np.nonzero(free)
    k = int(np.argmin((rows - cell[0]) ** 2 + (cols - cell[1]) ** 2))
    return int(rows[k]), int(cols[k])


def clearance_cost(grid: OccupancyGrid, comfortable: float = 1.2, weight: float = 2.0) -> np.ndarray:
    """Per-cell A* penalty that rises as clearance drops below ``comfortable`` metres, so
    planned paths keep to the middle of free space."""
    return weight * np.clip(comfortable - grid.clearance(), 0.0, None)


def floor_grid(
    width: float, depth: float, walls, footprints=(), resolution: float = 0.1, oversample: int = 4
) -> tuple[OccupancyGrid, OccupancyGrid]:
    """(fine, planning) grids of a building: walls (rectangles with x0, y0, x1, y1) and
    object footprints (N×2 corner arrays) rasterised ``oversample`` times finer than the
    planning grid, which keeps the fine grid's clearance (see :meth:`OccupancyGrid.coarsen`).

    Furniture placement and the world both use this, so "reachable" means the same to both.
    """
    fine = OccupancyGrid.empty(width, depth, resolution / oversample)
    for w in walls:
        fine.fill_rect(w.x0, w.y0, w.x1, w.y1)
    for corners in footprints:
        fine.fill_polygon(corners)
    return fine, fine.coarsen(oversample)


def astar(
    free: np.ndarray, start: tuple[int, int], goal: tuple[int, int], cost: np.ndarray | None = None
) -> list[tuple[int, int]] | None:
    """8-connected A* over ``free`` cells from ``start`` to ``goal`` (row, col).

    ``cost`` adds a per-cell penalty (e.g. for low clearance) on top of path length.
    Returns the cell path including both ends, or None if the goal is unreachable.
    """
    h, w = free.shape
    if not (free[start] and free[goal]):
        return None
    extra = np.zeros(free.shape, dtype=np.float64) if cost is None else cost
    g = np.full(h * w, np.inf)
    parent = np.full(h * w, -1, dtype=np.int64)
    s, t = start[0] * w + start[1], goal[0] * w + goal[1]
    g[s] = 0.0
    gr, gc = goal
    heap = [(0.0, s)]
    closed = np.zeros(h * w, dtype=bool)
    while heap:
        _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        if u == t:
            break
        closed[u] = True
        ur, uc = divmod(u, w)
        gu = g[u]
        for dr, dc, step in _NEIGHBOURS:
            vr, vc = ur + dr, uc + dc
            if not (0 <= vr < h and 0 <= vc < w) or not free[vr, vc]:
                continue
            if dr and dc and not (free[ur, vc] and free[vr, uc]):  # no corner cutting
                continue
            v = vr * w + vc
            nv = gu + step * (1.0 + extra[vr, vc])
            if nv < g[v]:
                g[v] = nv
                parent[v] = u
                ar, ac = abs(vr - gr), abs(vc - gc)
                heapq.heappush(heap, (nv + max(ar, ac) + (_SQRT2 - 1) * min(ar, ac), v))
    if not np.isfinite(g[t]):
        return None
    path, u = [], t
    while u != -1:
        path.append(divmod(int(u), w))
        u = parent[u]
    return path[::-1]


def distance_field(free: np.ndarray, goal: tuple[int, int], resolution: float) -> np.ndarray:
    """Geodesic distance (metres) from every cell to ``goal`` through ``free`` cells.

    8-connected Dijkstra without corner cutting (the same moves as :func:`astar`). Cells
    outside ``free`` take the value of the nearest free cell plus the straight-line gap, so
    a robot nudged off the free set still reads a sensible distance.
    """
    h, w = free.shape
    dist = np.full(h * w, np.inf)
    if not free[goal]:
        raise ValueError(f"goal cell {goal} is not free")
    g = goal[0] * w + goal[1]
    dist[g] = 0.0
    heap = [(0.0, g)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        ur, uc = divmod(u, w)
        for dr, dc, step in _NEIGHBOURS:
            vr, vc = ur + dr, uc + dc
            if not (0 <= vr < h and 0 <= vc < w) or not free[vr, vc]:
                continue
            if dr and dc and not (free[ur, vc] and free[vr, uc]):
                continue
            v = vr * w + vc
            nd = d + step
            if nd < dist[v]:
                dist[v] = nd
                heapq.heappush(heap, (nd, v))
    field = dist.reshape(h, w)
    reached = np.isfinite(field)
    # Nearest reached cell for every other cell (labels index the zero pixels of the input).
    gap, labels = cv2.distanceTransformWithLabels(
        (~reached).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    rows, cols = np.nonzero(reached)
    order = np.zeros(labels.max() + 1, dtype=np.int64)
    zero_pixels = np.nonzero((~reached).astype(np.uint8) == 0)
    order[labels[zero_pixels]] = np.arange(zero_pixels[0].size)
    nearest = field[zero_pixels][order[labels]]
    return np.where(reached, field, nearest + gap) * resolution


def map_free_space(width: float, depth: float, walls, footprints, resolution: float, radius: float) -> np.ndarray:
    """Cells where a disc of ``radius`` fits on the floor of a building *map*: walls and the given
    object footprints only (see :func:`floor_grid`), shaped like the building's planning grid.

    A navigation stack's global planner knows such a map, not the objects that move."""
    _, known = floor_grid(width, depth, walls, footprints, resolution=resolution)
    return known.free_space(radius)


def field_at(field: np.ndarray, grid: OccupancyGrid, x: float, y: float) -> float:
    """Value of a per-cell ``field`` (e.g. :func:`distance_field`) at world point (x, y),
    bilinear between cell centres: a per-cell value would jump in whole cells."""
    fx = (x - grid.origin[0]) / grid.resolution - 0.5
    fy = (y - grid.origin[1]) / grid.resolution - 0.5
    c0 = int(np.clip(math.floor(fx), 0, field.shape[1] - 2))
    r0 = int(np.clip(math.floor(fy), 0, field.shape[0] - 2))
    tx, ty = float(np.clip(fx - c0, 0, 1)), float(np.clip(fy - r0, 0, 1))
    f = field[r0 : r0 + 2, c0 : c0 + 2]
    return float((1 - ty) * ((1 - tx) * f[0, 0] + tx * f[0, 1]) + ty * ((1 - tx) * f[1, 0] + tx * f[1, 1]))


def descend(field: np.ndarray, cell: tuple[int, int], steps: int) -> tuple[int, int]:
    """The cell reached from ``cell`` after up to ``steps`` steepest-descent moves over the
    8-neighbours of ``field`` (e.g. down a :func:`distance_field` towards its goal); it stops
    early at a local minimum."""
    r, c = cell
    h, w = field.shape
    for _ in range(steps):
        best, nxt = field[r, c], None
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if (dr or dc) and 0 <= rr < h and 0 <= cc < w and field[rr, cc] < best:
                    best, nxt = field[rr, cc], (rr, cc)
        if nxt is None:
            break
        r, c = nxt
    return r, c
