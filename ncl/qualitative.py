"""The qualitative figures: RGB | scan | each method's prediction | ground truth, per frame.

Frames are novel-building queries chosen for their chair legs (the most ``chair_leg`` pixels
in each picked building), each method adapted 1-shot on a support frame of the same
building. Predictions are drawn as a green freespace tint; chair-leg pixels a method calls
free are painted magenta, so missed legs stand out.

:func:`qualitative_figure` draws any set of methods beside a polar plot of the scan;
:func:`fig5_figure` is the layout of the paper's Fig. 5: query RGB, the depth vector as a
range profile with the camera's left/right field-of-view edges as red/blue dashed lines,
then the model without the depth module and without NCL, with the depth module only, and
the full model (by default ``vision_p2p``, ``ncl_p2p`` and ``ncl``), plus the ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np

from envs import semantics as sem
from envs.config import ConfigError
from envs.render import caption, label_overlay, polar_plot
from ncl.adapt import AdaptConfig, adapt
from ncl.data import FrameArrays
from ncl.models import FewShotSegmenter

MISSED_LEG = np.array([255, 0, 255], np.uint8)


def prediction_overlay(rgb: np.ndarray, pred: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Green tint where ``pred`` says free; magenta where a chair leg is called free."""
    out = rgb.astype(np.float32)
    free = pred.astype(bool)
    out[free] = 0.5 * out[free] + 0.5 * np.array([40, 220, 60], np.float32)
    out = out.astype(np.uint8)
    out[free & (labels == sem.CHAIR_LEG)] = MISSED_LEG
    return out


def pick_frames(data: FrameArrays, rows: int) -> list[tuple[int, int, str]]:
    """(building, frame, domain) of ``rows`` query frames rich in chair legs: the best frame of
    the best building of each domain first, then of the next best buildings."""
    buildings = sorted(data.buildings)
    legs = {b: (data.labels[data.buildings[b]] == sem.CHAIR_LEG).sum((1, 2)) for b in buildings}
    ranked = sorted(buildings, key=lambda b: -int(legs[b].max()))
    picked = []
    for b in ranked:  # one frame per domain first, then the next best buildings
        if len(picked) < rows and data.domain[data.buildings[b][0]] not in {p[2] for p in picked}:
            picked.append((b, int(data.buildings[b][int(np.argmax(legs[b]))]), data.domain[data.buildings[b][0]]))
    for b in ranked:
        if len(picked) >= rows:
            break
        if b not in {p[0] for p in picked}:
            picked.append((b, int(data.buildings[b][int(np.argmax(legs[b]))]), data.domain[data.buildings[b][0]]))
    return picked


def _panel_geometry(data: FrameArrays, height: int):
    """(lidar max range, camera hfov, panel size, nearest-neighbour upscaler) of a figure
    whose image panels are ``height`` pixels tall."""
    max_range = float(data.manifest["config"]["lidar"]["max_range"])
    hfov = float(data.manifest["config"]["camera"]["hfov_deg"])
    size = (int(round(data.rgb.shape[2] * height / data.rgb.shape[1])), height)

    def up(img):
        return cv2.resize(img, size, interpolation=cv2.INTER_NEAREST)

    return max_range, hfov, size, up


def _support_frame(data: FrameArrays, rng: np.random.Generator, building: int, query: int) -> int:
    return int(rng.choice([i for i in data.buildings[building] if i != query]))


def qualitative_figure(
    models: Mapping[str, FewShotSegmenter],
    data: FrameArrays,
    out: str | Path,
    rows: int = 4,
    seed: int = 0,
    height: int = 180,
    adapt_config: AdaptConfig = AdaptConfig(),
) -> dict:
    """Write the PNG; returns which frames were drawn and each method's chair-leg recall on them."""
    rng = np.random.default_rng(seed)
    picked = pick_frames(data, rows)
    max_range, hfov, size, up = _panel_geometry(data, height)

    grid, record = [], []
    for b, q, domain in picked:
        s = _support_frame(data, rng, b, q)
        cells = [
            caption(up(data.rgb[q]), f"{domain} RGB"),
            caption(polar_plot(data.scan[q], None, max_range, hfov, size=height), "lidar scan"),
        ]
        entry = {"building": b, "frame": q, "support": s, "domain": domain}
        leg = data.labels[q] == sem.CHAIR_LEG
        for name, model in models.items():
            pred = adapt(model, data.rgb[[s]], data.scan[[s]], data.mask[[s]], adapt_config).predict(
                data.rgb[[q]], data.scan[[q]]
            )[0]
            recall = float((leg & (pred == 0)).sum() / max(1, leg.sum()))
            entry[name] = recall
            cells.append(
                caption(up(prediction_overlay(data.rgb[q], pred, data.labels[q])), f"{name} (legs {100 * recall:.0f}%)")
            )
        cells.append(caption(up(label_overlay(data.rgb[q], data.labels[q])), "ground truth"))
        grid.append(np.concatenate(cells, axis=1))
        record.append(entry)
    img = np.concatenate(grid, axis=0)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return {"out": str(out), "frames": record}


FOV_LEFT = (230, 40, 40)  # the paper's Fig. 5: left edge of the camera's view in red ...
FOV_RIGHT = (40, 110, 255)  # ... and the right edge in blue


def _dashed_vline(img: np.ndarray, x: int, color, dash: int = 5) -> None:
    for y in range(0, img.shape[0], 2 * dash):
        cv2.line(img, (x, y), (x, min(img.shape[0] - 1, y + dash - 1)), color, 1)


