"""The chair-leg gauntlet: a fixed, versioned episode suite whose every route passes thin legs.

``ncl-nav benchmark gauntlet`` draws buildings of the given domains (seeds from ``seed`` up), and in
each start/goal pairs on the reachable floor; it keeps a pair when the *reference path* — the
global planner's A* path over the building's map, which knows walls and heavy furniture but not
chairs and stools (:meth:`~ncl_nav.nav.task.Floor.path`) — passes the surface of some chair, stool
or table leg at ``min_clearance``–``max_clearance`` metres, and files it under the hardest tier it
qualifies for:

``low-and-legs``
    a low obstacle lies within ``max_clearance`` of the path as well;
``camouflage``
    a qualifying leg has the floor's colour (RGB distance < ``camouflage_rgb``) or stands in light
    that is dim or sunlit (level off the building's median by more than ``light_contrast``);
``between-beams``
    a qualifying leg is so thin that beyond ``beam_gap_range`` metres the lidar's beams may pass
    either side of it (its certain-hit range ``diameter / beam step`` is shorter);
``open``
    none of these.

Each domain gets ``per_tier`` episodes of each tier (in building-seed order, at most
``per_building`` from one building, so a seed gives the same suite and it spreads over many
buildings); the JSON stores each episode's building seed, start, heading and goal, so every user
runs the same episodes through ``benchmark safety --suite``. The shipped suite
(``ncl_nav/suites/gauntlet.json``) is made by ``make gauntlet``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from envs import semantics as sem
from envs.config import ConfigError, check_bounds
from envs.domains import resolve_domains
from envs.specs import LidarConfig, RobotConfig

TIERS = ("open", "camouflage", "between-beams", "low-and-legs")
SUITE_VERSION = 2  # 2: a low obstacle is near when its outline is (1: corners and centre)
SHIPPED = Path(__file__).resolve().parent.parent / "suites"


@dataclass(frozen=True, kw_only=True)
class GauntletConfig:
    """``ncl-nav benchmark gauntlet``: generate the chair-leg gauntlet episode suite → JSON."""

    domains: str = field(default="novel", metadata={"help": "names, groups or domain files, comma-separated"})
    per_tier: int = field(default=17, metadata={"min": 1, "help": "episodes per tier and domain"})
    seed: int = field(default=0, metadata={"min": 0, "help": "first building seed"})
    min_clearance: float = field(default=0.15, metadata={"min": 0.0, "help": "metres, path to leg surface"})
    max_clearance: float = field(default=0.6, metadata={"min": 0.01, "help": "metres, path to leg surface"})
    pairs_per_building: int = field(default=40, metadata={"min": 1, "help": "start/goal draws per building"})
    per_building: int = field(default=2, metadata={"min": 1, "help": "episodes kept per building (spreads the suite)"})
    max_buildings: int = field(default=300, metadata={"min": 1, "help": "buildings tried per domain"})
    min_distance: float = field(default=4.0, metadata={"min": 0.1, "help": "metres, start to goal (A*)"})
    max_distance: float = field(default=15.0, metadata={"min": 0.2, "help": "metres, start to goal (A*)"})
    camouflage_rgb: float = field(default=0.15, metadata={"min": 0.0, "help": "leg-floor RGB distance (0-1 units)"})
    light_contrast: float = field(default=0.25, metadata={"min": 0.0, "help": "light level off the median"})
    beam_gap_range: float = field(default=1.5, metadata={"min": 0.0, "help": "metres (see between-beams)"})
    out: str = field(default=str(SHIPPED / "gauntlet.json"), metadata={"help": "suite JSON to write"})

    def __post_init__(self):
        check_bounds(self)
        if not self.min_clearance < self.max_clearance:
            raise ConfigError(
                f"min_clearance = {self.min_clearance} must be below max_clearance = {self.max_clearance}"
            )
        if not self.min_distance < self.max_distance:
            raise ConfigError(f"min_distance = {self.min_distance} must be below max_distance = {self.max_distance}")
        resolve_domains(self.domains)


def _segment_distance(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of each point (N×2) to the polyline ``path`` (M×2)."""
    if len(path) == 1:
        return np.hypot(*(points - path[0]).T)
    a, b = path[:-1], path[1:]
    ab = b - a
    t = np.clip(
        ((points[:, None, :] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12)[None], 0.0, 1.0
    )
    closest = a[None] + t[..., None] * ab[None]
    return np.hypot(*(points[:, None, :] - closest).transpose(2, 0, 1)).min(axis=1)


def _outline(obj, spacing: float = 0.02) -> np.ndarray:
    """Points every ``spacing`` metres along an object's footprint outline: a path that passes
    a long box's side is near it although far from its corners and centre, and a path that
    crosses the box crosses this outline."""
    corners = obj.footprint_corners()
    pts = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0)):
        n = max(1, math.ceil(float(np.hypot(*(b - a))) / spacing))
        pts.append(a + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (b - a))
    return np.concatenate(pts)


