"""Building domains: the distributions a procedurally generated building is drawn from.

A domain fixes floor materials, wall palette, lighting, furniture mix and density, layout
style and lidar misregistration. Built-in domains are TOML files in ``envs/domains/`` (the
same schema users write); the base/novel split used for pretraining vs few-shot evaluation
is named here and nowhere else.

Wherever domains are chosen, a spec may be a built-in name, a group (``base``, ``novel``,
``all``), or a path to a ``.toml``/``.json`` domain file, comma-separated. A domain file may
start from a built-in with ``extends = "office"`` and override only some keys. ``randomized``,
``randomized:N`` or ``randomized:N:SEED`` stands for N domains drawn from wide ranges
(:mod:`envs.randomization`), for training that carries to unseen buildings.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path

from envs import randomization
from envs.config import ConfigError, from_dict, to_dict
from envs.sensor_presets import LIDAR_PRESETS
from envs.textures import MATERIALS

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

BASE_DOMAINS: tuple[str, ...] = ("office", "classroom", "cafeteria", "corridor")
NOVEL_DOMAINS: tuple[str, ...] = ("lab", "lobby", "warehouse")
GROUPS: dict[str, tuple[str, ...]] = {
    "base": BASE_DOMAINS,
    "novel": NOVEL_DOMAINS,
    "all": BASE_DOMAINS + NOVEL_DOMAINS,
}

FURNITURE_KINDS: tuple[str, ...] = (
    "desk_set",
    "dining_set",
    "chair",
    "stool",
    "table",
    "low_obstacle",
    "cabinet",
    "shelf",
    "person",
)
LAYOUT_STYLES: tuple[str, ...] = ("rooms", "corridor", "hall")

Range = tuple[float, float]
RGB = tuple[float, float, float]
_RANGE = {"range": True}
_UNIT = {"min": 0.0, "max": 1.0}
_RGB_LIST = {"nonempty": True, "items": _UNIT}


@dataclass(frozen=True)
class LayoutSpec:
    """Floor-plan distribution; lengths in metres."""

    style: str = field(default="rooms", metadata={"choices": LAYOUT_STYLES})
    width: Range = field(default=(14.0, 20.0), metadata={**_RANGE, "min": 6.0, "max": 60.0})
    depth: Range = field(default=(10.0, 14.0), metadata={**_RANGE, "min": 6.0, "max": 60.0})
    room_size: Range = field(default=(3.5, 7.0), metadata={**_RANGE, "min": 2.5, "max": 30.0})
    corridor_width: Range = field(default=(1.6, 2.4), metadata={**_RANGE, "min": 1.2, "max": 6.0})
    door_width: Range = field(default=(1.3, 1.7), metadata={**_RANGE, "min": 0.9, "max": 4.0})
    wall_height: Range = field(default=(2.4, 2.7), metadata={**_RANGE, "min": 2.0, "max": 5.0})
    open_fraction: float = field(default=0.15, metadata=_UNIT)  # share of inner walls left open
    pillars: bool = False

    def __post_init__(self):
        if self.door_width[0] > self.room_size[0] - 0.7:
            raise ConfigError(
                f"layout.door_width = {list(self.door_width)} does not fit layout.room_size = "
                f"{list(self.room_size)}: doors need room_size[0] - 0.7 m or less"
            )
        if (
            self.style == "corridor"
            and self.corridor_width[1] > min(self.width[0], self.depth[0]) - 2 * self.room_size[0]
        ):
            raise ConfigError(
                f"layout.corridor_width = {list(self.corridor_width)} leaves no room for side rooms "
                f"(layout.room_size = {list(self.room_size)}) in a building as small as "
                f"{self.width[0]} x {self.depth[0]} m"
            )


@dataclass(frozen=True)
class FloorSpec:
    """Floor materials (weights over ``envs.textures.MATERIALS``) and colour distribution."""

    materials: dict[str, float] = field(
        default_factory=lambda: {"carpet": 1.0},
        metadata={"keys": MATERIALS, "nonempty": True, "values": {"min": 0.0}},
    )
    colors: tuple[RGB, ...] = field(default=((0.55, 0.55, 0.55),), metadata=_RGB_LIST)
    color_jitter: float = field(default=0.05, metadata={"min": 0.0, "max": 0.5})
    contrast: Range = field(default=(0.6, 1.2), metadata={**_RANGE, "min": 0.0, "max": 3.0})
    scale: Range = field(default=(0.8, 1.2), metadata={**_RANGE, "min": 0.1, "max": 4.0})
    per_room: float = field(default=0.3, metadata=_UNIT)  # chance a room gets its own floor

    def __post_init__(self):
        if sum(self.materials.values()) <= 0:
            raise ConfigError(f"floor.materials = {self.materials}: at least one weight must be positive")


@dataclass(frozen=True)
class WallSpec:
    """Wall palette; ``match_floor`` is the chance walls take the floor's colour (a hard case)."""

    colors: tuple[RGB, ...] = field(default=((0.92, 0.92, 0.90),), metadata=_RGB_LIST)
    color_jitter: float = field(default=0.03, metadata={"min": 0.0, "max": 0.5})
    match_floor: float = field(default=0.1, metadata=_UNIT)


