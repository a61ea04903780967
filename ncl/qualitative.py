"""The qualitative figure: RGB | scan | each method's prediction | ground truth, per frame.

Frames are novel-building queries chosen for their chair legs (the most ``chair_leg`` pixels
in each picked building), each method adapted 1-shot on a support frame of the same
building. Predictions are drawn as a green freespace tint; chair-leg pixels a method calls
free are painted magenta, so missed legs stand out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import cv2
import numpy as np

from envs import semantics as sem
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


def qualitative_figure(models: Mapping[str, FewShotSegmenter], data: FrameArrays, out: str | Path,
                       rows: int = 4, seed: int = 0, height: int = 180, adapt_config: AdaptConfig = AdaptConfig()) -> dict:
    """Write the PNG; returns which frames were drawn and each method's chair-leg recall on them."""
    rng = np.random.default_rng(seed)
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
    max_range = float(data.manifest["config"]["lidar"]["max_range"])
    hfov = float(data.manifest["config"]["camera"]["hfov_deg"])
    scale = height / data.rgb.shape[1]
    size = (int(round(data.rgb.shape[2] * scale)), height)

    def up(img):
        return cv2.resize(img, size, interpolation=cv2.INTER_NEAREST)

    grid, record = [], []
    for b, q, domain in picked:
        candidates = [i for i in data.buildings[b] if i != q]
        s = int(rng.choice(candidates))
        cells = [caption(up(data.rgb[q]), f"{domain} RGB"),
                 caption(polar_plot(data.scan[q], None, max_range, hfov, size=height), "lidar scan")]
        entry = {"building": b, "frame": q, "support": s, "domain": domain}
        leg = data.labels[q] == sem.CHAIR_LEG
        for name, model in models.items():
            pred = adapt(model, data.rgb[[s]], data.scan[[s]], data.mask[[s]], adapt_config).predict(
                data.rgb[[q]], data.scan[[q]])[0]
            recall = float((leg & (pred == 0)).sum() / max(1, leg.sum()))
            entry[name] = recall
            cells.append(caption(up(prediction_overlay(data.rgb[q], pred, data.labels[q])),
                                 f"{name} (legs {100 * recall:.0f}%)"))
        cells.append(caption(up(label_overlay(data.rgb[q], data.labels[q])), "ground truth"))
        grid.append(np.concatenate(cells, axis=1))
        record.append(entry)
    img = np.concatenate(grid, axis=0)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return {"out": str(out), "frames": record}
