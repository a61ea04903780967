"""The benchmark's statistics: per-episode records → figures with 95 % intervals.

* success rate, collision rate (episodes with ≥ 1 contact), chair-leg collision rate —
  proportions, with 95 % **Wilson** score intervals;
* SPL and shield interventions per episode — means, with 95 % Student-t intervals;
* collisions per 100 m driven — a rate, with the Poisson score (Wilson-style) interval.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion k/n (``(0, 1)`` for n = 0)."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (0.0 if k == 0 else max(0.0, centre - half)), (1.0 if k == n else min(1.0, centre + half))


def poisson_score(k: int, exposure: float, z: float = Z95) -> tuple[float, float]:
    """95 % score interval of a Poisson rate k / exposure (the Wilson construction for counts)."""
    if exposure <= 0:
        return 0.0, float("inf")
    a = k + z * z / 2
    half = z * math.sqrt(k + z * z / 4)
    return max(0.0, (a - half) / exposure), (a + half) / exposure


def mean_interval(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean and 95 % Student-t interval."""
    v = np.asarray(values, float)
    if len(v) == 0:
        return float("nan"), float("nan"), float("nan")
    m = float(v.mean())
    if len(v) < 2:
        return m, m, m
    from math import sqrt

    t = _t95(len(v) - 1)
    half = t * float(v.std(ddof=1)) / sqrt(len(v))
    return m, m - half, m + half


def _t95(dof: int) -> float:
    table = {
        1: 12.706,
        2: 4.303,
        3: 3.182,
        4: 2.776,
        5: 2.571,
        6: 2.447,
        7: 2.365,
        8: 2.306,
        9: 2.262,
        10: 2.228,
        15: 2.131,
        20: 2.086,
        30: 2.042,
        60: 2.000,
        120: 1.980,
    }
    for d in sorted(table):
        if dof <= d:
            return table[d]
    return Z95


def spl(success: bool, shortest: float, path: float) -> float:
    """Success weighted by path length (Anderson et al. 2018) of one episode."""
    if shortest <= 0:
        raise ValueError(f"shortest path length must be positive, got {shortest}")
    return float(success) * shortest / max(path, shortest)


def summarise(records: Sequence[dict]) -> dict:
    """The benchmark's figures (percentages for rates) with 95 % intervals."""
    n = len(records)

    def prop(key):
        k = sum(bool(r[key]) for r in records)
        lo, hi = wilson(k, n)
        return {"value": 100 * k / n if n else float("nan"), "low": 100 * lo, "high": 100 * hi, "count": k}

    dist = sum(r["path_length"] for r in records)
    k = sum(r["collision"] for r in records)
    lo, hi = poisson_score(k, dist / 100.0)
    s_m, s_lo, s_hi = mean_interval([r["spl"] for r in records])
    i_m, i_lo, i_hi = mean_interval([r["interventions"] for r in records])
    s_lo, s_hi, i_lo = max(0.0, s_lo), min(1.0, s_hi), max(0.0, i_lo)  # the t interval, clipped to the range
    steps = sum(r["steps"] for r in records)
    return {
        "episodes": n,
        "success": prop("success"),
        "collision": prop("collision"),
        "chair_leg_collision": prop("chair_leg_collision"),
        "spl": {"value": s_m, "low": s_lo, "high": s_hi},
        "collisions_per_100m": {
            "value": 100 * k / dist if dist else float("nan"),
            "low": lo,
            "high": hi,
            "metres": dist,
        },
        "interventions_per_episode": {"value": i_m, "low": i_lo, "high": i_hi},
        "steps_per_second": steps / max(1e-9, sum(r["seconds"] for r in records)),
    }