def scan_profile(
    scan: np.ndarray, max_range: float, hfov_deg: float, width: int = 240, height: int = 180, background: int = 24
) -> np.ndarray:
    """The depth vector as a range profile, as the paper's Fig. 5 column 2: bearing on x (robot's
    left at the left edge, forward in the middle, so the camera's view lines up with the RGB
    image), range on y (0 at the bottom, ``max_range`` at the top), the camera's left and right
    field-of-view edges as red and blue dashed lines. Returns an RGB uint8 [height, width, 3]."""
    if scan.ndim != 1 or scan.size < 2:
        raise ValueError(f"scan_profile needs one scan [beams], got shape {list(scan.shape)}")
    img = np.full((height, width, 3), background, np.uint8)
    n = scan.shape[0]
    bearing = np.degrees(np.arange(n) * (2 * math.pi / n))
    bearing = (bearing + 180.0) % 360.0 - 180.0  # (-180, 180], counter-clockwise (left) positive
    order = np.argsort(-bearing)  # left (+180) → right (-180)

    def x_of(b):
        return np.clip(np.round((180.0 - np.asarray(b)) / 360.0 * (width - 1)), 0, width - 1).astype(int)

    def y_of(r):
        return np.clip(
            np.round((1.0 - np.clip(np.asarray(r), 0, max_range) / max_range) * (height - 1)), 0, height - 1
        ).astype(int)

    for metres in range(1, int(max_range) + 1):  # 1 m grid lines
        cv2.line(img, (0, int(y_of(metres))), (width - 1, int(y_of(metres))), (55, 55, 55), 1)
    pts = np.stack([x_of(bearing[order]), y_of(scan[order])], 1).astype(np.int32)
    cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, (235, 235, 235), 1, cv2.LINE_AA)
    _dashed_vline(img, int(x_of(hfov_deg / 2)), FOV_LEFT)
    _dashed_vline(img, int(x_of(-hfov_deg / 2)), FOV_RIGHT)
    return img


FIG5_COLUMNS = ("no depth module, no NCL", "depth module, no NCL", "full model")


def fig5_figure(
    no_depth: FewShotSegmenter,
    depth_only: FewShotSegmenter,
    full: FewShotSegmenter,
    data: FrameArrays,
    out: str | Path,
    rows: int = 4,
    seed: int = 0,
    height: int = 180,
    truth: bool = True,
    adapt_config: AdaptConfig = AdaptConfig(),
    labels: tuple[str, str, str] = FIG5_COLUMNS,
) -> dict:
    """The paper's Fig. 5 layout, one row per query frame: (1) query RGB, (2) its depth vector
    with the camera field of view marked (:func:`scan_profile`), (3) the model without the depth
    module and without NCL (``vision_p2p``), (4) with the depth module but without NCL
    (``ncl_p2p``), (5) the full model (``ncl``), and the ground truth unless ``truth=False``.

    Each model is adapted 1-shot on the same support frame of the query's building. Returns
    the frames drawn and, per column, the chair-leg recall and freespace/obstacle mIoU on each.
    """
    models = dict(zip(labels, (no_depth, depth_only, full)))
    if len(models) != 3:
        raise ConfigError(f"fig5_figure needs three distinct column labels, got {labels}")
    for label, model in models.items():
        if (model.config.width, model.config.height) != data.resolution:
            raise ConfigError(
                f"the {label!r} model expects {model.config.width}x{model.config.height} images, "
                f"the data has {data.resolution[0]}x{data.resolution[1]}"
            )
    rng = np.random.default_rng(seed)
    max_range, hfov, size, up = _panel_geometry(data, height)

    grid, record = [], []
    for b, q, domain in pick_frames(data, rows):
        s = _support_frame(data, rng, b, q)
        cells = [
            caption(up(data.rgb[q]), f"{domain} query RGB"),
            caption(scan_profile(data.scan[q], max_range, hfov, size[0], height), "depth vector, FOV red/blue"),
        ]
        entry = {"building": int(b), "frame": q, "support": s, "domain": str(domain), "columns": {}}
        leg, truth_mask = data.labels[q] == sem.CHAIR_LEG, data.mask[q].astype(bool)
        for label, model in models.items():
            pred = (
                adapt(model, data.rgb[[s]], data.scan[[s]], data.mask[[s]], adapt_config)
                .predict(data.rgb[[q]], data.scan[[q]])[0]
                .astype(bool)
            )
            ious = [float((p & t).sum() / max(1, (p | t).sum())) for p, t in ((~pred, ~truth_mask), (pred, truth_mask))]
            recall = float((leg & ~pred).sum() / max(1, leg.sum()))
            entry["columns"][label] = {
                "method": model.config.method,
                "chair_leg_recall": recall,
                "miou": 100 * float(np.mean(ious)),
            }
            cells.append(
                caption(
                    up(prediction_overlay(data.rgb[q], pred.astype(np.uint8), data.labels[q])),
                    f"{label} (legs {100 * recall:.0f}%)",
                )
            )
        if truth:
            cells.append(caption(up(label_overlay(data.rgb[q], data.labels[q])), "ground truth"))
        grid.append(np.concatenate(cells, axis=1))
        record.append(entry)
    img = np.concatenate(grid, axis=0)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"could not write {out} (the name must end in an image extension such as .png)")
    return {"out": str(out), "frames": record, "columns": list(labels), "size": [int(img.shape[1]), int(img.shape[0])]}
