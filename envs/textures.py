"""Procedural floor and wall textures for the indoor-robot simulator.

Textures are generated with numpy/OpenCV from a caller-supplied random generator and are
later loaded as PyBullet textures. PyBullet's TinyRenderer samples nearest-neighbour and
*wraps* UV coordinates, so every image here tiles seamlessly: the left edge continues into
the right edge and the top into the bottom. To guarantee that, all noise is made periodic
by filtering white noise in the frequency domain (an FFT treats the image as a torus),
shapes that cross an edge are drawn on a 3x3 canvas and folded back, and straight features
(grout, plank gaps) are laid out on a grid that divides the tile exactly, offset so the
wrap seam falls inside a tile or plank rather than on a joint.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

MATERIALS: tuple[str, ...] = ("carpet", "tiles", "wood", "terrazzo", "vinyl", "concrete")

_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)


@dataclass(frozen=True)
class FloorTexture:
    """A seamless texture tile and the physical size it covers."""

    image: np.ndarray  # uint8, (size, size, 3), RGB
    metres: float  # side length in metres one repeat of `image` covers on the floor
    mean_rgb: tuple[float, float, float]  # mean colour in [0,1], for look-alike chair-leg colours


def _check_rgb(value: Sequence[float], name: str) -> np.ndarray:
    try:
        rgb = np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError):
        rgb = None
    if rgb is None or rgb.shape != (3,) or not np.all(np.isfinite(rgb)) or rgb.min() < 0 or rgb.max() > 1:
        raise ValueError(f"{name} must be 3 floats in [0, 1], got {value!r}")
    return rgb


def _check_size(size: int) -> int:
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not 16 <= size <= 4096:
        raise ValueError(f"size must be an integer in [16, 4096], got {size!r}")
    return int(size)


def _noise(rng: np.random.Generator, size: int, sigma, count: int = 1) -> np.ndarray:
    """Zero-mean, unit-std periodic noise: white noise Gaussian-filtered in the frequency domain.

    `sigma` is the blur radius in pixels, either one value or (sigma_y, sigma_x) for streaks.
    Returns (size, size) for count == 1, else (count, size, size).
    """
    sy, sx = (sigma, sigma) if np.isscalar(sigma) else sigma
    fy = np.fft.fftfreq(size).astype(np.float32)[:, None]
    fx = np.fft.rfftfreq(size).astype(np.float32)[None, :]
    gain = np.exp(-2.0 * np.pi**2 * ((fy * sy) ** 2 + (fx * sx) ** 2))
    white = rng.standard_normal((count, size, size), dtype=np.float32)
    field = np.fft.irfft2(np.fft.rfft2(white) * gain, s=(size, size))
    field -= field.mean(axis=(1, 2), keepdims=True)
    field /= field.std(axis=(1, 2), keepdims=True) + 1e-12
    return field[0] if count == 1 else field


def _fold(canvas: np.ndarray, size: int) -> np.ndarray:
    """Collapse a (3*size, 3*size) canvas onto one torus tile, so shapes drawn across an edge wrap."""
    return canvas.reshape(3, size, 3, size).max(axis=(0, 2))


def _grid_axis(size: int, n: int, line: int):
    """Per-pixel cell index, position within the cell in (0, 1) and joint mask along one axis.

    Cells have integer bounds summing exactly to `size`; the grid is shifted by half a cell
    so that the wrap seam runs through the middle of a cell, never along a joint.
    """
    bounds = np.round(np.arange(n + 1) * size / n).astype(int)
    u = np.arange(size)
    idx = np.searchsorted(bounds, u, side="right") - 1
    start, length = bounds[idx], bounds[idx + 1] - bounds[idx]
    local = (u - start + 0.5) / length
    joint = (u - start) < line
    shift = bounds[1] // 2
    return np.roll(idx, -shift), np.roll(local, -shift), np.roll(joint, -shift)


def _lerp(a, b, t):
    return a + (b - a) * t


def _default_accent(material: str, base: np.ndarray) -> np.ndarray:
    lum = float(base @ _LUMA)
    contrasting = base * 0.5 if lum > 0.5 else base + (1 - base) * 0.5
    if material == "tiles":
        grout_grey = lum * 0.7 if lum > 0.45 else min(1.0, lum + 0.35)
        return np.clip(0.3 * base + 0.7 * grout_grey, 0, 1).astype(np.float32)
    if material in ("carpet", "terrazzo"):
        return contrasting.astype(np.float32)
    return (base * {"wood": 0.62, "vinyl": 0.8, "concrete": 0.6}[material]).astype(np.float32)


def _carpet(rng, size, base, accent, contrast, scale):
    fine, tuft, mottle, broad = (_noise(rng, size, s) for s in (0.5, 1.2, size * 0.05, size * 0.15))
    lum = 1 + contrast * (0.10 * fine + 0.07 * tuft + 0.05 * mottle + 0.03 * broad)
    # Individual fibres are not all the same dye lot; a faint per-channel jitter reads as pile.
    tint = contrast * 0.02 * _noise(rng, size, 0.8, count=3).transpose(1, 2, 0)
    img = base * lum[..., None] + tint
    fleck = (rng.random((size, size), dtype=np.float32) < 0.012) * rng.uniform(0.5, 1.0, (size, size))
    return _lerp(img, accent, (min(contrast, 1.0) * fleck)[..., None]), 1.0 * scale


def _tiles(rng, size, base, accent, contrast, scale):
    tile_m = rng.uniform(0.3, 0.6) * scale
    n = int(np.clip(round(2.0 / tile_m), 1, size // 8))
    metres = n * tile_m
    grout = int(np.clip(round(rng.uniform(0.005, 0.01) * size / metres), 1, 3))
    iy, ly, gy = _grid_axis(size, n, grout)
    ix, lx, gx = _grid_axis(size, n, grout)
    tone = 1 + contrast * 0.03 * rng.standard_normal((n, n))
    tint = contrast * 0.005 * rng.standard_normal((n, n, 3))
    # A faint per-tile gradient mimics tiles laid slightly out of plane catching the light.
    angle = rng.uniform(0, 2 * np.pi, (n, n))
    slope = contrast * rng.uniform(0.02, 0.07, (n, n))
    cell = (iy[:, None], ix[None, :])
    ramp = slope[cell] * ((lx[None, :] - 0.5) * np.cos(angle[cell]) + (ly[:, None] - 0.5) * np.sin(angle[cell]))
    glaze = contrast * (0.015 * _noise(rng, size, 0.6) + 0.02 * _noise(rng, size, size * 0.01))
    surface = base * (tone[cell] + ramp + glaze)[..., None] + tint[cell]
    grout_col = _lerp(base, accent, min(contrast, 1.0)) * (1 + contrast * 0.04 * _noise(rng, size, 0.7))[..., None]
    return np.where((gy[:, None] | gx[None, :])[..., None], grout_col, surface), metres


def _wood(rng, size, base, accent, contrast, scale):
    plank_m = rng.uniform(0.12, 0.2) * scale
    rows = int(np.clip(round(1.8 / plank_m), 1, size // 6))
    metres = rows * plank_m
    pieces = max(1, round(metres / 1.5))
    row, _, gap = _grid_axis(size, rows, 1)
    span = size / pieces
    # Consecutive rows shift their ends by a quarter to three quarters of a plank, as fitters do;
    # ends stay off columns 0 and size-1 so no joint lands on the wrap seam.
    stagger = np.cumsum(rng.uniform(0.25, 0.75, rows)) * span % (span - 3) + 1
    ends = np.round(stagger[:, None] + np.arange(pieces) * span).astype(int)
    x = np.arange(size)
    piece_x = np.stack([(np.searchsorted(e, x, side="right") - 1) % pieces for e in ends])
    joint_x = np.stack([np.isin(x, e) for e in ends])
    pid = row[:, None] * pieces + piece_x[row]
    # Each plank is cut from a different board: sample the shared grain field at a per-piece offset.
    count = rows * pieces
    oy, ox = rng.integers(0, size, count), rng.integers(0, size, count)
    ys = (np.arange(size)[:, None] + oy[pid]) % size
    xs = (x[None, :] + ox[pid]) % size
    streak = _noise(rng, size, (0.6, size * 0.12))[ys, xs]
    band = _noise(rng, size, (size * 0.012, size * 0.25))[ys, xs]
    tone = rng.standard_normal(count)[pid]
    # Variation moves along the base->accent axis in both directions, so the mean stays near base.
    w = contrast * (0.18 * tone + 0.2 * band + 0.2 * streak)
    img = _lerp(base, accent, w[..., None])
    joint = gap[:, None] | joint_x[row]
    return img * (1 - 0.45 * min(contrast, 1.0) * joint)[..., None], metres


def _terrazzo(rng, size, base, accent, contrast, scale):
    lum = 1 + contrast * (0.03 * _noise(rng, size, size * 0.05) + 0.04 * _noise(rng, size, 0.6))
    matrix = base * lum[..., None]
    neutral = np.full(3, 0.9 if float(base @ _LUMA) < 0.5 else 0.15, np.float32)
    colours = np.stack([accent, 0.5 * (accent + neutral), _lerp(base, 1 - neutral, 0.6)])
    palette = colours[rng.choice(3, 256, p=[0.5, 0.3, 0.2])] * rng.uniform(0.85, 1.15, (256, 1))
    palette[0] = 0
    radius = np.clip(size * 0.006 * np.exp(rng.normal(0.0, 0.55, 4096)), 0.5, size * 0.03)
    n = int(np.searchsorted(np.cumsum(np.pi * radius**2), 0.28 * size * size))
    radius = radius[:n]
    centre = rng.uniform(size, 2 * size, (n, 1, 2))
    # Chips are broken stone, so jitter vertex radii to get angular fragments, not discs.
    angle = np.sort(rng.uniform(0, 2 * np.pi, (n, 6)), axis=1)
    rad = radius[:, None] * rng.uniform(0.6, 1.2, (n, 6))
    pts = np.round((centre + rad[..., None] * np.stack([np.cos(angle), np.sin(angle)], -1)) * 4).astype(np.int32)
    labels = 1 + np.arange(n) % 255
    canvas = np.zeros((3 * size, 3 * size), np.uint8)
    for poly, label in zip(pts, labels):
        cv2.fillConvexPoly(canvas, poly, int(label), lineType=cv2.LINE_8, shift=2)
    chip = _fold(canvas, size)
    img = np.where((chip > 0)[..., None], _lerp(matrix, palette[chip], min(contrast, 1.0)), matrix)
    return img, 1.0 * scale


def _vinyl(rng, size, base, accent, contrast, scale):
    lum = 1 + contrast * (
        0.025 * _noise(rng, size, size * 0.1) + 0.012 * _noise(rng, size, size * 0.02) + 0.006 * _noise(rng, size, 0.6)
    )
    img = base * lum[..., None]
    if rng.random() < 0.6:
        # Sheet vinyl comes in ~2 m rolls, so at most one welded seam per repeat, mid-tile.
        img[:, size // 2] = _lerp(img[:, size // 2], accent, 0.5 * min(contrast, 1.0))
    return img, 2.0 * scale


def _concrete(rng, size, base, accent, contrast, scale):
    cloud, mottle, grain, pore = (_noise(rng, size, s) for s in (size * 0.08, size * 0.02, 0.6, 1.5))
    lum = 1 + contrast * (0.06 * cloud + 0.035 * mottle + 0.03 * grain + 0.02 * pore)
    tint = contrast * 0.004 * _noise(rng, size, size * 0.06, count=3).transpose(1, 2, 0)
    # Polishing exposes a little aggregate: sparse lighter and darker specks.
    speck = (rng.random((size, size), dtype=np.float32) < 0.006) * rng.uniform(-0.12, 0.12, (size, size))
    img = base * (lum + contrast * speck)[..., None] + tint
    canvas = np.zeros((3 * size, 3 * size), np.uint8)
    for _ in range(int(rng.integers(1, 4))):
        steps = int(rng.integers(size // 10, size // 3))
        heading = rng.uniform(0, 2 * np.pi) + np.cumsum(rng.normal(0, 0.35, steps))
        walk = rng.uniform(size, 2 * size, 2) + np.cumsum(2 * np.stack([np.cos(heading), np.sin(heading)], -1), 0)
        cv2.polylines(canvas, [np.round(walk).astype(np.int32)], False, int(rng.integers(90, 200)), 1)
    crack = _fold(canvas, size).astype(np.float32) / 255 * 0.5
    crack[size // 2, :] = np.maximum(crack[size // 2, :], 0.4 * (rng.random() < 0.7))
    crack[:, size // 2] = np.maximum(crack[:, size // 2], 0.4 * (rng.random() < 0.5))
    return _lerp(img, accent, (min(contrast, 1.0) * crack)[..., None]), 2.5 * scale


_BUILDERS = {
    "carpet": _carpet,
    "tiles": _tiles,
    "wood": _wood,
    "terrazzo": _terrazzo,
    "vinyl": _vinyl,
    "concrete": _concrete,
}


def _finish(img: np.ndarray, metres: float) -> FloorTexture:
    image = np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)
    mean = image.reshape(-1, 3).mean(axis=0) / 255
    return FloorTexture(image=image, metres=float(metres), mean_rgb=tuple(float(v) for v in mean))


def floor_texture(
    material: str,
    base_rgb: Sequence[float],
    rng: np.random.Generator,
    *,
    size: int = 256,
    contrast: float = 1.0,
    scale: float = 1.0,
    accent_rgb: Sequence[float] | None = None,
) -> FloorTexture:
    """Generate a seamless floor texture of one of `MATERIALS`.

    `base_rgb` is the main colour and `accent_rgb` the secondary one (grout, chips, flecks,
    dark wood tone; derived from the base when omitted), both 3 floats in [0, 1].
    `contrast` in [0, 3] scales the pattern's variation (0 gives a flat colour) and `scale`
    in (0, 4] multiplies the physical size of the pattern features. All randomness comes
    from `rng`, so the same seed yields a byte-identical image.
    """
    if material not in _BUILDERS:
        raise ValueError(f"unknown floor material {material!r}; expected one of {', '.join(MATERIALS)}")
    base = _check_rgb(base_rgb, "base_rgb")
    accent = _default_accent(material, base) if accent_rgb is None else _check_rgb(accent_rgb, "accent_rgb")
    size = _check_size(size)
    if not 0 <= contrast <= 3:
        raise ValueError(f"contrast must be in [0, 3], got {contrast!r}")
    if not 0 < scale <= 4:
        raise ValueError(f"scale must be in (0, 4], got {scale!r}")
    img, metres = _BUILDERS[material](rng, size, base, accent, float(contrast), float(scale))
    return _finish(img, metres)


def wall_texture(
    base_rgb: Sequence[float], rng: np.random.Generator, *, size: int = 64, contrast: float = 1.0
) -> FloorTexture:
    """Subtle painted-wall texture (nearly flat paint with faint low-frequency variation); repeat ~1 m."""
    base = _check_rgb(base_rgb, "base_rgb")
    size = _check_size(size)
    if not 0 <= contrast <= 3:
        raise ValueError(f"contrast must be in [0, 3], got {contrast!r}")
    lum = 1 + contrast * (0.015 * _noise(rng, size, size * 0.15) + 0.006 * _noise(rng, size, 0.6))
    return _finish(base * lum[..., None], 1.0)
