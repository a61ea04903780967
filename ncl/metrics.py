"""Segmentation metrics: IoU from an accumulated confusion matrix, and thin-obstacle metrics.

Class 0 is *obstacle* (non-freespace), class 1 *freespace*, as the paper's two-class task.
:class:`SegMetrics` accumulates over every query of an evaluation (the paper's protocol:
one confusion matrix over all queries, not a mean of per-image IoUs) and adds what the
paper never measured but a robot cares about:

* **chair-leg recall** — the share of ``chair_leg`` pixels predicted non-freespace (a leg
  called floor is a collision waiting to happen);
* **small-component recall** — connected components of the thin classes (chair legs, table
  legs, low obstacles) no larger than ``small_area`` pixels; a component counts as found if at
  least half its pixels are predicted non-freespace;
* **boundary IoU** (Cheng et al., CVPR 2021) — IoU restricted to a ``band``-pixel band inside
  each class's boundary, averaged over the two classes: it punishes blurred edges that
  region IoU barely notices.
"""

from __future__ import annotations

import cv2
import numpy as np

from envs import semantics as sem

THIN = (sem.CHAIR_LEG, sem.TABLE_LEG, sem.LOW_OBSTACLE)


def _boundary(mask: np.ndarray, band: int) -> np.ndarray:
    """Pixels of ``mask`` within ``band`` px of its edge (image borders are not edges)."""
    m = mask.astype(np.uint8)
    padded = cv2.copyMakeBorder(m, band, band, band, band, cv2.BORDER_REPLICATE)
    eroded = cv2.erode(padded, np.ones((2 * band + 1, 2 * band + 1), np.uint8))[band:-band, band:-band]
    return (m > 0) & (eroded == 0)


class SegMetrics:
    """Accumulates predictions (uint8 0/1 freespace) against truth masks and labels."""

    def __init__(self, small_area: int = 60, band: int = 2):
        self.small_area, self.band = small_area, band
        self.confusion = np.zeros((2, 2), np.int64)  # [truth, pred]
        self.leg_pixels = self.leg_hit = 0
        self.components = self.components_hit = 0
        self.b_inter = np.zeros(2, np.int64)
        self.b_union = np.zeros(2, np.int64)
        self.frames = 0

    def update(self, pred: np.ndarray, truth: np.ndarray, labels: np.ndarray | None = None) -> None:
        """Add a batch ([N, H, W] or one [H, W]) of predictions, truth masks and (optional) labels."""
        pred, truth = np.asarray(pred), np.asarray(truth)
        if pred.shape != truth.shape:
            raise ValueError(f"prediction {pred.shape} and truth {truth.shape} shapes differ")
        if labels is not None and np.shape(labels) != truth.shape:
            raise ValueError(f"labels {np.shape(labels)} and truth {truth.shape} shapes differ")
        if pred.ndim == 2:
            pred, truth = pred[None], truth[None]
            labels = None if labels is None else np.asarray(labels)[None]
        p, t = pred.astype(bool), truth.astype(bool)
        self.confusion += np.bincount(t.ravel() * 2 + p.ravel(), minlength=4).reshape(2, 2)
        self.frames += len(p)
        for i in range(len(p)):
            for cls, (pm, tm) in enumerate(((~p[i], ~t[i]), (p[i], t[i]))):
                bp, bt = _boundary(pm, self.band), _boundary(tm, self.band)
                self.b_inter[cls] += int((bp & bt).sum())
                self.b_union[cls] += int((bp | bt).sum())
            if labels is None:
                continue
            lab = labels[i]
            legs = lab == sem.CHAIR_LEG
            self.leg_pixels += int(legs.sum())
            self.leg_hit += int((legs & ~p[i]).sum())
            for cls in THIN:
                m = (lab == cls).astype(np.uint8)
                if not m.any():
                    continue
                n, comp, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
                for j in range(1, n):
                    if stats[j, cv2.CC_STAT_AREA] > self.small_area:
                        continue
                    self.components += 1
                    sel = comp == j
                    self.components_hit += int((~p[i][sel]).mean() >= 0.5)

    def result(self) -> dict:
        """Percentages: freespace_iou, obstacle_iou, miou, chair_leg_recall, small_component_recall,
        boundary_iou (NaN where nothing was seen), plus counts."""
        c = self.confusion
        iou = [c[k, k] / max(1, c[k, :].sum() + c[:, k].sum() - c[k, k]) for k in (0, 1)]
        biou = [self.b_inter[k] / self.b_union[k] if self.b_union[k] else np.nan for k in (0, 1)]
        nan = float("nan")
        return {
            "freespace_iou": 100 * iou[1],
            "obstacle_iou": 100 * iou[0],
            "miou": 50 * (iou[0] + iou[1]),
            "chair_leg_recall": 100 * self.leg_hit / self.leg_pixels if self.leg_pixels else nan,
            "small_component_recall": 100 * self.components_hit / self.components if self.components else nan,
            "boundary_iou": 100 * float(np.nanmean(biou)) if not np.all(np.isnan(biou)) else nan,
            "frames": self.frames,
            "chair_leg_pixels": self.leg_pixels,
            "small_components": self.components,
        }
