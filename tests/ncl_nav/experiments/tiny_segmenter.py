"""A researcher's own segmenter, defined outside the project: the benchmark scores it by import
path (``perception="tiny_segmenter:LowerHalfFree"``) without any registration."""

from __future__ import annotations

import numpy as np

from ncl_nav.nav.perception import Perception


class LowerHalfFree(Perception):
    """Calls the lower half of the image free and the rest an obstacle; counts its calls."""

    needs_support = True

    def __init__(self):
        self.adapted: list[str | None] = []
        self.calls = 0

    def adapt(self, support, key=None):
        assert support and support[0].mask.shape == support[0].rgb.shape[:2]
        self.adapted.append(key)

    def predict(self, rgb, scan, truth=None):
        self.calls += 1
        mask = np.zeros(rgb.shape[:2], np.uint8)
        mask[rgb.shape[0] // 2 :] = 1
        return mask


def not_a_perception():
    """A factory that returns the wrong thing (an error case)."""
    return object()
