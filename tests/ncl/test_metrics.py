"""IoU and the thin-obstacle metrics on hand-made masks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs import semantics as sem
from ncl.metrics import SegMetrics


def test_iou_from_the_accumulated_confusion_matrix():
    truth = np.zeros((2, 4, 4), np.uint8)
    truth[:, 2:] = 1  # 8 free pixels per frame
    pred = truth.copy()
    pred[0, 1, :2] = 1  # 2 obstacle pixels called free in frame 0
    m = SegMetrics()
    m.update(pred, truth)
    r = m.result()
    assert r["freespace_iou"] == pytest.approx(100 * 16 / 18)
    assert r["obstacle_iou"] == pytest.approx(100 * 14 / 16)
    assert r["miou"] == pytest.approx((r["freespace_iou"] + r["obstacle_iou"]) / 2)
    # accumulating frame by frame is the same as one batch (one matrix, not a mean of IoUs)
    m2 = SegMetrics()
    for i in range(2):
        m2.update(pred[i], truth[i])
    assert m2.result()["miou"] == pytest.approx(r["miou"])


def test_chair_leg_recall_and_small_components():
    labels = np.full((1, 10, 10), sem.FLOOR, np.uint8)
    labels[0, 2:8, 2] = sem.CHAIR_LEG  # leg A: 6 px
    labels[0, 2:8, 6] = sem.CHAIR_LEG  # leg B: 6 px
    labels[0, 8:10, 8:10] = sem.LOW_OBSTACLE  # 4 px
    truth = sem.freespace(labels)
    pred = np.ones_like(truth)  # everything called free ...
    pred[0, 2:8, 2] = 0  # ... except leg A
    pred[0, 2:5, 6] = 0  # and half of leg B
    m = SegMetrics(small_area=10)
    m.update(pred, truth, labels)
    r = m.result()
    assert r["chair_leg_recall"] == pytest.approx(100 * 9 / 12)
    assert r["small_components"] == 3
    assert r["small_component_recall"] == pytest.approx(100 * 2 / 3)  # A, B (half counts); box missed


def test_large_components_are_not_small():
    labels = np.full((1, 20, 20), sem.FLOOR, np.uint8)
    labels[0, :, :10] = sem.LOW_OBSTACLE
    m = SegMetrics(small_area=50)
    m.update(sem.freespace(labels), sem.freespace(labels), labels)
    assert m.result()["small_components"] == 0
    assert math.isnan(m.result()["small_component_recall"])


def test_boundary_iou_perfect_and_shifted():
    truth = np.zeros((1, 20, 20), np.uint8)
    truth[0, 10:] = 1
    m = SegMetrics(band=2)
    m.update(truth, truth)
    assert m.result()["boundary_iou"] == pytest.approx(100.0)
    shifted = np.zeros_like(truth)
    shifted[0, 13:] = 1  # edge 3 px off: region IoU stays high, boundary IoU collapses
    m2 = SegMetrics(band=2)
    m2.update(shifted, truth)
    r = m2.result()
    assert r["freespace_iou"] > 60
    assert r["boundary_iou"] < 20


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="shapes differ"):
        SegMetrics().update(np.zeros((4, 4)), np.zeros((4, 5)))
