"""Support labels from a teacher model: the ``pseudo`` label model of :mod:`envs.annotation`.

The model of a pseudo label, as the paper's teacher pseudo-labels: a person labels *one* extra
frame of the building exactly; the teacher — the shipped weights of the method
``LabelModelConfig.teacher`` (or that method's evaluated model) — is adapted on that one frame
(:func:`ncl.adapt.adapt`, the usual protocol) and labels the support frames; where the teacher
is unsure (the softmax probability of its predicted class is below ``confidence``) the pixel is
ignored (255), so the student trains only on the teacher's confident pixels.

:mod:`ncl.evaluate` draws the extra frame per episode (away from the queries), adapts the
teacher once per episode and gives every evaluated method the same pseudo-labelled support.
"""

from __future__ import annotations

import numpy as np
import torch

from envs.annotation import IGNORE
from ncl.adapt import Adapted, to_tensors


def pseudo_labels(
    teacher_adapted: Adapted, rgb: np.ndarray, scan: np.ndarray, confidence: float, batch: int = 64
) -> np.ndarray:
    """The teacher's masks for frames (uint8 [N, H, W, 3], scans [N, beams]): uint8 [N, H, W] with 1 =
    freespace, 0 = obstacle (the teacher's prediction, the class with the larger logit, as
    :meth:`ncl.adapt.Adapted.predict`) and 255 where the softmax probability of that class is below
    ``confidence``. With two classes that probability is at least 0.5, so ``confidence`` ≤ 0.5 keeps
    every pixel, and 1.0 ignores every pixel that is not certain to float precision."""
    if not 0.0 <= confidence <= 1.0:
        raise ValueError(f"confidence {confidence} must be in [0, 1]")
    out = []
    for i in range(0, len(rgb), batch):
        r, s, _ = to_tensors(rgb[i : i + batch], scan[i : i + batch], device=teacher_adapted.device)
        lo = teacher_adapted.logits(r, s)
        free = lo[:, 1] > lo[:, 0]
        sure = torch.softmax(lo, 1).amax(1) >= confidence
        lab = free.to(torch.uint8).masked_fill(~sure, IGNORE)
        out.append(lab.cpu().numpy())
    return np.concatenate(out) if out else np.zeros((0,) + rgb.shape[1:3], np.uint8)
