"""Tiny model configurations and synthetic episodes shared by the ncl tests (imported by name:
pytest puts this directory on sys.path)."""

from __future__ import annotations

import numpy as np

# The encoder at toy scale (any method), and each head's options at toy scale (by head name).
TINY = dict(width=32, height=24, channels=8, depth_dim=8, row_dim=4, heads=2, num_beams=360)
TINY_HEADS = {"prototype": dict(grid=2, hidden=8), "bam": dict(hidden=8)}


def tiny_changes(method: str) -> dict:
    """build_model options of ``method`` at toy scale: TINY plus its head's TINY_HEADS entry."""
    from ncl.models import get_method

    return {**TINY, **TINY_HEADS.get(get_method(method).config().head, {})}


def tiny_model(method: str, **changes):
    """A freshly initialised ``method`` at toy scale (seed the RNG first for a fixed init)."""
    from ncl.models import build_model

    return build_model(method, **{**tiny_changes(method), **changes})


def easy_frames(n: int, seed: int = 0, width: int = 32, height: int = 24):
    """Synthetic frames: a grey-green floor below a random horizon, a reddish wall above,
    a dark box on the floor; the scan sees the box in front. Freespace = floor pixels."""
    rng = np.random.default_rng(seed)
    rgb = np.zeros((n, height, width, 3), np.uint8)
    mask = np.zeros((n, height, width), np.uint8)
    scan = np.full((n, 360), 4.0, np.float32)
    for i in range(n):
        horizon = int(rng.integers(height // 3, height // 2))
        rgb[i, :horizon] = (170, 60, 50)
        rgb[i, horizon:] = (90, 140, 90)
        mask[i, horizon:] = 1
        x0 = int(rng.integers(0, width - 8))
        y0 = int(rng.integers(horizon + 1, height - 4))
        rgb[i, y0:, x0 : x0 + 6] = (30, 30, 30)
        mask[i, y0:, x0 : x0 + 6] = 0
        rgb[i] = np.clip(rgb[i].astype(int) + rng.integers(-12, 12, rgb[i].shape), 0, 255)
        scan[i, :40] = 1.0 + rng.random(40)
    return rgb, scan, mask