def _light_level(light) -> float:
    return float(np.mean(light.color)) * (light.ambient + light.diffuse)


def classify(building, path: list, config: GauntletConfig, beam_step_rad: float) -> tuple[str, dict] | None:
    """(tier, nearest qualifying leg) of a reference path in ``building``, or None if no leg's
    surface lies within the clearance band of it."""
    legs = building.legs()
    if not legs or not path:
        return None
    line = np.asarray(path, float)
    where = np.array([(leg.x, leg.y) for leg in legs])
    clearance = _segment_distance(where, line) - np.array([leg.radius for leg in legs])
    near = [i for i in np.argsort(clearance) if config.min_clearance <= clearance[i] <= config.max_clearance]
    if not near:
        return None
    lows = [o for o in building.objects if o.kind == "low_obstacle"]
    low_near = bool(lows) and bool(
        (_segment_distance(np.concatenate([_outline(o) for o in lows]), line) <= config.max_clearance).any()
    )
    levels = [_light_level(light) for light in building.room_lights.values()] + [_light_level(building.hall_light)]
    median = float(np.median(levels))

    def camouflaged(leg) -> bool:
        floor_rgb = np.asarray(building.floor_at(leg.x, leg.y).rgb)
        dim_or_sunlit = abs(_light_level(building.light_at(leg.x, leg.y)) / median - 1.0) > config.light_contrast
        return float(np.linalg.norm(np.asarray(leg.rgb) - floor_rgb)) < config.camouflage_rgb or dim_or_sunlit

    def thin(leg) -> bool:
        return 2 * leg.radius / beam_step_rad < config.beam_gap_range

    tier = "open"
    if low_near:
        tier = "low-and-legs"
    elif any(camouflaged(legs[i]) for i in near):
        tier = "camouflage"
    elif any(thin(legs[i]) for i in near):
        tier = "between-beams"
    leg = legs[near[0]]
    return tier, {
        "kind": leg.kind,
        "class": sem.class_name(leg.cls),
        "x": round(leg.x, 4),
        "y": round(leg.y, 4),
        "radius": round(leg.radius, 4),
        "clearance": round(float(clearance[near[0]]), 4),
        "legs_in_band": len(near),
    }


def _path_length(path) -> float:
    return float(sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path[:-1], path[1:])))