@dataclass(frozen=True)
class LightingSpec:
    """TinyRenderer lighting; rooms vary around the building's draw by ``room_variation``."""

    ambient: Range = field(default=(0.5, 0.7), metadata={**_RANGE, **_UNIT})
    diffuse: Range = field(default=(0.4, 0.6), metadata={**_RANGE, **_UNIT})
    specular: Range = field(default=(0.0, 0.1), metadata={**_RANGE, **_UNIT})
    elevation_deg: Range = field(default=(45.0, 80.0), metadata={**_RANGE, "min": 5.0, "max": 90.0})
    brightness: Range = field(default=(0.85, 1.1), metadata={**_RANGE, "min": 0.1, "max": 2.0})
    room_variation: float = field(default=0.2, metadata={"min": 0.0, "max": 1.0})
    shadows: float = field(default=0.3, metadata=_UNIT)  # chance the building renders shadows
    tint: float = field(default=0.05, metadata={"min": 0.0, "max": 0.5})  # warm/cool light colour


@dataclass(frozen=True)
class FurnitureSpec:
    """Furniture mix (relative weights) and density (placed groups per 10 m² of floor)."""

    mix: dict[str, float] = field(
        default_factory=lambda: {"desk_set": 1.0},
        metadata={"keys": FURNITURE_KINDS, "nonempty": True, "values": {"min": 0.0}},
    )
    density: Range = field(default=(0.5, 1.0), metadata={**_RANGE, "min": 0.0, "max": 5.0})
    arrangement: str = field(default="scatter", metadata={"choices": ("scatter", "rows")})
    leg_colors: tuple[RGB, ...] = field(default=((0.15, 0.15, 0.15),), metadata=_RGB_LIST)
    leg_match_floor: float = field(default=0.3, metadata=_UNIT)  # chance legs look like the floor
    leg_radius: Range = field(default=(0.010, 0.015), metadata={**_RANGE, "min": 0.005, "max": 0.05})
    body_colors: tuple[RGB, ...] = field(default=((0.3, 0.3, 0.35),), metadata=_RGB_LIST)

    def __post_init__(self):
        if sum(self.mix.values()) <= 0 and self.density[1] > 0:
            raise ConfigError(f"furniture.mix = {self.mix}: at least one weight must be positive (or density = [0, 0])")


@dataclass(frozen=True)
class LidarMountSpec:
    """The lidar in this domain's buildings: its misregistration, drawn per building (the paper's
    "unregistered" depth), and optionally another scanner than the robot's (``preset``, a name of
    :data:`envs.sensor_presets.LIDAR_PRESETS`: a fleet whose robots carry other lidars here)."""

    yaw_offset_deg: Range = field(default=(-3.0, 3.0), metadata={**_RANGE, "min": -45.0, "max": 45.0})
    offset_m: float = field(default=0.02, metadata={"min": 0.0, "max": 0.2})
    preset: str | None = field(default=None, metadata={"choices": lambda: tuple(LIDAR_PRESETS)})


@dataclass(frozen=True)
class Domain:
    """A building domain: everything a generated building of this kind is drawn from."""

    name: str
    description: str = ""
    layout: LayoutSpec = field(default_factory=LayoutSpec)
    floor: FloorSpec = field(default_factory=FloorSpec)
    walls: WallSpec = field(default_factory=WallSpec)
    lighting: LightingSpec = field(default_factory=LightingSpec)
    furniture: FurnitureSpec = field(default_factory=FurnitureSpec)
    lidar: LidarMountSpec = field(default_factory=LidarMountSpec)
    source: str = "builtin"  # where it came from: "builtin" or a file path

    def to_dict(self) -> dict:
        """Plain-dict form (the file schema), e.g. for manifests."""
        return to_dict(self)


def _merge(base: dict, over: dict) -> dict:
    """Override ``base`` section by section: keys inside a section replace the parent's,
    and a value (also a weight table such as ``materials``) replaces it whole."""
    out = dict(base)
    for k, v in over.items():
        out[k] = {**out[k], **v} if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _read_document(path: Path) -> dict:
    if path.suffix not in (".toml", ".json"):
        raise ConfigError(f"{path}: domain files must end in .toml or .json")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); save it as UTF-8") from None
    if path.suffix == ".toml":
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: invalid JSON: {exc}") from None


