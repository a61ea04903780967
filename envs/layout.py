"""Procedural floor plans: rooms, corridors, doorways and open halls from one seeded RNG.

A plan is pure geometry (no PyBullet): axis-aligned wall boxes and room rectangles in a
building frame whose origin is the south-west outer corner. Three styles:

- ``rooms``: binary space partition into rooms; each partition wall gets a doorway, so the
  plan is connected by construction (each subtree is connected, the doorway joins them).
  A wall with a single doorway may instead be left open (``open_fraction``).
- ``corridor``: a spine corridor along the long axis with rooms on both sides, one door each.
- ``hall``: one open hall with a partitioned strip of side rooms (and optional pillars).

Walls between neighbouring side rooms have no doors; those rooms open onto the corridor or hall.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from envs.domains import LayoutSpec

WALL_THICKNESS = 0.12
_DOOR_END_CLEARANCE = 0.35  # keep doorways off wall junctions so they stay passable


@dataclass(frozen=True)
class Rect:
    """Axis-aligned rectangle [x0, x1] × [y0, y1] in metres."""

    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def width(self) -> float:
        return self.x1 - self.x0

    @property
    def depth(self) -> float:
        return self.y1 - self.y0

    @property
    def area(self) -> float:
        return self.width * self.depth

    @property
    def center(self) -> tuple[float, float]:
        return (0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1))

    def shrink(self, m: float) -> Rect:
        return Rect(self.x0 + m, self.y0 + m, self.x1 - m, self.y1 - m)


@dataclass(frozen=True)
class Room:
    """A room-like region of the plan; ``kind`` is room, corridor or hall."""

    rect: Rect
    kind: str = "room"


@dataclass
class FloorPlan:
    """Walls (solid boxes), rooms and doorways of one building floor."""

    width: float
    depth: float
    wall_height: float
    walls: list[Rect] = field(default_factory=list)
    rooms: list[Room] = field(default_factory=list)
    doors: list[tuple[float, float]] = field(default_factory=list)  # doorway centres
    style: str = "rooms"

    def room_at(self, x: float, y: float) -> int:
        """Index of the first room whose rectangle (between wall centre lines) holds (x, y), or -1."""
        for i, r in enumerate(self.rooms):
            if r.rect.x0 <= x <= r.rect.x1 and r.rect.y0 <= y <= r.rect.y1:
                return i
        return -1


@dataclass
class _Segment:
    """A wall line before doorways are cut: axis 0 = runs along x (at y=c), 1 = along y."""

    axis: int
    c: float
    a: float
    b: float
    doors: int = 1
    open: bool = False
    junctions: list[float] = field(default_factory=list)


def generate_plan(spec: LayoutSpec, rng: np.random.Generator) -> FloorPlan:
    """Draw a floor plan from ``spec``; every random choice comes from ``rng``."""
    width = float(rng.uniform(*spec.width))
    depth = float(rng.uniform(*spec.depth))
    height = float(rng.uniform(*spec.wall_height))
    outer = Rect(0.0, 0.0, width, depth)
    segments: list[_Segment] = []
    rooms: list[Room] = []
    builder = {"rooms": _plan_rooms, "corridor": _plan_corridor, "hall": _plan_hall}[spec.style]
    builder(outer, spec, rng, segments, rooms)
    for s in segments:
        # Only a wall with a single doorway may become an opening: a wall carrying one door
        # per side room (corridor and hall walls) would seal the rooms the opening misses.
        s.open = s.doors == 1 and bool(rng.random() < spec.open_fraction)
    plan = FloorPlan(width, depth, height, style=spec.style, rooms=rooms, walls=outer_walls(width, depth))
    _mark_junctions(segments)
    for s in segments:
        _cut_segment(s, spec, rng, plan)
    if spec.pillars:
        _add_pillars(plan, rng)
    return plan


def outer_walls(width: float, depth: float) -> list[Rect]:
    """The four exterior walls of a ``width`` × ``depth`` building, centred on its outline."""
    t = WALL_THICKNESS / 2
    return [
        Rect(-t, -t, width + t, t),
        Rect(-t, depth - t, width + t, depth + t),
        Rect(-t, -t, t, depth + t),
        Rect(width - t, -t, width + t, depth + t),
    ]


def _split_range(lo: float, hi: float, min_size: float, rng: np.random.Generator) -> float | None:
    if hi - lo < 2 * min_size:
        return None
    return float(rng.uniform(lo + min_size, hi - min_size))


def _bsp(rect: Rect, spec: LayoutSpec, rng, segments, rooms, depth: int = 0) -> None:
    min_room, max_room = spec.room_size
    big = max(rect.width, rect.depth) > max_room
    if not big and (depth > 0 and rng.random() < 0.5 or max(rect.width, rect.depth) < 2 * min_room):
        rooms.append(Room(rect))
        return
    axis = 1 if rect.width >= rect.depth else 0  # split across the longer side
    if axis == 1:
        x = _split_range(rect.x0, rect.x1, min_room, rng)
        if x is None:
            rooms.append(Room(rect))
            return
        segments.append(_Segment(1, x, rect.y0, rect.y1))
        _bsp(Rect(rect.x0, rect.y0, x, rect.y1), spec, rng, segments, rooms, depth + 1)
        _bsp(Rect(x, rect.y0, rect.x1, rect.y1), spec, rng, segments, rooms, depth + 1)
    else:
        y = _split_range(rect.y0, rect.y1, min_room, rng)
        if y is None:
            rooms.append(Room(rect))
            return
        segments.append(_Segment(0, y, rect.x0, rect.x1))
        _bsp(Rect(rect.x0, rect.y0, rect.x1, y), spec, rng, segments, rooms, depth + 1)
        _bsp(Rect(rect.x0, y, rect.x1, rect.y1), spec, rng, segments, rooms, depth + 1)


def _plan_rooms(outer: Rect, spec, rng, segments, rooms) -> None:
    _bsp(outer, spec, rng, segments, rooms)


def _side_rooms(band: Rect, along_x: bool, spec, rng, segments, rooms) -> None:
    """Partition a strip into rooms by walls across it; no doors between neighbours."""
    lo, hi = (band.x0, band.x1) if along_x else (band.y0, band.y1)
    cuts = [lo]
    while hi - cuts[-1] > spec.room_size[1]:
        cuts.append(cuts[-1] + float(rng.uniform(*spec.room_size)))
    cuts.append(hi)
    if hi - cuts[-2] < spec.room_size[0] and len(cuts) > 2:
        cuts.pop(-2)
    for a, b in zip(cuts[:-1], cuts[1:]):
        rooms.append(Room(Rect(a, band.y0, b, band.y1) if along_x else Rect(band.x0, a, band.x1, b)))
    for c in cuts[1:-1]:
        if along_x:
            segments.append(_Segment(1, c, band.y0, band.y1, doors=0))
        else:
            segments.append(_Segment(0, c, band.x0, band.x1, doors=0))


def _plan_corridor(outer: Rect, spec, rng, segments, rooms) -> None:
    along_x = outer.width >= outer.depth
    long_lo, long_hi = (outer.x0, outer.x1) if along_x else (outer.y0, outer.y1)
    short = outer.depth if along_x else outer.width
    cw = float(rng.uniform(*spec.corridor_width))
    mid = float(rng.uniform(0.4, 0.6)) * short
    c0, c1 = mid - cw / 2, mid + cw / 2
    if along_x:
        corridor = Rect(long_lo, c0, long_hi, c1)
        bands = [Rect(long_lo, outer.y0, long_hi, c0), Rect(long_lo, c1, long_hi, outer.y1)]
        walls = [(0, c0), (0, c1)]
    else:
        corridor = Rect(c0, long_lo, c1, long_hi)
        bands = [Rect(outer.x0, long_lo, c0, long_hi), Rect(c1, long_lo, outer.x1, long_hi)]
        walls = [(1, c0), (1, c1)]
    rooms.append(Room(corridor, "corridor"))
    first_room = len(rooms)
    for band in bands:
        _side_rooms(band, along_x, spec, rng, segments, rooms)
    # Corridor walls: one long segment per side with one doorway per adjoining room.
    for (axis, c), band in zip(walls, bands):
        n_rooms = sum(1 for r in rooms[first_room:] if _inside(r.rect, band))
        segments.append(_Segment(axis, c, long_lo, long_hi, doors=n_rooms))


def _inside(r: Rect, band: Rect) -> bool:
    return band.x0 <= r.x0 and r.x1 <= band.x1 and band.y0 <= r.y0 and r.y1 <= band.y1


def _plan_hall(outer: Rect, spec, rng, segments, rooms) -> None:
    along_x = outer.width >= outer.depth
    short = outer.depth if along_x else outer.width
    strip = float(rng.uniform(*spec.room_size))
    if short - strip < 6.0 or rng.random() < 0.25:  # sometimes the hall is the whole building
        rooms.append(Room(outer, "hall"))
        return
    if along_x:
        hall, band = (
            Rect(outer.x0, outer.y0, outer.x1, outer.y1 - strip),
            Rect(outer.x0, outer.y1 - strip, outer.x1, outer.y1),
        )
        seg_axis, seg_c, a, b = 0, outer.y1 - strip, outer.x0, outer.x1
    else:
        hall, band = (
            Rect(outer.x0, outer.y0, outer.x1 - strip, outer.y1),
            Rect(outer.x1 - strip, outer.y0, outer.x1, outer.y1),
        )
        seg_axis, seg_c, a, b = 1, outer.x1 - strip, outer.y0, outer.y1
    rooms.append(Room(hall, "hall"))
    first = len(rooms)
    _side_rooms(band, along_x, spec, rng, segments, rooms)
    segments.append(_Segment(seg_axis, seg_c, a, b, doors=len(rooms) - first))


def _mark_junctions(segments: list[_Segment]) -> None:
    """Record where perpendicular walls meet each segment, so doors avoid those points."""
    for s in segments:
        for o in segments:
            if o is s or o.axis == s.axis:
                continue
            if s.a - 1e-6 <= o.c <= s.b + 1e-6 and o.a - 1e-6 <= s.c <= o.b + 1e-6:
                s.junctions.append(o.c)


def _cut_segment(s: _Segment, spec: LayoutSpec, rng: np.random.Generator, plan: FloorPlan) -> None:
    """Turn a wall line into wall boxes with doorways (or an opening) cut into it."""
    points = sorted([s.a, s.b] + s.junctions)
    gaps: list[tuple[float, float]] = []
    if s.open:
        lo, hi = s.a + _DOOR_END_CLEARANCE, s.b - _DOOR_END_CLEARANCE
        if hi - lo > spec.door_width[0]:
            w = max(spec.door_width[0], (hi - lo) * float(rng.uniform(0.5, 1.0)))
            start = float(rng.uniform(lo, hi - w))
            gaps.append((start, start + w))
    else:
        # One doorway in each of the longest `doors` free stretches between junctions.
        stretches = sorted(zip(points[:-1], points[1:]), key=lambda ab: ab[0] - ab[1])[: s.doors]
        for lo, hi in stretches:
            lo, hi = lo + _DOOR_END_CLEARANCE, hi - _DOOR_END_CLEARANCE
            w = float(rng.uniform(*spec.door_width))
            if hi - lo < w:
                w = hi - lo
            if w < spec.door_width[0] * 0.9:
                continue
            start = float(rng.uniform(lo, hi - w))
            gaps.append((start, start + w))
    gaps.sort()
    t = WALL_THICKNESS / 2
    cursor = s.a
    for g0, g1 in gaps + [(s.b, s.b)]:
        if g0 - cursor > 1e-3:
            plan.walls.append(Rect(cursor, s.c - t, g0, s.c + t) if s.axis == 0 else Rect(s.c - t, cursor, s.c + t, g0))
        cursor = g1
    for g0, g1 in gaps:
        m = 0.5 * (g0 + g1)
        plan.doors.append((m, s.c) if s.axis == 0 else (s.c, m))


def _add_pillars(plan: FloorPlan, rng: np.random.Generator) -> None:
    """Square pillars on a regular grid inside halls, a few metres apart."""
    for room in plan.rooms:
        if room.kind != "hall":
            continue
        r = room.rect.shrink(2.5)
        if r.width <= 0 or r.depth <= 0:
            continue
        spacing = float(rng.uniform(4.5, 6.5))
        half = float(rng.uniform(0.18, 0.3))
        nx, ny = max(1, int(r.width // spacing) + 1), max(1, int(r.depth // spacing) + 1)
        for x in np.linspace(r.x0, r.x1, nx):
            for y in np.linspace(r.y0, r.y1, ny):
                plan.walls.append(Rect(x - half, y - half, x + half, y + half))
