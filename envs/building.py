"""A building drawn from a domain: plan, furniture, floors, walls, light, lidar mount error.

:func:`generate_building` is pure (no simulator): every random choice comes from one
``numpy.random.Generator`` seeded by the building seed, so the same (domain, seed) always
gives the same building. :class:`envs.world.World` instantiates it in PyBullet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from envs import semantics as sem
from envs.domains import Domain
from envs.furnish import furnish
from envs.layout import WALL_THICKNESS, FloorPlan, Rect, Room, generate_plan, outer_walls
from envs.objects import ObjectSpec, jitter_rgb
from envs.planning import OccupancyGrid, floor_grid
from envs.sensors import Lighting
from envs.textures import MATERIALS, floor_texture, wall_texture

LIGHT_ZONE = 5.0  # metres


@dataclass(frozen=True)
class FloorSurface:
    """One floor patch (the whole building or one room) and its material draw."""

    rect: Rect
    material: str
    rgb: tuple[float, float, float]
    contrast: float
    scale: float
    texture_seed: int

    def texture(self):
        """The seamless texture tile for this surface (deterministic from its seed)."""
        return floor_texture(
            self.material, self.rgb, np.random.default_rng(self.texture_seed), contrast=self.contrast, scale=self.scale
        )


@dataclass(frozen=True)
class Leg:
    """One thin leg (chair, stool or table) in the world frame: where it stands and what it looks like."""

    x: float
    y: float
    radius: float  # metres (half the side of a square leg)
    cls: int  # semantic class (``chair_leg`` for chairs and stools, ``table_leg``)
    kind: str  # the object it belongs to: chair, stool, table
    obj: int  # index of that object in ``Building.objects``
    rgb: tuple[float, float, float]


@dataclass
class Building:
    """Everything needed to build one floor of one building in the simulator."""

    domain: Domain
    seed: int
    plan: FloorPlan
    floors: list[FloorSurface]
    wall_rgb: tuple[float, float, float]
    ceiling_rgb: tuple[int, int, int]
    room_lights: dict[tuple[int, int, int], Lighting]  # (room, zone x, zone y) -> light
    hall_light: Lighting
    objects: list[ObjectSpec] = field(default_factory=list)
    grid: OccupancyGrid | None = None  # planning grid of walls and footprints (0.1 m)
    lidar_yaw_offset: float = 0.0  # radians
    lidar_offset_xy: tuple[float, float] = (0.0, 0.0)
    floor_mean_rgb: tuple[float, float, float] = (0.5, 0.5, 0.5)
    wall_texture_seed: int = 0  # 0: flat paint

    def wall_texture(self):
        """Faint paint texture for the walls (white so the wall colour tints it)."""
        return wall_texture((1.0, 1.0, 1.0), np.random.default_rng(self.wall_texture_seed), contrast=1.0)

    def legs(self) -> list[Leg]:
        """Every thin leg of the building's furniture (the gauntlet's subjects)."""
        out = []
        for i, o in enumerate(self.objects):
            c, s = math.cos(o.yaw), math.sin(o.yaw)
            for part in o.parts:
                if part.cls not in sem.THIN_CLASSES:
                    continue
                px, py = part.pos[0], part.pos[1]
                x, y = o.x + c * px - s * py, o.y + s * px + c * py
                out.append(Leg(x, y, float(part.size[0]), part.cls, o.kind, i, part.color))
        return out

    def floor_at(self, x: float, y: float) -> FloorSurface:
        """The floor surface at (x, y): the last patch that covers it (rooms lie over the base)."""
        for f in reversed(self.floors):
            r = f.rect
            if r.x0 <= x <= r.x1 and r.y0 <= y <= r.y1:
                return f
        return self.floors[0]

    def light_at(self, x: float, y: float) -> Lighting:
        """The lighting at (x, y): rooms are split into zones of about ``LIGHT_ZONE`` metres
        (a sunlit window bay, a dim corner), so light changes while the robot drives."""
        i = self.plan.room_at(x, y)
        if i < 0:
            return self.hall_light
        r = self.plan.rooms[i].rect
        return self.room_lights.get((i, int((x - r.x0) // LIGHT_ZONE), int((y - r.y0) // LIGHT_ZONE)), self.hall_light)


def _pick(rng: np.random.Generator, options) -> int:
    return int(rng.integers(len(options)))


def _draw_floor(domain: Domain, rect: Rect, rng: np.random.Generator) -> FloorSurface:
    f = domain.floor
    names = [m for m in MATERIALS if f.materials.get(m, 0) > 0]  # canonical order: see furnish
    w = np.array([f.materials[m] for m in names], dtype=float)
    material = names[int(rng.choice(len(names), p=w / w.sum()))]
    rgb = jitter_rgb(f.colors[_pick(rng, f.colors)], f.color_jitter, rng)
    return FloorSurface(
        rect, material, rgb, float(rng.uniform(*f.contrast)), float(rng.uniform(*f.scale)), int(rng.integers(2**31))
    )


def _draw_lights(domain: Domain, plan: FloorPlan, rng: np.random.Generator):
    """Building-wide light, varied per room and per light zone by ``room_variation``."""
    L = domain.lighting
    elevation = math.radians(float(rng.uniform(*L.elevation_deg)))
    azimuth = float(rng.uniform(-math.pi, math.pi))
    ambient, diffuse = float(rng.uniform(*L.ambient)), float(rng.uniform(*L.diffuse))
    specular, brightness = float(rng.uniform(*L.specular)), float(rng.uniform(*L.brightness))
    shadows = bool(rng.random() < L.shadows)
    warm = float(rng.uniform(-1, 1)) * L.tint  # > 0 warm (tungsten), < 0 cool (daylight)

    def light(var: float, az: float) -> Lighting:
        b = max(0.2, brightness * (1.0 + var))
        color = (b * (1 + warm), b, b * (1 - warm))
        d = (math.cos(elevation) * math.cos(az), math.cos(elevation) * math.sin(az), math.sin(elevation))
        return Lighting(d, color, ambient, diffuse, specular, shadows)

    lights: dict[tuple[int, int, int], Lighting] = {}
    for i, room in enumerate(plan.rooms):
        room_var = L.room_variation * float(rng.uniform(-1, 1))
        room_az = azimuth + float(rng.normal(0, 0.5))
        for zx in range(int(math.ceil(room.rect.width / LIGHT_ZONE))):
            for zy in range(int(math.ceil(room.rect.depth / LIGHT_ZONE))):
                zone_var = 0.5 * L.room_variation * float(rng.uniform(-1, 1))
                lights[(i, zx, zy)] = light(room_var + zone_var, room_az + float(rng.normal(0, 0.2)))
    return lights, light(0.0, azimuth)


def generate_building(domain: Domain, seed: int) -> Building:
    """Draw a complete building of ``domain`` from ``seed``."""
    rng = np.random.default_rng(seed)
    plan = generate_plan(domain.layout, rng)
    t = WALL_THICKNESS / 2
    base = _draw_floor(domain, Rect(-t, -t, plan.width + t, plan.depth + t), rng)
    floors = [base]
    for room in plan.rooms:
        if rng.random() < domain.floor.per_room:
            floors.append(_draw_floor(domain, room.rect, rng))
    floor_mean = tuple(float(c) for c in base.texture().mean_rgb)
    W = domain.walls
    if rng.random() < W.match_floor:
        wall_rgb = jitter_rgb(floor_mean, 0.03, rng)  # the hard case: walls the floor's colour
    else:
        wall_rgb = jitter_rgb(W.colors[_pick(rng, W.colors)], W.color_jitter, rng)
    ceiling = tuple(int(round(255 * min(1.0, c * 1.05 + 0.05))) for c in jitter_rgb(wall_rgb, 0.03, rng))
    room_lights, hall_light = _draw_lights(domain, plan, rng)
    objects, grid = furnish(plan, domain, floor_mean, rng)
    lm = domain.lidar
    yaw_off = math.radians(float(rng.uniform(*lm.yaw_offset_deg)))
    r = float(rng.uniform(0, lm.offset_m))
    a = float(rng.uniform(-math.pi, math.pi))
    return Building(
        domain,
        int(seed),
        plan,
        floors,
        wall_rgb,
        ceiling,
        room_lights,
        hall_light,
        objects,
        grid,
        yaw_off,
        (r * math.cos(a), r * math.sin(a)),
        floor_mean,
        int(rng.integers(1, 2**31)),
    )


def single_room(
    domain: Domain, width: float = 6.0, depth: float = 6.0, objects: list[ObjectSpec] | None = None, seed: int = 0
) -> Building:
    """A walled empty room with hand-placed ``objects``: for tests and examples.

    Uses the domain's most likely floor material, its first colour and neutral, shadow-free light.
    """
    plan = FloorPlan(
        width, depth, 2.5, style="rooms", rooms=[Room(Rect(0, 0, width, depth))], walls=outer_walls(width, depth)
    )
    t = WALL_THICKNESS / 2
    material = max(domain.floor.materials, key=domain.floor.materials.get)
    floor = FloorSurface(Rect(-t, -t, width + t, depth + t), material, domain.floor.colors[0], 1.0, 1.0, seed)
    light = Lighting()
    objects = list(objects or [])
    _, grid = floor_grid(width, depth, plan.walls, [o.footprint_corners() for o in objects])
    return Building(
        domain,
        seed,
        plan,
        [floor],
        domain.walls.colors[0],
        (220, 220, 220),
        {},
        light,
        objects,
        grid,
        0.0,
        (0.0, 0.0),
        tuple(float(c) for c in floor.texture().mean_rgb),
    )