@cache
def _builtin_document(name: str) -> dict:
    text = resources.files("envs").joinpath("domains", f"{name}.toml").read_text()
    return tomllib.loads(text)


def domain_from_dict(data: dict, source: str = "dict") -> Domain:
    """Validate a domain document (with optional ``extends``) into a :class:`Domain`."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a domain must be a table/object, got {type(data).__name__}")
    if "name" not in data:  # checked before `extends`, which would inherit the parent's name
        raise ConfigError(f"{source}: missing required key 'name'")
    data = dict(data)
    parent = data.pop("extends", None)
    if parent is not None:
        if parent not in GROUPS["all"]:
            raise ConfigError(
                f"{source}: extends = {parent!r} is not a built-in domain; valid: {', '.join(GROUPS['all'])}"
            )
        data = _merge(_builtin_document(parent), data)
    try:
        return from_dict(Domain, {**data, "source": source})
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


@cache
def builtin_domain(name: str) -> Domain:
    """The built-in domain ``name``; unknown names raise ``KeyError`` listing the valid ones."""
    if name not in GROUPS["all"]:
        raise ConfigError(
            f"unknown domain {name!r}; built-in domains: {', '.join(GROUPS['all'])}; "
            f"groups: {', '.join(GROUPS)}; randomized[:N[:SEED]]; or pass a .toml/.json domain file"
        )
    return domain_from_dict(_builtin_document(name), source="builtin")


def load_domain_file(path: str | Path) -> Domain:
    """Load and validate a user domain file (TOML or JSON)."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path} is a directory, not a domain file (a .toml or .json file)")
    if not path.is_file():
        raise FileNotFoundError(f"domain file not found: {path}")
    return domain_from_dict(_read_document(path), source=str(path))


def randomized_domains(
    count: int = randomization.DEFAULT_COUNT,
    seed: int = 0,
    ranges: randomization.RandomizationRanges = randomization.RANGES,
) -> list[Domain]:
    """``count`` randomised domains of ``seed`` (:mod:`envs.randomization`), as the spec
    ``randomized:<count>:<seed>`` resolves them."""
    return [
        domain_from_dict(
            randomization.sample_domain_document(seed, i, LAYOUT_STYLES, FURNITURE_KINDS, MATERIALS, ranges),
            source=f"randomized:{count}:{seed}",
        )
        for i in range(count)
    ]


def resolve_domains(spec: str | os.PathLike | Domain | Iterable[str | os.PathLike | Domain]) -> list[Domain]:
    """Expand a domain spec (names, groups, files, Domain objects; commas allowed) in order.

    Duplicates are dropped; an empty spec is an error, and so is anything else than these.
    """
    valid = (
        f"built-in names ({', '.join(GROUPS['all'])}), groups ({', '.join(GROUPS)}), randomized[:N[:SEED]], "
        ".toml/.json domain files or Domain objects"
    )
    if isinstance(spec, (str, Domain, os.PathLike)):
        items: Sequence = [spec]
    elif isinstance(spec, Iterable) and not isinstance(spec, (bytes, dict)):
        items = list(spec)
    else:
        raise ConfigError(f"domains = {spec!r} must be a domain spec: {valid}, comma-separated or in a list")
    out: list[Domain] = []
    for item in items:
        if isinstance(item, Domain):
            out.append(item)
            continue
        if not isinstance(item, (str, os.PathLike)):
            raise ConfigError(f"domain {item!r} in {spec!r} is not a domain spec; valid: {valid}")
        for token in (t.strip() for t in str(item).split(",")):
            if not token:
                continue
            if token in GROUPS:
                out.extend(builtin_domain(n) for n in GROUPS[token])
            elif (drawn := randomization.parse_token(token)) is not None:
                out.extend(randomized_domains(*drawn))
            elif token.endswith((".toml", ".json")) or "/" in token:
                out.append(load_domain_file(token))
            else:
                out.append(builtin_domain(token))
    by_name: dict[str, Domain] = {}
    unique = []
    for d in out:
        if d.name in by_name:
            if by_name[d.name].source != d.source:
                raise ConfigError(
                    f"two domains are named {d.name!r} ({by_name[d.name].source} and {d.source}); "
                    "give each a unique name"
                )
            continue
        by_name[d.name] = d
        unique.append(d)
    if not unique:
        raise ConfigError(f"no domains in {spec!r}; choose from {', '.join(GROUPS['all'])} or {', '.join(GROUPS)}")
    return unique
