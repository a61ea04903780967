"""The perception interface: what turns the robot's RGB + scan into a freespace mask.

:meth:`Perception.adapt` runs once per domain with K labelled support frames, then
:meth:`Perception.predict` on each observation. A researcher's own segmenter subclasses
:class:`Perception` and plugs in by import path (``perception="my_pkg.seg:MySegmenter"``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SupportFrame:
    """One labelled frame an operator would provide in a new building."""

    rgb: np.ndarray
    scan: np.ndarray
    mask: np.ndarray  # uint8 0/1 freespace


class Perception(ABC):
    """Maps (rgb, scan) to a freespace mask (uint8 0/1, the camera's H×W)."""

    #: True if :meth:`predict` needs the ground-truth labels (only the oracle does).
    needs_truth: bool = False
    #: True if :meth:`adapt` learns from support frames (the env then records them).
    needs_support: bool = False

    def adapt(self, support: Sequence[SupportFrame], key: str | None = None) -> None:
        """Adapt to a new building from its support frames (default: nothing to learn).

        ``key`` (the env passes the domain name) lets a plug-in keep one adaptation per
        domain and return to it with :meth:`select`. An instance holds the adaptation of the
        domain last selected, so give each env its own instance.
        """

    def select(self, key: str) -> None:
        """Switch back to the adaptation made under ``key`` (default: nothing to switch)."""

    @abstractmethod
    def predict(self, rgb: np.ndarray, scan: np.ndarray, truth: np.ndarray | None = None) -> np.ndarray:
        """Freespace mask for one frame; ``truth`` (labels) is passed only if ``needs_truth``."""

    def predict_batch(self, rgb: np.ndarray, scan: np.ndarray, truth: np.ndarray | None = None) -> np.ndarray:
        """Masks for a batch (N×H×W×3, N×beams); learned plug-ins override this to batch."""
        return np.stack([self.predict(rgb[i], scan[i], None if truth is None else truth[i]) for i in range(len(rgb))])
