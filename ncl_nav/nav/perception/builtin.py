"""The built-in perceptions without a model: ``oracle`` (ground truth) and ``none``."""

from __future__ import annotations

import numpy as np

from envs import semantics as sem
from ncl_nav.nav.perception.base import Perception


class OraclePerception(Perception):
    """Ground-truth freespace: the best any segmenter could do."""

    needs_truth = True

    def predict(self, rgb, scan, truth=None):
        if truth is None:
            raise ValueError("oracle perception needs the ground-truth labels (truth=...)")
        return sem.freespace(truth)


class NoPerception(Perception):
    """No perception: every pixel is called free (the policy must rely on the scan)."""

    def predict(self, rgb, scan, truth=None):
        return np.ones(rgb.shape[:2], dtype=np.uint8)
