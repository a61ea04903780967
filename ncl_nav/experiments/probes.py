"""Small work-item functions that exercise the execution layer (:mod:`ncl_nav.experiments.execution`)
from its tests and from ``benchmarks/bench_execution.py``: importable on every worker of a pool or
a Ray cluster, which a test module is not."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np


def seeded_draws(seed: int, n: int) -> list[float]:
    """``n`` draws of a generator seeded from the item's own key (never a shared one)."""
    return np.random.default_rng(seed).random(n).round(12).tolist()


def scaled_draws(shared: dict, seed: int, n: int) -> list[float]:
    """:func:`seeded_draws` scaled by the sweep's shared input ``shared["scale"]``."""
    return [shared["scale"] * x for x in seeded_draws(seed, n)]


def fail_on(seed: int, bad: int) -> int:
    """Raise for ``seed == bad`` (a failing item among good ones)."""
    if seed == bad:
        raise ValueError(f"item {seed} fails on purpose")
    return seed * seed


def bad_input(seed: int) -> int:
    """Reject the item's input as the project's code does: a one-line ConfigError."""
    from envs.config import ConfigError

    raise ConfigError(f"seed = {seed} is not a seed this probe takes")


def die_once(seed: int, marker: str) -> int:
    """Kill this worker process the first time it runs (``marker`` does not exist yet), as a node
    lost mid-item would; succeed on the retry."""
    path = Path(marker)
    if not path.exists():
        path.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return seed + 1000


def square_after(seed: int, marker: str, timeout: float = 120.0) -> int:
    """``seed * seed`` once ``marker`` exists (waiting at most ``timeout`` s): an item that cannot
    finish before another item has reached a point, whatever order the workers started in."""
    path, deadline = Path(marker), time.monotonic() + timeout
    while not path.exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{marker} did not appear within {timeout:.0f} s")
        time.sleep(0.01)
    return seed * seed


def count_calls(seed: int, folder: str) -> int:
    """Leave a file per call in ``folder`` (to count how often an item really ran)."""
    Path(folder, f"{seed}-{os.getpid()}-{len(list(Path(folder).iterdir()))}").write_text("")
    return seed
