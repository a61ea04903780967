"""Randomised domains: building distributions drawn from wide ranges, for training that carries.

A policy trained on the four base domains learns their look and their clutter; on a building
style it never saw (a dim library, a dense clinic) it freezes or hits walls even with perfect
perception. Domain randomisation trains on many domains instead, each drawn from ranges that
span the built-ins and go beyond them: layout style and size, furniture mix and density,
lighting from dim to sunlit, floor and wall appearance, and the lidar mount's misregistration.

``randomized`` (or ``randomized:N`` or ``randomized:N:SEED``) is accepted wherever a domain spec
is (:func:`envs.domains.resolve_domains`, which builds them with
:func:`envs.domains.randomized_domains`): N domains (default :data:`DEFAULT_COUNT`) named
``rand<SEED>-<i>``, the same for the same N and SEED. Each is an ordinary ``Domain``; write one
out with ``Domain.to_dict`` to see or edit it as a file. This module draws the documents only,
and sits below :mod:`envs.domains` (which passes it the schema's names).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.config import ConfigError, check_bounds

DEFAULT_COUNT = 32
#: Furniture with thin legs; every draw has one to four of these and one to four other kinds.
LEGGED = frozenset({"desk_set", "dining_set", "chair", "stool", "table"})


@dataclass(frozen=True)
class RandomizationRanges:
    """The ranges randomised domains are drawn from (metres, [0, 1] light units, degrees)."""

    width: tuple[float, float] = (10.0, 30.0)  # building's short/long outer side, drawn low end
    size_spread: tuple[float, float] = (2.0, 8.0)  # high end of a range = low end + this
    room_size: tuple[float, float] = (3.0, 8.0)
    density: tuple[float, float] = (0.2, 1.8)  # furniture groups per 10 m², low end
    ambient: tuple[float, float] = (0.25, 0.8)
    brightness: tuple[float, float] = (0.55, 1.35)
    room_variation: tuple[float, float] = (0.1, 0.55)
    lidar_yaw_deg: tuple[float, float] = (0.0, 20.0)  # half-width of the per-building yaw range
    match_floor: tuple[float, float] = (0.0, 0.5)  # walls (and legs) taking the floor's colour

    def __post_init__(self):
        check_bounds(self)  # pairs of finite numbers


RANGES = RandomizationRanges()


def _span(rng, low: tuple[float, float], spread: tuple[float, float], hi_cap: float) -> list[float]:
    a = float(rng.uniform(*low))
    return [round(a, 2), round(min(hi_cap, a + float(rng.uniform(*spread))), 2)]


def _colors(rng, n_max: int, lo: float, hi: float, grey: float = 0.7) -> list[list[float]]:
    """1..n_max colours; with chance ``grey`` near-neutral (as most indoor surfaces are)."""
    out = []
    for _ in range(int(rng.integers(1, n_max + 1))):
        base = float(rng.uniform(lo, hi))
        spread = 0.04 if rng.random() < grey else 0.2
        out.append([round(float(np.clip(base + rng.uniform(-spread, spread), 0.0, 1.0)), 3) for _ in range(3)])
    return out


def _weights(rng, names: tuple[str, ...], k_min: int, k_max: int) -> dict[str, float]:
    chosen = rng.choice(len(names), size=int(rng.integers(k_min, k_max + 1)), replace=False)
    return {names[i]: round(float(rng.uniform(0.3, 3.0)), 2) for i in sorted(chosen)}


def sample_domain_document(
    seed: int,
    index: int,
    styles: tuple[str, ...],
    kinds: tuple[str, ...],
    materials: tuple[str, ...],
    ranges: RandomizationRanges = RANGES,
) -> dict:
    """The domain file (as a dict) of randomised domain ``index`` of ``seed``; ``styles``,
    ``kinds`` and ``materials`` are the schema's layout styles, furniture kinds and floor
    materials."""
    rng = np.random.default_rng([seed, index, 0x5EED])
    style = styles[int(rng.integers(len(styles)))]
    room = _span(rng, ranges.room_size, (1.0, 3.5), 30.0)
    door = [round(float(rng.uniform(1.3, 1.6)), 2), round(float(rng.uniform(1.7, 2.6)), 2)]
    door[1] = min(door[1], room[0] - 0.7)
    door[0] = min(door[0], door[1])
    corridor = [round(float(rng.uniform(1.5, 2.2)), 2), round(float(rng.uniform(2.3, 3.2)), 2)]
    # A corridor building needs side rooms on both sides of its corridor.
    small = 2 * room[0] + corridor[1] + 2.0 if style == "corridor" else 0.0
    width = _span(rng, (max(ranges.width[0], small), max(ranges.width[1], small)), ranges.size_spread, 60.0)
    depth = _span(rng, (max(ranges.width[0], small), max(ranges.width[0], small) + 8.0), ranges.size_spread, 60.0)
    ambient_lo = float(rng.uniform(*ranges.ambient))
    bright_lo = float(rng.uniform(*ranges.brightness))
    yaw = float(rng.uniform(*ranges.lidar_yaw_deg))
    legged = tuple(k for k in kinds if k in LEGGED)
    mix = _weights(rng, legged, 1, 4) | _weights(rng, tuple(k for k in kinds if k not in LEGGED), 1, 4)
    leg_dark = float(rng.random()) < 0.5
    return {
        "name": f"rand{seed}-{index}",
        "description": f"randomised domain {index} of seed {seed} ({style})",
        "layout": {
            "style": style,
            "width": width,
            "depth": depth,
            "room_size": room,
            "corridor_width": corridor,
            "door_width": door,
            "wall_height": [2.4, round(float(rng.uniform(2.5, 3.6)), 2)],
            "open_fraction": round(float(rng.uniform(0.0, 0.45)), 2),
            "pillars": bool(style == "hall" and rng.random() < 0.5),
        },
        "floor": {
            "materials": _weights(rng, materials, 1, 3),
            "colors": _colors(rng, 3, 0.2, 0.85),
            "color_jitter": round(float(rng.uniform(0.02, 0.1)), 3),
            "contrast": _span(rng, (0.2, 0.9), (0.3, 0.8), 3.0),
            "scale": _span(rng, (0.6, 1.2), (0.2, 0.6), 4.0),
            "per_room": round(float(rng.uniform(0.0, 0.6)), 2),
        },
        "walls": {
            "colors": _colors(rng, 3, 0.45, 0.95),
            "match_floor": round(float(rng.uniform(*ranges.match_floor)), 2),
        },
        "lighting": {
            "ambient": [round(ambient_lo, 2), round(min(1.0, ambient_lo + float(rng.uniform(0.1, 0.3))), 2)],
            "diffuse": _span(rng, (0.25, 0.55), (0.1, 0.3), 1.0),
            "specular": [0.0, round(float(rng.uniform(0.0, 0.25)), 2)],
            "elevation_deg": _span(rng, (30.0, 70.0), (5.0, 20.0), 90.0),
            "brightness": [round(bright_lo, 2), round(min(2.0, bright_lo + float(rng.uniform(0.1, 0.4))), 2)],
            "room_variation": round(float(rng.uniform(*ranges.room_variation)), 2),
            "shadows": round(float(rng.uniform(0.0, 0.7)), 2),
            "tint": round(float(rng.uniform(0.0, 0.15)), 3),
        },
        "furniture": {
            "mix": {k: mix[k] for k in kinds if k in mix},
            "density": _span(rng, ranges.density, (0.2, 0.7), 5.0),
            "arrangement": "rows" if rng.random() < 0.3 else "scatter",
            "leg_colors": _colors(rng, 3, 0.08, 0.35) if leg_dark else _colors(rng, 3, 0.5, 0.85),
            "leg_match_floor": round(float(rng.uniform(*ranges.match_floor)), 2),
            "leg_radius": [round(float(rng.uniform(0.008, 0.012)), 4), round(float(rng.uniform(0.013, 0.025)), 4)],
            "body_colors": _colors(rng, 3, 0.1, 0.85, grey=0.4),
        },
        "lidar": {
            "yaw_offset_deg": [round(-yaw, 2), round(yaw, 2)],
            "offset_m": round(float(rng.uniform(0.0, 0.06)), 3),
        },
    }


def parse_token(token: str) -> tuple[int, int] | None:
    """(count, seed) of a ``randomized[:N[:SEED]]`` token, None for any other token."""
    head, *rest = token.split(":")
    if head != "randomized":
        return None
    try:
        if len(rest) > 2:
            raise ValueError
        count = int(rest[0]) if rest else DEFAULT_COUNT
        seed = int(rest[1]) if len(rest) > 1 else 0
        if count < 1 or seed < 0:
            raise ValueError
    except ValueError:
        raise ConfigError(
            f"bad randomised-domain spec {token!r}; valid: randomized, randomized:N or randomized:N:SEED "
            "(N >= 1 domains, SEED >= 0)"
        ) from None
    return count, seed
