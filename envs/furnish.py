"""Furniture placement: groups of objects drawn from a domain's mix and put into rooms.

Pure geometry on top of :mod:`envs.objects` — no simulator. Groups (a desk with its chair,
a dining table with chairs around it) are composed here. Objects keep a walking gap from
each other, stay clear of doorways, and are only placed where they cut no reachable floor
off from the rest, so buildings remain navigable; cabinets and shelves stand against walls.
Leg colours sometimes copy the floor's (``leg_match_floor``): the paper's hard case of chair
legs that vanish against the floor.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from envs import objects as obj
from envs.domains import FURNITURE_KINDS, Domain
from envs.layout import FloorPlan, Rect, Room
from envs.planning import OccupancyGrid, floor_grid

GROUP_GAP = 0.9  # free space kept around each group (the robot is 0.6 m wide)
DOOR_KEEPOUT = 1.2
PASSAGE_RADIUS = 0.555  # floor stays connected for the recording robot: radius 0.455 m + 0.1 m
OVERSAMPLE = 4  # fine rasterisation for the planning grid (0.1 m / 4)
_POCKET_CELLS = 8  # 0.08 m² of floor may be cut off (corners behind a cabinet)
_TRIES = 25


class _Palette:
    """Colour draws for one building, so every chair in it does not look the same."""

    def __init__(self, domain: Domain, floor_rgb, rng: np.random.Generator):
        f = domain.furniture
        self.rng, self.f, self.floor_rgb = rng, f, floor_rgb

    def leg(self):
        if self.rng.random() < self.f.leg_match_floor:
            return obj.jitter_rgb(self.floor_rgb, 0.03, self.rng)
        return obj.jitter_rgb(self.f.leg_colors[int(self.rng.integers(len(self.f.leg_colors)))], 0.03, self.rng)

    def body(self):
        return obj.jitter_rgb(self.f.body_colors[int(self.rng.integers(len(self.f.body_colors)))], 0.04, self.rng)

    def any(self):
        if self.rng.random() < 0.3:  # boxes and the like sometimes blend into the floor
            return obj.jitter_rgb(self.floor_rgb, 0.06, self.rng)
        return tuple(float(c) for c in self.rng.uniform(0.1, 0.9, 3))


def _place(o: obj.ObjectSpec, x: float, y: float, yaw: float) -> obj.ObjectSpec:
    """Compose a local pose (x, y, yaw) with the object's pose."""
    c, s = math.cos(yaw), math.sin(yaw)
    o.x, o.y = x + c * o.x - s * o.y, y + s * o.x + c * o.y
    o.yaw = yaw + o.yaw
    return o