def generate_gauntlet(config: GauntletConfig, log=print) -> dict:
    """The suite (see the module): per domain, ``per_tier`` episodes of each tier."""
    from envs.building import generate_building
    from ncl_nav.nav.task import Floor

    robot, lidar = RobotConfig(), LidarConfig()
    beam_step = math.radians(lidar.native_step_deg)
    specs = [s.strip() for s in config.domains.split(",") if s.strip()]
    episodes, shortfall = [], {}
    for domain in resolve_domains(config.domains):
        # A domain file keeps the spec it was given, so the suite names it the way a user did.
        spec = next((s for s in specs if Path(s).suffix in (".toml", ".json") and Path(s).stem == domain.name), None)
        name = spec or domain.name
        got = {t: [] for t in TIERS}
        for b in range(config.seed, config.seed + config.max_buildings):
            if all(len(v) >= config.per_tier for v in got.values()):
                break
            building = generate_building(domain, b)
            floor = Floor.of_building(building, robot.radius)
            rng = np.random.default_rng([b, 7919])
            kept = 0
            for _ in range(config.pairs_per_building):
                if kept >= config.per_building:
                    break
                start = floor.grid.sample_free(floor.free, rng)
                goal = floor.grid.sample_free(floor.free, rng)
                yaw = float(rng.uniform(-math.pi, math.pi))
                if not config.min_distance <= math.hypot(goal[0] - start[0], goal[1] - start[1]) <= config.max_distance:
                    continue
                reach = floor.path(start, goal)
                if reach is None or not config.min_distance <= _path_length(reach) <= config.max_distance:
                    continue
                reference = floor.path(start, goal, on_map=True)
                found = classify(building, reference, config, beam_step)
                if found is None or len(got[found[0]]) >= config.per_tier:
                    continue
                tier, leg = found
                kept += 1
                got[tier].append(
                    {
                        "domain": name,
                        "building": b,
                        "start": [round(float(v), 4) for v in start],
                        "yaw": round(yaw, 4),
                        "goal": [round(float(v), 4) for v in goal],
                        "tier": tier,
                        "shortest": round(_path_length(reach), 4),
                        "leg": leg,
                    }
                )
        for t in TIERS:
            if len(got[t]) < config.per_tier:
                shortfall[f"{domain.name}/{t}"] = config.per_tier - len(got[t])
            episodes += got[t]
        if log:
            log(f"{domain.name}: " + ", ".join(f"{t} {len(got[t])}" for t in TIERS) + f" (buildings up to {b})")
    suite = {
        "suite": Path(config.out).stem,
        "version": SUITE_VERSION,
        "command": "ncl-nav benchmark gauntlet " + _flags(config),
        "config": asdict(config),
        "tiers": list(TIERS),
        "shortfall": shortfall,
        "episodes": episodes,
    }
    suite["config"].pop("out")
    return suite


def _flags(config: GauntletConfig) -> str:
    default = GauntletConfig(domains=config.domains)
    parts = [f"--domains {config.domains}"] if config.domains != "novel" else []
    for k, v in asdict(config).items():
        if k not in ("domains", "out") and getattr(default, k) != v:
            parts.append(f"--{k.replace('_', '-')} {v}")
    return " ".join(parts + [f"--out {config.out}"])


def write_gauntlet(config: GauntletConfig, log=print) -> dict:
    """Generate the suite and write it as JSON (atomically); returns it."""
    import platform
    import time
    from datetime import date

    from ncl_nav.experiments.provenance import git_commit

    t0, commit = time.perf_counter(), git_commit()
    suite = generate_gauntlet(config, log)
    suite["provenance"] = {
        "commit": commit,
        "date": date.today().isoformat(),
        "machine": f"{platform.machine()}, {__import__('os').cpu_count()} CPU cores",
        "seconds": round(time.perf_counter() - t0, 1),
    }
    out = Path(config.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(suite, indent=1) + "\n")
    tmp.replace(out)
    if log:
        log(
            f"wrote {out}: {len(suite['episodes'])} episodes"
            + (f", short of {suite['shortfall']}" if suite["shortfall"] else "")
        )
    return suite


def load_suite(name_or_path: str) -> dict:
    """A suite by name (shipped in ``ncl_nav/suites/``) or JSON path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = SHIPPED / f"{name_or_path}.json"
        if not path.is_file():
            names = sorted(p.stem for p in SHIPPED.glob("*.json"))
            raise ConfigError(
                f"suite {name_or_path!r} is not shipped; valid: {', '.join(names) or 'none'}, or a .json path"
            )
    if not path.is_file():
        raise ConfigError(f"suite file {str(path)!r} does not exist")
    try:
        suite = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"suite file {str(path)!r} is not valid JSON: {e}") from e
    if not isinstance(suite, dict) or not isinstance(suite.get("episodes"), list) or not suite["episodes"]:
        raise ConfigError(f"suite file {str(path)!r} holds no episodes")
    return suite
