"""The one semantics table: ids both ways, freespace, and decoding PyBullet's buffer."""

import numpy as np
import pytest

from envs import semantics as sem
from envs.sensors import decode_segmentation


def test_table_is_consistent():
    assert [c.id for c in sem.CLASSES] == list(range(sem.NUM_CLASSES))
    for name in (
        "floor",
        "wall",
        "chair_leg",
        "chair_body",
        "table_leg",
        "table_top",
        "low_obstacle",
        "furniture",
        "person",
    ):
        assert sem.class_name(sem.class_id(name)) == name
    assert sem.PALETTE.shape == (sem.NUM_CLASSES, 3)
    assert [c.name for c in sem.CLASSES if c.traversable] == ["floor"]


def test_unknown_names_and_ids():
    with pytest.raises(KeyError, match="chair_leg"):
        sem.class_id("chair-leg")
    with pytest.raises(KeyError):
        sem.class_name(99)


def test_decode_segmentation_object_and_link():
    lut = np.full((4, 3), sem.VOID, dtype=np.uint8)
    lut[1, 0] = sem.FLOOR
    lut[2, 0], lut[2, 1], lut[2, 2] = sem.CHAIR_BODY, sem.CHAIR_LEG, sem.CHAIR_LEG
    seg = np.array([[-1, 1, 2], [2 + (1 << 24), 2 + (2 << 24), 3]])
    labels = decode_segmentation(seg, lut)
    assert labels.tolist() == [[sem.CEILING, sem.FLOOR, sem.CHAIR_BODY], [sem.CHAIR_LEG, sem.CHAIR_LEG, sem.VOID]]
    assert sem.freespace(labels).tolist() == [[0, 1, 0], [0, 0, 0]]