def _group(kind: str, rng: np.random.Generator, pal: _Palette) -> list[obj.ObjectSpec]:
    """A group in its own frame (centred at the origin)."""
    f = pal.f
    if kind == "chair":
        return [obj.chair(rng, pal.leg(), pal.body(), f.leg_radius)]
    if kind == "stool":
        return [obj.stool(rng, pal.leg(), pal.body(), f.leg_radius)]
    if kind == "table":
        return [obj.table(rng, pal.leg(), pal.body())]
    if kind == "low_obstacle":
        return [obj.low_obstacle(rng, pal.any())]
    if kind == "cabinet":
        return [obj.cabinet(rng, pal.body())]
    if kind == "shelf":
        return [obj.shelf(rng, pal.body())]
    if kind == "person":
        return [obj.person(rng, pal.any())]
    if kind == "desk_set":
        hx, hy = float(rng.uniform(0.55, 0.8)), float(rng.uniform(0.3, 0.4))
        leg, top = pal.leg(), pal.body()
        out = [obj.table(rng, leg, top, (hx, hy))]
        n = 2 if hx > 0.7 and rng.random() < 0.5 else 1
        chair_leg, chair_body = pal.leg(), pal.body()
        for k in range(n):
            cx = (k - (n - 1) / 2) * hx
            ch = obj.chair(rng, chair_leg, chair_body, f.leg_radius)
            dy = hy + float(rng.uniform(0.15, 0.45))
            out.append(_place(ch, cx + float(rng.normal(0, 0.08)), -dy, math.pi / 2 + float(rng.normal(0, 0.3))))
        return out
    if kind == "dining_set":
        hx, hy = float(rng.uniform(0.4, 0.9)), float(rng.uniform(0.4, 0.5))
        out = [obj.table(rng, pal.leg(), pal.body(), (hx, hy))]
        chair_leg, chair_body = pal.leg(), pal.body()
        per_side = max(1, int(round(2 * hx / 0.6)))
        for side in (-1, 1):
            for k in range(per_side):
                if rng.random() < 0.2:  # an empty place
                    continue
                cx = (k - (per_side - 1) / 2) * (2 * hx / per_side)
                ch = obj.chair(rng, chair_leg, chair_body, f.leg_radius)
                dy = hy + float(rng.uniform(0.1, 0.35))
                yaw = (math.pi / 2 if side < 0 else -math.pi / 2) + float(rng.normal(0, 0.25))
                out.append(_place(ch, cx + float(rng.normal(0, 0.05)), side * dy, yaw))
        return out
    raise KeyError(f"unknown furniture kind {kind!r}")


def _aabb(objs: list[obj.ObjectSpec]) -> Rect:
    pts = np.concatenate([o.footprint_corners() for o in objs])
    return Rect(float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max()))


def _overlaps(r: Rect, others: list[Rect], gap: float) -> bool:
    return any(r.x0 - gap < o.x1 and o.x0 < r.x1 + gap and r.y0 - gap < o.y1 and o.y0 < r.y1 + gap for o in others)


def _components(ok: np.ndarray) -> tuple[np.ndarray, int, int]:
    """The largest 4-connected region of ``ok`` as :meth:`envs.planning.OccupancyGrid.free_space`
    picks it (A* never cuts corners, so a diagonal-only link is no passage), its size in cells,
    and the size of the next largest region (0 if none)."""
    n, comp, stats, _ = cv2.connectedComponentsWithStats(ok.astype(np.uint8), connectivity=4)
    if n <= 1:
        return np.zeros(ok.shape, dtype=bool), 0, 0
    areas = stats[1:, cv2.CC_STAT_AREA]
    i = int(np.argmax(areas))
    rest = np.delete(areas, i)
    return comp == 1 + i, int(areas[i]), int(rest.max()) if rest.size else 0


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


class _Boxes:
    """The placed groups' bounding boxes as one array: the overlap test of :func:`_overlaps`,
    vectorised, since a large dense building holds thousands and tries each pose against all."""

    def __init__(self):
        self._a = np.empty((64, 4))
        self._n = 0

    def append(self, r: Rect) -> None:
        if self._n == len(self._a):
            self._a = np.concatenate([self._a, np.empty_like(self._a)])
        self._a[self._n] = (r.x0, r.y0, r.x1, r.y1)
        self._n += 1

    def overlaps(self, r: Rect, gap: float) -> bool:
        a = self._a[: self._n]
        hit = (r.x0 - gap < a[:, 2]) & (a[:, 0] < r.x1 + gap) & (r.y0 - gap < a[:, 3]) & (a[:, 1] < r.y1 + gap)
        return bool(hit.any())


