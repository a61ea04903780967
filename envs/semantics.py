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
    """One semantic class: id, name, preview colour (RGB), whether it is traversable, and its
    material as a lidar sees it.

    ``lidar_reflectivity`` is the diffuse reflectance at the lidar's near-infrared wavelength
    (white paper ≈ 0.9, painted walls 0.5–0.8, black plastic or powder-coated steel 0.05–0.1);
    ``lidar_specular`` the strength of a mirror lobe that returns only near normal incidence
    (chrome and lacquered legs: the centre of a round leg returns, its flanks do not). Used by
    :class:`envs.specs.LidarConfig`'s ``surface_returns``.
    """

    id: int
    name: str
    color: tuple[int, int, int]
    traversable: bool = False
    lidar_reflectivity: float = 0.5
    lidar_specular: float = 0.0


# Lidar materials: chair legs are dark or chrome tubes (low diffuse, strong mirror lobe), table
# legs painted or dark metal, fabrics and clothing 0.2-0.4, cardboard boxes about 0.5.
CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass(0, "void", (0, 0, 0)),  # no lidar return / nothing rendered
    SemanticClass(1, "floor", (60, 180, 75), traversable=True, lidar_reflectivity=0.3, lidar_specular=0.3),
    SemanticClass(2, "wall", (128, 128, 128), lidar_reflectivity=0.7),
    SemanticClass(3, "ceiling", (70, 70, 110), lidar_reflectivity=0.8),
    SemanticClass(4, "chair_leg", (255, 0, 0), lidar_reflectivity=0.06, lidar_specular=0.8),
    SemanticClass(5, "chair_body", (245, 130, 48), lidar_reflectivity=0.25),
    SemanticClass(6, "table_leg", (255, 0, 255), lidar_reflectivity=0.15, lidar_specular=0.4),
    SemanticClass(7, "table_top", (145, 30, 180), lidar_reflectivity=0.45, lidar_specular=0.2),
    SemanticClass(8, "low_obstacle", (255, 225, 25), lidar_reflectivity=0.5),
    SemanticClass(9, "furniture", (0, 130, 200), lidar_reflectivity=0.4),
    SemanticClass(10, "person", (70, 240, 240), lidar_reflectivity=0.3),
    SemanticClass(11, "robot", (250, 190, 212), lidar_reflectivity=0.5),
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

#: Per class id: diffuse lidar reflectivity and specular lobe strength (see :class:`SemanticClass`).
LIDAR_REFLECTIVITY = np.array([c.lidar_reflectivity for c in CLASSES])
LIDAR_SPECULAR = np.array([c.lidar_specular for c in CLASSES])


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
