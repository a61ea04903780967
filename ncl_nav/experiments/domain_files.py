"""Domain files as a user writes them: list the built-ins, validate files, show a resolved domain.

``ncl-nav domains validate FILE...`` reads each file as every command would (the schema of
:mod:`envs.domains`), then builds a building of it for each seed, so a file that parses but
makes buildings no robot can use is caught before a long run starts. ``ncl-nav domains show``
prints a domain with everything resolved (``extends``, defaults) in the file schema, and can draw
the plan of one of its buildings.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from envs.config import ConfigError, check_bounds


@dataclass(frozen=True, kw_only=True)
class DomainValidateRun:
    """``ncl-nav domains validate``: check domain files (.toml/.json) as every command reads them,
    and build a building of each for every seed to check it can be furnished and driven; one line
    per file, and exit status 2 if any is invalid."""

    # The command line needs at least one file; from Python, no files is an empty result.
    files: tuple[str, ...] = field(
        default=(), metadata={"positional": True, "nargs": "+", "help": "domain files (.toml or .json)"}
    )
    seeds: tuple[int, ...] = field(
        default=(0,),
        metadata={"nonempty": True, "items": {"min": 0}, "help": "building seeds to build, comma-separated"},
    )

    def __post_init__(self):
        check_bounds(self)


@dataclass(frozen=True, kw_only=True)
class DomainShowRun:
    """``ncl-nav domains show``: print a domain's parameters with ``extends`` and the defaults
    resolved, in the domain-file schema (valid TOML); ``--out`` also draws the plan of one of its
    buildings."""

    spec: str = field(
        default="all",
        metadata={"positional": True, "help": "a domain file, a built-in name, or any domain spec (a group: each)"},
    )
    out: str | None = field(default=None, metadata={"help": "also draw a building's plan to this .png"})
    seed: int = field(default=0, metadata={"min": 0, "help": "the building drawn with --out"})

    def __post_init__(self):
        check_bounds(self)
        if self.out is not None and Path(self.out).suffix.lower() != ".png":
            raise ConfigError(f"out = {self.out!r} must be a .png file")


def list_domains() -> dict:
    """The built-in domains by group, with one text line each."""
    from envs.domains import GROUPS, builtin_domain

    lines = [
        f"{name:<10} {group:<5} {builtin_domain(name).description}"
        for group in ("base", "novel")
        for name in GROUPS[group]
    ]
    return {"command": "domains", "groups": {k: list(v) for k, v in GROUPS.items()}, "lines": lines}


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _span(r: tuple[float, float]) -> str:
    return f"{r[0]:g}" if r[0] == r[1] else f"{r[0]:g}-{r[1]:g}"


def building_check(domain, seed: int) -> dict:
    """Build ``domain``'s building ``seed`` and measure what the robot gets of it: rooms, objects,
    the share of the floor it can reach (a disc of the passage radius furniture placement keeps
    open) and the rooms that share holds. No floor to reach at all is a :class:`ConfigError`."""
    from envs.building import generate_building
    from envs.furnish import PASSAGE_RADIUS

    b = generate_building(domain, seed)
    grid = b.grid
    reach = grid.free_space(PASSAGE_RADIUS)
    passable = grid.clearance() > PASSAGE_RADIUS
    rooms = b.plan.rooms
    reached = 0
    for room in rooms:
        (r0, c0), (r1, c1) = (
            grid.world_to_cell(room.rect.x0, room.rect.y0),
            grid.world_to_cell(room.rect.x1, room.rect.y1),
        )
        reached += bool(reach[r0 : r1 + 1, c0 : c1 + 1].any())
    if not reach.any():
        raise ConfigError(
            f"seed {seed}: the robot can reach no floor (it needs {2 * PASSAGE_RADIUS:.2f} m of clearance); "
            "widen layout.door_width and layout.corridor_width or lower furniture.density"
        )
    return {
        "seed": seed,
        "rooms": len(rooms),
        "rooms_reached": reached,
        "objects": len(b.objects),
        "reachable_fraction": float(reach.sum() / max(int(passable.sum()), 1)),
        "reachable_m2": float(reach.sum() * grid.resolution**2),
    }


def _summary(domain, checks: list[dict]) -> str:
    """One line: the domain's layout and, per seed, what the robot gets of its building."""
    from envs.furnish import PASSAGE_RADIUS

    L, F = domain.layout, domain.furniture
    head = f"{domain.name} ({L.style}, {_span(L.width)} x {_span(L.depth)} m, furniture {_span(F.density)} per 10 m²)"
    seeds = []
    for c in checks:
        if c["rooms_reached"] == c["rooms"] and c["reachable_fraction"] > 0.9:
            rooms = f"{_count(c['rooms'], 'room')}, all reached"
        else:
            share = f"{100 * c['reachable_fraction']:.0f}% of the open floor"
            rooms = (
                f"{_count(c['rooms'], 'room')}, {c['rooms_reached']} reached ({share}: doors or gaps under "
                f"{2 * PASSAGE_RADIUS:.2f} m cut off the rest)"
            )
        seeds.append(f"seed {c['seed']}: {rooms}, {_count(c['objects'], 'object')}")
    return "; ".join([head, *seeds])