class _Placer:
    """Rejection sampling of group poses against walls, doors, earlier groups — and against
    cutting the navigable floor in two.

    The connectivity test keeps the coarse grid's passable cells (clearance above
    :data:`PASSAGE_RADIUS`) and updates them only around each new group: a cell's clearance on
    the fine grid is the smaller of its clearance before and its distance to the group, and that
    distance is within the radius only inside the group's box grown by it. When the reachable
    cells next to the ones the group blocks still join up inside that window, the reachable
    floor stays connected whatever lies outside it, so most tests cost a distance transform and
    a labelling of a small window; the others label the whole coarse grid. Either way a test
    decides exactly as a distance transform of the whole fine grid would, at a cost that grows
    with the group rather than with the building (a 60 m hall holds thousands of groups).
    """

    def __init__(self, plan: FloorPlan, rng: np.random.Generator):
        self.plan, self.rng = plan, rng
        self.placed = _Boxes()
        self.doors = [
            Rect(x - DOOR_KEEPOUT, y - DOOR_KEEPOUT, x + DOOR_KEEPOUT, y + DOOR_KEEPOUT) for x, y in plan.doors
        ]
        self.fine, grid = floor_grid(plan.width, plan.depth, plan.walls, oversample=OVERSAMPLE)
        self._grid: OccupancyGrid | None = grid
        self.passable = grid.clearance() > PASSAGE_RADIUS
        # The reachable cells, their number, and at least the size of any other passable region.
        self.reach, self.reach_cells, self.others_max = _components(self.passable)

    @property
    def grid(self) -> OccupancyGrid:
        """The planning grid of the walls and every placed group (see :func:`envs.planning.floor_grid`)."""
        if self._grid is None:
            self._grid = self.fine.coarsen(OVERSAMPLE)
        return self._grid

    def fits(self, box: Rect, room: Rect, wall_gap: float, group_gap: float = GROUP_GAP) -> bool:
        """True if ``box`` lies ``wall_gap`` inside ``room`` and clear of doors and groups."""
        inner = room.shrink(wall_gap)
        if box.x0 < inner.x0 or box.y0 < inner.y0 or box.x1 > inner.x1 or box.y1 > inner.y1:
            return False
        # Pillars and partition walls inside the room count as obstacles too; an object
        # standing against a wall (wall_gap 0) may come within 1 cm of it.
        wall_margin = 0.01 if wall_gap == 0.0 else 0.05
        return not (
            self.placed.overlaps(box, group_gap)
            or _overlaps(box, self.doors, 0.0)
            or _overlaps(box, self.plan.walls, wall_margin)
        )

    def keeps_floor_connected(self, group: list[obj.ObjectSpec]) -> bool:
        """Accept ``group`` only if no reachable floor becomes unreachable (a few cells of
        slack for pockets in corners); on success the group joins the grid."""
        fine, k = self.fine, OVERSAMPLE
        # The cells fill_polygon would mark on the whole fine grid, in its integer coordinates.
        polys = [
            np.round((o.footprint_corners() - np.asarray(fine.origin)) / fine.resolution - 0.5).astype(np.int32)
            for o in group
        ]
        pts = np.concatenate(polys)
        h, w = fine.occupied.shape
        margin = math.ceil(PASSAGE_RADIUS / fine.resolution) + 1
        # The window: every fine cell within the radius of the group, widened to whole coarse cells.
        r0 = max(0, (int(pts[:, 1].min()) - margin) // k * k)
        c0 = max(0, (int(pts[:, 0].min()) - margin) // k * k)
        r1 = min(h, -(-(int(pts[:, 1].max()) + margin + 1) // k) * k)
        c1 = min(w, -(-(int(pts[:, 0].max()) + margin + 1) // k) * k)
        mask = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
        for p in polys:
            cv2.fillConvexPoly(mask, p - np.array([c0, r0], dtype=np.int32), 1)
        dist = cv2.distanceTransform(1 - mask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * fine.resolution
        # Each coarse cell's smallest fine distance (a window cut at the grid's edge is padded
        # with the far value: its coarse cells there already count as blocked).
        rows, cols = -(-dist.shape[0] // k), -(-dist.shape[1] // k)
        padded = np.full((rows * k, cols * k), np.inf, dtype=dist.dtype)
        padded[: dist.shape[0], : dist.shape[1]] = dist
        clear = padded.reshape(rows, k, cols, k).min(axis=(1, 3)) > PASSAGE_RADIUS
        win = (slice(r0 // k, r0 // k + rows), slice(c0 // k, c0 // k + cols))
        lost = self.reach[win] & ~clear  # reachable cells the group blocks
        split = self._local_split(win, lost)
        if split is None:
            passable = self.passable.copy()
            passable[win] &= clear
            reach, cells, others = _components(passable)
            if int((passable & self.reach & ~reach).sum()) > _POCKET_CELLS:
                return False
            self.passable, self.reach, self.reach_cells, self.others_max = passable, reach, cells, others
        else:
            near, pocket, largest_pocket = split
            cut_off = int(pocket.sum())
            if cut_off > _POCKET_CELLS:
                return False
            self.passable[win] &= clear
            self.reach[win] &= ~lost
            self.reach[near] &= ~pocket
            self.reach_cells -= int(lost.sum()) + cut_off
            self.others_max = max(self.others_max, largest_pocket)
        fine.occupied[r0:r1, c0:c1] |= mask.astype(bool)
        self._grid = None
        return True

    def _local_split(
        self, win: tuple[slice, slice], lost: np.ndarray
    ) -> tuple[tuple[slice, slice], np.ndarray, int] | None:
        """What blocking the reachable cells ``lost`` (in window ``win``) cuts off, told from a
        window around ``win``: (that window, its cells cut off, the largest cut-off region's
        size), or None when only labelling the whole grid can tell.

        Regions of the remaining reachable cells next to lost ones that do not reach the
        window's edge are cut off. If exactly one such region reaches the edge, every path that
        crossed the lost cells can detour through it, so the rest stays one region; it is still
        the largest region when it outnumbers the cut-off ones and every other region. While
        several reach the edge, they may join further out: the window grows."""
        n_lost = int(lost.sum())
        if n_lost == 0:
            return (win, np.zeros(lost.shape, dtype=bool), 0) if self.reach_cells > self.others_max else None
        H, W = self.reach.shape
        grow = 1
        while True:
            g0, g1 = max(0, win[0].start - grow), min(H, win[0].stop + grow)
            h0, h1 = max(0, win[1].start - grow), min(W, win[1].stop + grow)
            if (g0, h0, g1, h1) == (0, 0, H, W):
                return None  # the whole grid: label it as a whole
            near = (slice(g0, g1), slice(h0, h1))
            gone = np.zeros((g1 - g0, h1 - h0), dtype=np.uint8)
            gone[win[0].start - g0 : win[0].stop - g0, win[1].start - h0 : win[1].stop - h0] = lost
            left = self.reach[near] & (gone == 0)
            rim = left & (cv2.dilate(gone, _CROSS) > 0)
            _, labels, stats, _ = cv2.connectedComponentsWithStats(left.astype(np.uint8), connectivity=4)
            edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
            touching = np.unique(labels[rim])
            cut_labels = np.setdiff1d(touching, edge)
            if touching.size - cut_labels.size == 1:
                break
            if touching.size == cut_labels.size:
                return None  # nothing left reaches out: let the whole grid tell which region is largest
            grow *= 4
        sizes = stats[cut_labels, cv2.CC_STAT_AREA]
        largest = int(sizes.max()) if sizes.size else 0
        rest = self.reach_cells - n_lost - int(sizes.sum())
        if rest <= max(self.others_max, largest):
            return None
        return near, np.isin(labels, cut_labels), largest

    def accept(
        self, group: list[obj.ObjectSpec], box: Rect, room: Rect, wall_gap: float, group_gap: float = GROUP_GAP
    ) -> bool:
        """Place ``group`` (bounding box ``box``) if it fits and keeps the floor connected."""
        if self.fits(box, room, wall_gap, group_gap) and self.keeps_floor_connected(group):
            self.placed.append(box)
            return True
        return False

    def try_group(self, group: list[obj.ObjectSpec], room: Room) -> list[obj.ObjectSpec] | None:
        """Up to ``_TRIES`` random poses for ``group`` in ``room``; the placed copy or None."""
        against = any(o.tags.get("against_wall") for o in group)
        r = room.rect
        for _ in range(_TRIES):
            if against:
                side = int(self.rng.integers(4))
                hy = group[0].half_extents[1]
                yaw = (0.0, math.pi / 2, math.pi, -math.pi / 2)[side]
                # Back of the cabinet touches the wall: the object's -y face faces the wall.
                t = 0.06 + hy + 0.02
                u = float(self.rng.uniform(0.1, 0.9))
                x, y = [
                    (r.x0 + u * r.width, r.y0 + t),
                    (r.x1 - t, r.y0 + u * r.depth),
                    (r.x0 + u * r.width, r.y1 - t),
                    (r.x0 + t, r.y0 + u * r.depth),
                ][side]
                wall_gap = 0.0
            else:
                x, y = float(self.rng.uniform(r.x0, r.x1)), float(self.rng.uniform(r.y0, r.y1))
                yaw = float(self.rng.uniform(-math.pi, math.pi))
                wall_gap = 0.06 + float(self.rng.uniform(0.05, 0.8))
            trial = [obj.ObjectSpec(o.kind, o.parts, o.half_extents, o.x, o.y, o.yaw, o.tags, o.mass) for o in group]
            trial = [_place(o, x, y, yaw) for o in trial]
            if self.accept(trial, _aabb(trial), r, wall_gap):
                return trial
        return None


def _rows(room: Room, rng: np.random.Generator, pal: _Palette, placer: _Placer) -> list[obj.ObjectSpec]:
    """Classroom-style rows of desk sets facing one wall, with 0.6 m aisles."""
    out: list[obj.ObjectSpec] = []
    r = room.rect.shrink(1.0)
    dx, dy = float(rng.uniform(1.7, 2.2)), float(rng.uniform(1.9, 2.4))
    yaw = 0.0 if room.rect.width >= room.rect.depth else math.pi / 2
    for gx in np.arange(r.x0 + 0.8, r.x1 - 0.7, dx):
        for gy in np.arange(r.y0 + 0.8, r.y1 - 0.7, dy):
            if rng.random() < 0.2:
                continue
            group = [_place(o, float(gx), float(gy), yaw) for o in _group("desk_set", rng, pal)]
            if placer.accept(group, _aabb(group), room.rect, 0.06, group_gap=0.6):
                out.extend(group)
    return out


def furnish(
    plan: FloorPlan, domain: Domain, floor_rgb, rng: np.random.Generator
) -> tuple[list[obj.ObjectSpec], OccupancyGrid]:
    """Draw and place all furniture of a building; returns the objects and the planning grid
    (walls and footprints, see :func:`envs.planning.floor_grid`)."""
    f = domain.furniture
    pal = _Palette(domain, floor_rgb, rng)
    # Canonical order, not the file's key order: the same domain must give the same building.
    kinds = [k for k in FURNITURE_KINDS if f.mix.get(k, 0) > 0]
    placer = _Placer(plan, rng)
    if not kinds:
        return [], placer.grid
    weights = np.array([f.mix[k] for k in kinds], dtype=float)
    weights /= weights.sum()
    placed: list[obj.ObjectSpec] = []
    for room in plan.rooms:
        if f.arrangement == "rows" and room.kind == "room" and room.rect.area > 20:
            placed.extend(_rows(room, rng, pal, placer))
        n = int(round(float(rng.uniform(*f.density)) * room.rect.area / 10.0))
        if room.kind == "corridor":
            n = n // 2  # corridors stay mostly clear
        for _ in range(n):
            kind = kinds[int(rng.choice(len(kinds), p=weights))]
            group = placer.try_group(_group(kind, rng, pal), room)
            if group:
                placed.extend(group)
    return placed, placer.grid
