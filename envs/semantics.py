"""The one table of semantic classes used everywhere in ncl-nav.

Pixel labels, lidar hit classes, collision reports and the segmenter's targets all use
these ids. Freespace is exactly the visible floor. Stools are seating, so their legs are
``chair_leg`` and their seats ``chair_body``: for a robot a stool leg is the same hazard
as a chair leg.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SemanticClass:
    """One semantic class: id, name, preview colour (RGB) and whether it is traversable."""

    id: int
    name: str
    color: tuple[int, int, int]
    traversable: bool = False


CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass(0, "void", (0, 0, 0)),  # no lidar return / nothing rendered
    SemanticClass(1, "floor", (60, 180, 75), traversable=True),
    SemanticClass(2, "wall", (128, 128, 128)),
    SemanticClass(3, "ceiling", (70, 70, 110)),
    SemanticClass(4, "chair_leg", (255, 0, 0)),
    SemanticClass(5, "chair_body", (245, 130, 48)),
    SemanticClass(6, "table_leg", (255, 0, 255)),
    SemanticClass(7, "table_top", (145, 30, 180)),
    SemanticClass(8, "low_obstacle", (255, 225, 25)),
    SemanticClass(9, "furniture", (0, 130, 200)),
    SemanticClass(10, "person", (70, 240, 240)),
    SemanticClass(11, "robot", (250, 190, 212)),
)

ID_TO_NAME: dict[int, str] = {c.id: c.name for c in CLASSES}
NAME_TO_ID: dict[str, int] = {c.name: c.id for c in CLASSES}
NUM_CLASSES = len(CLASSES)

VOID = NAME_TO_ID["void"]
FLOOR = NAME_TO_ID["floor"]
WALL = NAME_TO_ID["wall"]
CEILING = NAME_TO_ID["ceiling"]
CHAIR_LEG = NAME_TO_ID["chair_leg"]
CHAIR_BODY = NAME_TO_ID["chair_body"]
TABLE_LEG = NAME_TO_ID["table_leg"]
TABLE_TOP = NAME_TO_ID["table_top"]
LOW_OBSTACLE = NAME_TO_ID["low_obstacle"]
FURNITURE = NAME_TO_ID["furniture"]
PERSON = NAME_TO_ID["person"]
ROBOT = NAME_TO_ID["robot"]

#: Classes a thin-obstacle metric cares about (few pixels, high risk).
THIN_CLASSES: tuple[int, ...] = (CHAIR_LEG, TABLE_LEG)

#: (NUM_CLASSES, 3) uint8 palette indexed by class id, for overlays.
PALETTE = np.array([c.color for c in CLASSES], dtype=np.uint8)


def class_id(name: str) -> int:
    """Return the id of class ``name``; an unknown name raises ``KeyError`` listing valid names."""
    try:
        return NAME_TO_ID[name]
    except KeyError:
        raise KeyError(f"unknown semantic class {name!r}; valid: {', '.join(NAME_TO_ID)}") from None


def class_name(cid: int) -> str:
    """Return the name of class id ``cid``; an unknown id raises ``KeyError``."""
    try:
        return ID_TO_NAME[int(cid)]
    except KeyError:
        raise KeyError(f"unknown semantic class id {cid!r}; valid: 0..{NUM_CLASSES - 1}") from None


def freespace(labels: np.ndarray) -> np.ndarray:
    """Binary freespace mask (uint8 0/1) from a label image: traversable classes only."""
    return (labels == FLOOR).astype(np.uint8)
