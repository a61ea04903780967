"""Label models of hand-drawn support masks (envs.annotation): exact, polygon (thin-part misses,
simplified polygons, the ignore band) and the label statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs import semantics as sem
from envs.annotation import IGNORE, LABEL_MODELS, LabelModelConfig, annotate, label_stats, thin_components
from envs.config import ConfigError

H, W = 40, 48
LEG_ROWS, LEG_COL = slice(22, 34), 24


def _scene(leg_width: int | None = 1) -> np.ndarray:
    """Floor, a big wall block on top (rows 0..11), and one chair leg standing in the floor."""
    lab = np.full((H, W), sem.FLOOR, np.uint8)
    lab[:12] = sem.WALL
    if leg_width:
        lab[LEG_ROWS, LEG_COL : LEG_COL + leg_width] = sem.CHAIR_LEG
    return lab


def _polygon(**kw) -> LabelModelConfig:
    return LabelModelConfig(kind="polygon", **kw)


def test_exact_is_freespace_bit_for_bit_and_draws_nothing():
    rng = np.random.default_rng(3)
    lab = np.random.default_rng(0).integers(0, sem.NUM_CLASSES, (H, W)).astype(np.uint8)
    before = rng.bit_generator.state
    out = annotate(lab, LabelModelConfig(), rng)
    assert out.dtype == np.uint8 and np.array_equal(out, sem.freespace(lab))
    assert rng.bit_generator.state == before
    assert LABEL_MODELS == ("exact", "polygon", "pseudo")


def test_pseudo_needs_a_teacher_and_bad_input_is_refused():
    with pytest.raises(ConfigError, match="teacher"):
        annotate(_scene(), LabelModelConfig(kind="pseudo"), np.random.default_rng(0))
    with pytest.raises(ValueError, match="H×W integer"):
        annotate(_scene().astype(np.float32), _polygon(), np.random.default_rng(0))


def test_polygon_misses_a_thin_leg_with_the_set_probability():
    lab = _scene(1)
    leg = lab == sem.CHAIR_LEG
    runs, p = 400, 0.3
    outcomes = []
    for seed in range(runs):
        out = annotate(lab, _polygon(miss_prob=p), np.random.default_rng(seed))
        missed = bool((out[leg] == 1).all())
        # missed as a whole, or brushed in as a whole (its two ends fall in the ignore band)
        assert missed or (bool((out[leg] != 1).all()) and (out[leg] == 0).mean() > 0.8)
        outcomes.append(missed)
    sigma = math.sqrt(p * (1 - p) / runs)
    assert abs(np.mean(outcomes) - p) < 3 * sigma
    for prob, want in ((0.0, 0), (1.0, 1)):
        for seed in range(20):
            out = annotate(lab, _polygon(miss_prob=prob), np.random.default_rng(seed))
            assert ((out[leg] == 1) == bool(want)).all()


def test_one_uniform_per_thin_component_in_a_fixed_order():
    lab = _scene(1)
    lab[LEG_ROWS, 8:14] = sem.TABLE_LEG  # a wide leg draws too, so the thin one's draw is the same
    comps = thin_components(lab)
    assert [(c, w) for c, _, w in comps] == [(sem.CHAIR_LEG, 1), (sem.TABLE_LEG, 6)]
    rng = np.random.default_rng(5)
    annotate(lab, _polygon(), rng)
    ref = np.random.default_rng(5)
    ref.random(2)
    assert rng.bit_generator.state == ref.bit_generator.state


def test_a_leg_wider_than_the_brush_is_never_missed():
    lab = _scene(6)
    core = np.zeros((H, W), bool)
    core[LEG_ROWS.start + 2 : LEG_ROWS.stop - 2, LEG_COL + 2 : LEG_COL + 4] = True  # away from its band
    for seed in range(30):
        out = annotate(lab, _polygon(miss_prob=1.0, brush_px=3.0), np.random.default_rng(seed))
        assert (out[core] == 0).all()
        assert (out[lab == sem.CHAIR_LEG] != 1).all()


def test_ignore_band_of_width_one_surrounds_the_wall_and_nothing_else():
    lab = _scene(None)
    out = annotate(lab, _polygon(ignore_px=1), np.random.default_rng(0))
    want = np.zeros((H, W), np.uint8)
    want[12:] = 1
    want[11:13] = IGNORE  # one pixel each side of the wall/floor boundary; the image edge is no boundary
    assert np.array_equal(out, want)
    band2 = annotate(lab, _polygon(ignore_px=2), np.random.default_rng(0))
    assert np.flatnonzero((band2 == IGNORE).any(1)).tolist() == [10, 11, 12, 13]
    none = annotate(lab, _polygon(ignore_px=0), np.random.default_rng(0))
    assert np.array_equal(none, sem.freespace(lab))  # a rectangle is its own simplified polygon


def test_scale_half_polygons_still_cover_the_big_wall():
    lab = _scene(None)
    lab[20:30, 30:40] = sem.FURNITURE  # a box on the floor: a hole in the floor polygon
    out = annotate(lab, _polygon(scale=0.5, epsilon_px=1.5), np.random.default_rng(0))
    wall, box = lab == sem.WALL, lab == sem.FURNITURE
    assert (out[wall] != 1).all() and (out[wall] == 0).mean() > 0.85
    # the box's corners move by up to ε annotation pixels (2ε image pixels), its middle stays
    assert (out[box] != 1).mean() > 0.8 and (out[23:27, 33:37] == 0).all()
    st = label_stats(out, lab)
    assert st["error_fraction"] < 0.02 and 0 < st["ignore_fraction"] < 0.25


def test_label_stats_on_a_hand_checked_case():
    lab = np.array([[sem.FLOOR, sem.FLOOR, sem.CHAIR_LEG, sem.TABLE_LEG], [sem.WALL, sem.FLOOR, sem.FLOOR, sem.FLOOR]])
    ann = np.array([[1, IGNORE, 1, 0], [1, 1, IGNORE, 0]], np.uint8)
    st = label_stats(ann, lab)
    # 8 pixels, 2 ignored; of the other 6: the chair leg (1 vs 0), the wall (1 vs 0) and the last
    # floor pixel (0 vs 1) are wrong; of the 2 thin pixels the chair leg is drawn as floor.
    assert st["ignore_fraction"] == 2 / 8
    assert st["error_fraction"] == 3 / 6
    assert st["thin_missed_fraction"] == 1 / 2
    assert (st["pixels"], st["ignored"], st["errors"], st["thin"], st["thin_missed"]) == (8, 2, 3, 2, 1)
    exact = label_stats(sem.freespace(lab), lab)
    assert exact["ignore_fraction"] == exact["error_fraction"] == exact["thin_missed_fraction"] == 0
    assert math.isnan(label_stats(np.full((2, 2), IGNORE, np.uint8), np.ones((2, 2), np.uint8))["error_fraction"])
    with pytest.raises(ValueError, match="shape"):
        label_stats(ann, lab[:1])


def test_config_validation():
    with pytest.raises(ConfigError, match="exact, polygon, pseudo"):
        LabelModelConfig(kind="bogus")
    with pytest.raises(ConfigError, match="finite"):
        LabelModelConfig(miss_prob=float("nan"))
    with pytest.raises(ConfigError, match="scale"):
        LabelModelConfig(scale=0.05)
    with pytest.raises(ConfigError, match="integer"):
        LabelModelConfig(ignore_px=1.5)
    with pytest.raises(ConfigError, match="miss_prob"):
        LabelModelConfig(miss_prob=1.5)
    with pytest.raises(ConfigError, match="confidence"):
        LabelModelConfig(confidence=0.2)
