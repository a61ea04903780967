"""Furniture and obstacles as lists of primitive parts, and their PyBullet instantiation.

Each object kind (chair, table, stool, box, cabinet, shelf, person) is a pure function from
an RNG and colours to an :class:`ObjectSpec` — a list of boxes/cylinders/spheres with a
semantic class each — so layouts are testable without a simulator. :func:`spawn` turns a
spec into one multibody whose base and links are the parts; the segmentation buffer then
tells parts apart by link index (a chair's legs vs. its seat). Furniture is fixed to the
building except what a person moves by hand — chairs, stools and boxes have a ``mass`` and are
pushed when the robot runs into them, as in a real building.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from envs import semantics as sem
from envs.bullet import p

RGB = tuple[float, float, float]

CHAIR_MASS = 6.0  # kg: a four-legged office or dining chair
STOOL_MASS = 4.0  # kg
BOX_DENSITY = 150.0  # kg/m³ of a box's bounding volume


@dataclass(frozen=True)
class Part:
    """A primitive in the object frame: ``box`` size = half extents, ``cylinder`` = (radius, length)."""

    shape: str
    size: tuple[float, ...]
    pos: tuple[float, float, float]
    color: RGB
    cls: int


@dataclass
class ObjectSpec:
    """A placed object: kind, planar pose, parts and the footprint half extents (for planning)."""

    kind: str
    parts: list[Part]
    half_extents: tuple[float, float]  # footprint in the object frame
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    tags: dict = field(default_factory=dict)
    mass: float = 0.0  # kg; 0 = fixed to the building (tables, cabinets, shelves, people, walls)

    def footprint_corners(self, pad: float = 0.0) -> np.ndarray:
        """World-frame corners (4×2) of the footprint rectangle grown by ``pad``."""
        hx, hy = self.half_extents[0] + pad, self.half_extents[1] + pad
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return local @ np.array([[c, s], [-s, c]]) + np.array([self.x, self.y])

    @property
    def height(self) -> float:
        """Top of the highest part above the floor."""
        return max(
            pt.pos[2] + (pt.size[2] if pt.shape == "box" else pt.size[1] / 2 if pt.shape == "cylinder" else pt.size[0])
            for pt in self.parts
        )


def jitter_rgb(rgb, amount: float, rng: np.random.Generator) -> tuple[float, float, float]:
    """Perturb a colour, mostly in brightness with a third of it as hue drift: real paints
    and floors vary in lightness far more than in hue."""
    shift = rng.normal(0, amount)
    return tuple(float(np.clip(c + shift + rng.normal(0, amount / 3), 0.0, 1.0)) for c in rgb)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def chair(rng: np.random.Generator, leg_rgb: RGB, body_rgb: RGB, leg_radius: tuple[float, float]) -> ObjectSpec:
    """Four thin legs (radius from ``leg_radius``), a seat at about 0.45 m and a back."""
    seat_h, half = _u(rng, 0.43, 0.48), _u(rng, 0.20, 0.24)
    thick, r = 0.04, _u(rng, *leg_radius)
    inset = half - r - _u(rng, 0.01, 0.03)
    leg_len = seat_h - thick
    parts = [Part("box", (half, half, thick / 2), (0, 0, seat_h - thick / 2), body_rgb, sem.CHAIR_BODY)]
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        parts.append(Part("cylinder", (r, leg_len), (sx * inset, sy * inset, leg_len / 2), leg_rgb, sem.CHAIR_LEG))
    back_h = _u(rng, 0.35, 0.45)
    parts.append(
        Part("box", (0.015, half, back_h / 2), (-half + 0.015, 0, seat_h + back_h / 2), body_rgb, sem.CHAIR_BODY)
    )
    return ObjectSpec("chair", parts, (half, half), mass=CHAIR_MASS)


def stool(rng: np.random.Generator, leg_rgb: RGB, body_rgb: RGB, leg_radius: tuple[float, float]) -> ObjectSpec:
    """A round seat at 0.6–0.75 m on three or four thin legs (labelled as chair parts)."""
    seat_h, seat_r = _u(rng, 0.60, 0.75), _u(rng, 0.15, 0.19)
    r = _u(rng, *leg_radius)
    n = int(rng.integers(3, 5))
    ring = seat_r - r - 0.02
    parts = [Part("cylinder", (seat_r, 0.04), (0, 0, seat_h - 0.02), body_rgb, sem.CHAIR_BODY)]
    leg_len = seat_h - 0.04
    for k in range(n):
        a = 2 * math.pi * k / n
        parts.append(
            Part(
                "cylinder", (r, leg_len), (ring * math.cos(a), ring * math.sin(a), leg_len / 2), leg_rgb, sem.CHAIR_LEG
            )
        )
    return ObjectSpec("stool", parts, (seat_r, seat_r), mass=STOOL_MASS)


def table(rng: np.random.Generator, leg_rgb: RGB, top_rgb: RGB, size: tuple[float, float] | None = None) -> ObjectSpec:
    """A table top at 0.72–0.76 m on four thin legs (round 1.5–3 cm or square 4 cm)."""
    hx, hy = size if size else (_u(rng, 0.35, 0.9), _u(rng, 0.3, 0.45))
    top_h, thick = _u(rng, 0.72, 0.76), 0.03
    round_legs = rng.random() < 0.6
    r = _u(rng, 0.015, 0.03) if round_legs else 0.02
    inset = 0.04 + r
    leg_len = top_h - thick
    parts = [Part("box", (hx, hy, thick / 2), (0, 0, top_h - thick / 2), top_rgb, sem.TABLE_TOP)]
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        pos = (sx * (hx - inset), sy * (hy - inset), leg_len / 2)
        leg = (
            Part("cylinder", (r, leg_len), pos, leg_rgb, sem.TABLE_LEG)
            if round_legs
            else Part("box", (r, r, leg_len / 2), pos, leg_rgb, sem.TABLE_LEG)
        )
        parts.append(leg)
    return ObjectSpec("table", parts, (hx, hy))


def low_obstacle(rng: np.random.Generator, rgb: RGB) -> ObjectSpec:
    """A box 8–20 cm high — below the lidar plane, so only the camera can see it."""
    if rng.random() < 0.25:  # a pallet
        hx, hy, h = 0.6, 0.4, _u(rng, 0.12, 0.15)
    else:
        hx, hy, h = _u(rng, 0.1, 0.3), _u(rng, 0.1, 0.3), _u(rng, 0.08, 0.20)
    # Mass from the volume (a packed carton or a loaded pallet, ~150 kg/m³), not from the RNG:
    # a draw here would change every building generated after it.
    mass = max(1.0, BOX_DENSITY * 8 * hx * hy * (h / 2))
    return ObjectSpec(
        "low_obstacle", [Part("box", (hx, hy, h / 2), (0, 0, h / 2), rgb, sem.LOW_OBSTACLE)], (hx, hy), mass=mass
    )


def cabinet(rng: np.random.Generator, rgb: RGB) -> ObjectSpec:
    """A closed cabinet 0.9–2.0 m tall, to stand against a wall."""
    hx, hy, h = _u(rng, 0.2, 0.6), _u(rng, 0.2, 0.3), _u(rng, 0.9, 2.0)
    return ObjectSpec(
        "cabinet",
        [Part("box", (hx, hy, h / 2), (0, 0, h / 2), rgb, sem.FURNITURE)],
        (hx, hy),
        tags={"against_wall": True},
    )


def shelf(rng: np.random.Generator, rgb: RGB) -> ObjectSpec:
    """An open shelving unit: four posts and 4–5 boards, 1.8–2.2 m tall."""
    hx, hy, h = _u(rng, 0.45, 1.0), _u(rng, 0.2, 0.3), _u(rng, 1.8, 2.2)
    post = 0.02
    parts = [
        Part("box", (post, post, h / 2), (sx * (hx - post), sy * (hy - post), h / 2), rgb, sem.FURNITURE)
        for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1))
    ]
    n = int(rng.integers(4, 6))
    for k in range(n):
        z = 0.08 + k * (h - 0.1) / (n - 1)
        parts.append(Part("box", (hx, hy, 0.012), (0, 0, z), rgb, sem.FURNITURE))
    return ObjectSpec("shelf", parts, (hx, hy), tags={"against_wall": True})


def person(rng: np.random.Generator, rgb: RGB) -> ObjectSpec:
    """A standing person: two legs, torso, head."""
    leg_h, leg_r = _u(rng, 0.78, 0.9), _u(rng, 0.06, 0.08)
    torso_h = _u(rng, 0.55, 0.65)
    pants = tuple(float(c) for c in rng.uniform(0.05, 0.5, 3))
    parts = [Part("cylinder", (leg_r, leg_h), (0, s * 0.1, leg_h / 2), pants, sem.PERSON) for s in (1, -1)]
    parts.append(Part("box", (0.12, 0.2, torso_h / 2), (0, 0, leg_h + torso_h / 2), rgb, sem.PERSON))
    parts.append(Part("sphere", (0.11,), (0, 0, leg_h + torso_h + 0.12), (0.8, 0.65, 0.5), sem.PERSON))
    return ObjectSpec("person", parts, (0.2, 0.3))


def _shapes(client: int, part: Part) -> tuple[int, int]:
    rgba = [*part.color, 1.0]
    if part.shape == "box":
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=part.size, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=part.size, rgbaColor=rgba, physicsClientId=client)
    elif part.shape == "cylinder":
        r, length = part.size
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=length, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=length, rgbaColor=rgba, physicsClientId=client)
    elif part.shape == "sphere":
        col = p.createCollisionShape(p.GEOM_SPHERE, radius=part.size[0], physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=part.size[0], rgbaColor=rgba, physicsClientId=client)
    else:
        raise ValueError(f"unknown part shape {part.shape!r}; valid: box, cylinder, sphere")
    return col, vis


def spawn(client: int, spec: ObjectSpec) -> tuple[int, list[int]]:
    """Create ``spec`` as one multibody (fixed, or with ``spec.mass`` spread over its parts);
    returns (body id, semantic class per link + 1).

    Index 0 of the class list is the base (link -1), matching the segmentation buffer's
    ``linkIndex + 1`` encoding.
    """
    shapes = [_shapes(client, pt) for pt in spec.parts]
    base, rest = spec.parts[0], spec.parts[1:]
    n = len(rest)
    masses = _part_masses(spec)
    bx, by, bz = base.pos
    c, s = math.cos(spec.yaw), math.sin(spec.yaw)
    body = p.createMultiBody(
        baseMass=masses[0],
        baseCollisionShapeIndex=shapes[0][0],
        baseVisualShapeIndex=shapes[0][1],
        basePosition=[spec.x + c * bx - s * by, spec.y + s * bx + c * by, bz],
        baseOrientation=p.getQuaternionFromEuler([0, 0, spec.yaw]),
        linkMasses=masses[1:],
        linkCollisionShapeIndices=[sh[0] for sh in shapes[1:]],
        linkVisualShapeIndices=[sh[1] for sh in shapes[1:]],
        linkPositions=[[pt.pos[0] - bx, pt.pos[1] - by, pt.pos[2] - bz] for pt in rest],
        linkOrientations=[[0, 0, 0, 1]] * n,
        linkInertialFramePositions=[[0, 0, 0]] * n,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
        linkParentIndices=[0] * n,
        linkJointTypes=[p.JOINT_FIXED] * n,
        linkJointAxis=[[0, 0, 1]] * n,
        physicsClientId=client,
    )
    if spec.mass > 0:
        # Put down asleep: Bullet then skips its resting contacts with the floor (most of a
        # step's cost with dozens of chair legs) until the robot touches it and wakes it.
        p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=client)
        p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=client)
    return body, [pt.cls for pt in spec.parts]


def _volume(part: Part) -> float:
    if part.shape == "box":
        return 8 * part.size[0] * part.size[1] * part.size[2]
    if part.shape == "cylinder":
        return math.pi * part.size[0] ** 2 * part.size[1]
    return 4 / 3 * math.pi * part.size[0] ** 3


def _part_masses(spec: ObjectSpec) -> list[float]:
    """The object's mass spread over its parts by volume (all zero for a fixed object)."""
    if spec.mass <= 0:
        return [0.0] * len(spec.parts)
    volumes = [_volume(pt) for pt in spec.parts]
    total = sum(volumes)
    return [spec.mass * v / total for v in volumes]
