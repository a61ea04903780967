"""Drawing helpers for previews and env renders: label overlays and lidar polar plots.

Pure numpy/OpenCV on arrays; no simulator. The polar plot marks the camera's horizontal
field of view, like the paper's qualitative figure, so a reader can see which beams fall
inside the image.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from envs import semantics as sem
from envs.config import ConfigError


def label_overlay(rgb: np.ndarray, labels: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    """Blend the class palette over ``rgb``; freespace stays green, thin legs stay vivid. Pixels of no
    class (255: not labelled, as recorded data holds) show the image as it is."""
    known = labels < len(sem.PALETTE)
    colors = sem.PALETTE[np.where(known, labels, 0)].astype(np.float32)
    out = (1 - alpha) * rgb.astype(np.float32) + alpha * colors
    out[~known] = rgb[~known]
    thin = np.isin(labels, sem.THIN_CLASSES)
    out[thin] = colors[thin]  # legs are 1-2 px: blending would hide them
    return out.astype(np.uint8)


def polar_plot(
    scan: np.ndarray,
    scan_class: np.ndarray | None,
    max_range: float,
    hfov_deg: float,
    size: int = 240,
    background: int = 24,
) -> np.ndarray:
    """Top-down plot of a scan (robot at the centre, forward = up) with the camera FOV wedge."""
    img = np.full((size, size, 3), background, dtype=np.uint8)
    c = size // 2
    scale = (size / 2 - 4) / max_range
    for r in range(1, int(max_range) + 1):
        cv2.circle(img, (c, c), int(r * scale), (60, 60, 60), 1, cv2.LINE_AA)
    half = math.radians(hfov_deg) / 2
    for a in (-half, half):  # beam angle a is CCW from forward; image up is forward
        end = (int(c - math.sin(a) * max_range * scale), int(c - math.cos(a) * max_range * scale))
        cv2.line(img, (c, c), end, (200, 200, 80), 1, cv2.LINE_AA)
    n = scan.shape[0]
    angles = np.arange(n) * (2 * math.pi / n)
    px = (c - np.sin(angles) * scan * scale).astype(int)
    py = (c - np.cos(angles) * scan * scale).astype(int)
    hit = scan < max_range - 1e-3
    colors = sem.PALETTE[scan_class] if scan_class is not None else np.full((n, 3), 255, np.uint8)
    for x, y, h, col in zip(px, py, hit, colors):
        if h:
            cv2.circle(img, (int(x), int(y)), 1, tuple(int(v) for v in col), -1)
    cv2.rectangle(img, (c - 4, c - 5), (c + 4, c + 5), (250, 190, 212), -1)
    return img


def caption(img: np.ndarray, text: str) -> np.ndarray:
    """Write ``text`` in the top-left corner (in place) and return the image."""
    cv2.putText(img, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def preview_row(
    rgb: np.ndarray,
    labels: np.ndarray,
    scan: np.ndarray,
    scan_class: np.ndarray,
    max_range: float,
    hfov_deg: float,
    height: int = 240,
    title: str = "",
) -> np.ndarray:
    """RGB | label overlay | lidar polar plot, each ``height`` pixels tall."""
    scale = height / rgb.shape[0]
    size = (int(round(rgb.shape[1] * scale)), height)
    a = cv2.resize(rgb, size, interpolation=cv2.INTER_NEAREST)
    b = cv2.resize(label_overlay(rgb, labels), size, interpolation=cv2.INTER_NEAREST)
    c = polar_plot(scan, scan_class, max_range, hfov_deg, size=height)
    if title:
        caption(a, title)
    sep = np.full((height, 4, 3), 255, dtype=np.uint8)
    return np.hstack([a, sep, b, sep, c])


def preview_dataset(root, out, rows: int = 6, height: int = 240) -> dict:
    """Write a PNG grid of ``rows`` frames spread over the dataset's shards; returns a summary.

    Frames are picked deterministically: shards taken one domain at a time in turn (so
    every domain shows), and within a shard the frame with the most chair-leg pixels, then
    evenly spaced ones.
    """
    import itertools
    from pathlib import Path

    from envs.shards import load_manifest, read_shard

    if rows < 1:
        raise ConfigError(f"rows = {rows} must be at least 1")
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise ConfigError(f"--out {out} must be a .png file")
    root = Path(root)
    manifest = load_manifest(root)
    cfg = manifest["config"]
    shards = manifest["shards"]
    by_domain: dict[str, list[int]] = {}
    for i, s in enumerate(shards):
        by_domain.setdefault(s["domain"], []).append(i)
    order = [i for group in itertools.zip_longest(*by_domain.values()) for i in group if i is not None]
    picks: dict[int, list[int]] = {}
    for k in range(rows):
        picks.setdefault(order[k % len(order)], []).append(k // len(order))
    lines = []
    for s, ranks in picks.items():
        arrays, meta = read_shard(root / shards[s]["file"], ("rgb", "labels", "scan", "scan_class"))
        legs = (arrays["labels"] == sem.CHAIR_LEG).sum(axis=(1, 2))
        n = len(legs)
        order = [int(np.argmax(legs))] + [int(i) for i in np.linspace(0, n - 1, max(len(ranks), 2)).astype(int)]
        for rank in ranks:
            i = order[min(rank, len(order) - 1)]
            title = f"{meta['domain']} b{meta['building']} #{i}"
            lines.append(
                preview_row(
                    arrays["rgb"][i],
                    arrays["labels"][i],
                    arrays["scan"][i],
                    arrays["scan_class"][i],
                    cfg["lidar"]["max_range"],
                    cfg["camera"]["hfov_deg"],
                    height,
                    title,
                )
            )
    grid = np.vstack([np.vstack([ln, np.full((4, ln.shape[1], 3), 255, np.uint8)]) for ln in lines])
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {out}; use a .png path in a writable directory")
    return {"out": str(out), "rows": len(lines), "size": [int(grid.shape[1]), int(grid.shape[0])]}


def topdown_map(
    occupied: np.ndarray,
    resolution: float,
    origin,
    pose,
    goal,
    trail=(),
    size: int = 240,
    footprint: tuple[float, float] = (0.7, 0.58),
) -> np.ndarray:
    """Top-down view of the floor (obstacles light, floor dark) with the robot's footprint,
    the goal and the travelled trail, scaled to ``size`` pixels on the longer side."""
    h, w = occupied.shape
    scale = size / max(h, w)
    img = np.full((h, w, 3), 30, dtype=np.uint8)
    img[occupied] = (170, 170, 170)
    img = cv2.resize(img, (int(w * scale), int(h * scale)), interpolation=cv2.INTER_NEAREST)

    def px(x, y):  # world -> image (y up)
        return (int((x - origin[0]) / resolution * scale), int(img.shape[0] - (y - origin[1]) / resolution * scale))

    if len(trail) > 1:
        cv2.polylines(img, [np.array([px(x, y) for x, y in trail], np.int32)], False, (80, 160, 255), 1, cv2.LINE_AA)
    cv2.circle(img, px(*goal), max(3, int(0.25 / resolution * scale)), (60, 220, 60), -1, cv2.LINE_AA)
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = footprint[0] / 2, footprint[1] / 2
    corners = [(x + c * a - s * b, y + s * a + c * b) for a, b in ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))]
    cv2.fillConvexPoly(img, np.array([px(*p) for p in corners], np.int32), (250, 190, 212), cv2.LINE_AA)
    cv2.line(img, px(x, y), px(x + c * hl * 1.6, y + s * hl * 1.6), (255, 80, 80), 1, cv2.LINE_AA)
    return img