def validate_domain_files(run: DomainValidateRun) -> dict:
    """Each of ``run.files`` read (:func:`envs.domains.load_domain_file`) and built for each of
    ``run.seeds`` (:func:`building_check`): one result per file, ``ok`` or the one-line ``error``,
    and a text line each. ``invalid`` counts the bad files; nothing is raised for them."""
    from envs.domains import load_domain_file

    results, lines = [], []
    for file in run.files:
        try:
            domain = load_domain_file(file)
            checks = [building_check(domain, s) for s in run.seeds]
        except (ConfigError, OSError) as exc:
            message = str(exc)
            if file not in message:
                message = f"{file}: {message}"
            results.append({"file": file, "ok": False, "error": message})
            lines.append(f"INVALID {message}")
            continue
        results.append({"file": file, "ok": True, "domain": domain.name, "buildings": checks})
        lines.append(f"OK      {file}: {_summary(domain, checks)}")
    invalid = sum(not r["ok"] for r in results)
    return {"command": "domains validate", "files": results, "invalid": invalid, "lines": lines}


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML form for {v!r}")  # the domain schema holds no other types


def _toml_key(k: str) -> str:
    return k if _BARE_KEY.match(k) else json.dumps(k)


def domain_toml(domain) -> list[str]:
    """``domain`` in the domain-file schema, as TOML lines that read back to the same domain (its
    ``source`` as a comment; unset optional keys left out)."""
    data = domain.to_dict()
    source = data.pop("source")
    lines = [f"# {domain.name}: {'built-in' if source == 'builtin' else source}, extends and defaults resolved"]
    sections = {k: v for k, v in data.items() if isinstance(v, dict)}
    for k, v in data.items():
        if k not in sections:
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for name, table in sections.items():
        lines += ["", f"[{name}]"]
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items() if v is not None]
    return lines


def plan_image(building, size: int = 1200) -> np.ndarray:
    """A top-down RGB image of a building's planning grid, y up, its longer side up to ``size``
    pixels in whole pixels per cell: walls and furniture light, the floor the robot can reach
    green, floor it cannot reach dark."""
    import cv2

    from envs.furnish import PASSAGE_RADIUS

    grid = building.grid
    reach = grid.free_space(PASSAGE_RADIUS)
    img = np.full((*grid.occupied.shape, 3), 40, dtype=np.uint8)
    img[reach] = (60, 140, 80)
    img[grid.occupied] = (200, 200, 200)
    img = img[::-1]  # rows grow with y; images grow downwards
    scale = max(1, size // max(img.shape[:2]))
    return cv2.resize(img, (img.shape[1] * scale, img.shape[0] * scale), interpolation=cv2.INTER_NEAREST)


def show_domains(run: DomainShowRun) -> dict:
    """The domains ``run.spec`` names, resolved, as TOML lines (:func:`domain_toml`) and dicts;
    with ``run.out``, the plan of building ``run.seed`` of the one domain drawn there."""
    import cv2

    from envs.building import generate_building
    from envs.domains import resolve_domains

    domains = resolve_domains(run.spec)
    if run.out is not None and len(domains) != 1:
        raise ConfigError(
            f"--out draws one domain; {run.spec!r} names {len(domains)} ({', '.join(d.name for d in domains)})"
        )
    lines: list[str] = []
    for d in domains:
        lines += ([""] if lines else []) + domain_toml(d)
    summary = {"command": "domains show", "domains": [d.to_dict() for d in domains], "lines": lines}
    if run.out is not None:
        b = generate_building(domains[0], run.seed)
        out = Path(run.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        img = plan_image(b)
        if not cv2.imwrite(str(out), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write {out}; use a .png path in a writable directory")
        summary["out"] = str(out)
        lines.append(
            f"# wrote {out}: building {run.seed} of {domains[0].name}, {b.plan.width:.1f} x {b.plan.depth:.1f} m, "
            f"{_count(len(b.plan.rooms), 'room')}, {_count(len(b.objects), 'object')} "
            "(green: floor the robot can reach)"
        )
    return summary
