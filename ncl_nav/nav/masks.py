"""Freespace masks reduced to coarser grids, the same way for the observation and the shield."""

from __future__ import annotations

import cv2
import numpy as np


def free_cells(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A 0/1 mask reduced to a ``size`` (width, height) grid, True where a cell is free.

    A cell is free only if all of its pixels are (area average of mask × 255 above 250): a
    1-px chair leg must survive the downsampling as an obstacle.
    """
    return cv2.resize(mask.astype(np.uint8) * 255, size, interpolation=cv2.INTER_AREA) > 250
