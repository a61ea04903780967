"""The depth module's H/W ablations, and the −H −W baseline's FOV warp against hand-computed
examples (Table III of the paper: the baseline warps the scan to the image width and
duplicates it down the rows)."""

from __future__ import annotations

import math

import pytest
import torch

from ncl.encoders import DEFAULT_HFOV_DEG, DepthAttention, column_weights, warp_scan_to_columns

ROWS, COLS = 6, 8


def _ramp(n):
    return torch.arange(1.0, n + 1)[None]  # beam i reads i+1 metres: the column shows which beam it took


def test_default_hfov_matches_the_camera():
    from envs.specs import CameraConfig

    assert DEFAULT_HFOV_DEG == CameraConfig().hfov_deg


def test_warp_by_hand_one_beam_per_column():
    """8 beams (45° apart), width 5, hfov 100°: f = 2.5 / tan 50° = 2.0977, cx = 2.
    Beam at bearing φ lands at u = 2 − f·tan φ, column floor(u + 0.5):
      beam 0 (0°)    → u = 2      → column 2
      beam 1 (45°)   → u = −0.098 → column 0
      beam 7 (−45°)  → u = 4.098  → column 4
      beams 2–6 (≥ 90° off forward) are outside the image.
    Columns 1 and 3 get no beam: their centre bearings are ∓atan(∓1/2.0977) = ±25.5°, nearest
    beam 1 (19.5° away, beam 0 is 25.5°) and beam 7."""
    scan = _ramp(8)  # r_i = i + 1
    out = warp_scan_to_columns(scan, width=5, hfov_deg=100.0)
    r = scan[0]
    assert torch.allclose(out[0], torch.stack([r[1], r[1], r[0], r[7], r[7]]))


def test_warp_by_hand_averages_the_beams_of_a_column():
    """16 beams (22.5° apart), width 3, hfov 100°: f = 1.5 / tan 50° = 1.2586, cx = 1.
    beam 1 (22.5°) → u = 1 − 1.2586·0.4142 = 0.479  → column 0
    beam 2 (45°)   → u = 1 − 1.2586       = −0.259 → column 0
    beam 3 (67.5°) → u = −2.04: outside
    beam 0 → column 1; beams 15, 14 → column 2 by symmetry."""
    scan = _ramp(16)
    r = scan[0]
    out = warp_scan_to_columns(scan, width=3, hfov_deg=100.0)
    assert torch.allclose(out[0], torch.stack([(r[1] + r[2]) / 2, r[0], (r[14] + r[15]) / 2]))


def test_warp_yaw_offset_shifts_the_beams():
    """A lidar mounted 45° to the left: beam i points at 45°(i+1), so beam 7 looks forward."""
    scan = _ramp(8)
    r = scan[0]
    out = warp_scan_to_columns(scan, width=5, hfov_deg=100.0, yaw_offset_deg=45.0)
    assert torch.allclose(out[0], torch.stack([r[0], r[0], r[7], r[6], r[6]]))
    # the same as passing the shifted angles explicitly
    angles = torch.arange(8) * (2 * math.pi / 8) + math.pi / 4
    assert torch.allclose(out, warp_scan_to_columns(scan, 5, 100.0, beam_angles=angles))


def test_default_geometry_covers_the_fov_and_respects_mirroring():
    """360 beams onto the 40 feature columns of a 160-px, 80° camera: every column averages
    beams inside ±40° only, and mirroring the scan (beam i → −i, ncl.data.mirror_scan) mirrors
    the columns, so flip augmentation stays consistent with the warp."""
    w = column_weights(40, 80.0, 360)
    assert w.shape == (40, 360)
    assert torch.allclose(w.sum(1), torch.ones(40))
    used = (w > 0).any(0)
    bearing = torch.arange(360).float()
    bearing = torch.where(bearing > 180, bearing - 360, bearing)
    assert (bearing[used].abs() <= 40).all() and used.sum() >= 78
    mirror = (-torch.arange(360)) % 360
    assert torch.allclose(w.flip(0), w[:, mirror])
    assert w[0].argmax() > 0 and w[0].argmax() < 90  # column 0 is on the left (CCW positive)


def test_bad_warp_arguments_are_named():
    with pytest.raises(ValueError, match="hfov"):
        column_weights(4, 190.0, 8)
    with pytest.raises(ValueError, match="beam angles"):
        warp_scan_to_columns(torch.ones(1, 8), 4, 90.0, beam_angles=torch.zeros(7))


def _depth(horizontal, vertical, **kw):
    torch.manual_seed(0)
    return DepthAttention(
        360, rows=ROWS, cols=COLS, channels=8, dim=8, row_dim=4, heads=2, horizontal=horizontal, vertical=vertical, **kw
    )


@pytest.mark.parametrize("horizontal", [True, False])
@pytest.mark.parametrize("vertical", [True, False])
def test_all_four_ablations_produce_the_feature_grid(horizontal, vertical):
    m = _depth(horizontal, vertical)
    out = m(torch.rand(3, 360) * 5)
    assert out.shape == (3, 8, ROWS, COLS)
    assert torch.isfinite(out).all()
    out.pow(2).sum().backward()
    for name, p in m.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, f"{name} got no gradient"


def test_baseline_is_the_warp_duplicated_down_the_rows():
    m = _depth(False, False, hfov_deg=80.0)
    scan = torch.rand(2, 360) * 5
    out = m(scan)
    assert torch.allclose(out, out[:, :, :1].expand_as(out)), "every row must be the same"
    # each column is exactly the projection of the warped range at that column
    warped = warp_scan_to_columns(scan, COLS, 80.0)
    assert torch.allclose(m.columns(scan)[..., 0], warped.clamp(min=0.05) / m.max_range)
    # ... and beams outside the camera FOV are ignored
    behind = scan.clone()
    behind[:, 90:270] = 0.3
    assert torch.allclose(m(behind), out)
    # no attention, no learned beam→column map, no row stage
    names = {n.split(".")[0] for n, _ in m.named_parameters()}
    assert names == {"lift", "proj"}


def test_baseline_yaw_offset_moves_the_columns():
    scan = torch.rand(1, 360) * 5
    base = _depth(False, False)
    turned = _depth(False, False, yaw_offset_deg=10.0)
    turned.load_state_dict(base.state_dict())  # the warp is geometry, not in the state dict
    assert "warp" not in base.state_dict()
    assert not torch.allclose(base(scan), turned(scan))
    # turned 10° left, beam i looks where beam i+10 looked: feed it the scan shifted by 10 beams
    assert torch.allclose(turned(torch.roll(scan, -10, dims=1)), base(scan))


def test_minus_h_plus_w_attends_down_the_warped_columns():
    """−H +W is the baseline plus stage 2: FOV-warped columns (no learned beam→column map), then
    attention down each column, so the rows differ."""
    m = _depth(False, True, hfov_deg=80.0)
    scan = torch.rand(2, 360) * 5
    out = m(scan)
    assert not torch.allclose(out, out[:, :, :1].expand_as(out)), "stage 2 must vary down the columns"
    warped = warp_scan_to_columns(scan, COLS, 80.0)
    assert torch.allclose(m.columns(scan), m.col_embed(m.range_features(warped)), atol=1e-6)
    behind = scan.clone()
    behind[:, 90:270] = 0.3  # outside the camera FOV: the warp ignores them
    assert torch.allclose(m(behind), out)
    names = {n.split(".")[0] for n, _ in m.named_parameters()}
    assert names == {"col_embed", "to_rows", "row_embed", "row_block", "proj"}


def test_plus_h_minus_w_duplicates_the_registered_columns():
    """+H −W is the baseline with stage 1 instead of the warp: every row the same, and beams behind
    the camera can still reach the columns (the registration is learned)."""
    m = _depth(True, False)
    scan = torch.rand(2, 360) * 5
    out = m(scan)
    assert torch.allclose(out, out[:, :, :1].expand_as(out)), "every row must be the same"
    behind = scan.clone()
    behind[:, 90:270] = 0.3
    assert not torch.allclose(m(behind), out)
    names = {n.split(".")[0] for n, _ in m.named_parameters()}
    assert names == {"embed", "beam_block", "col_query", "col_norm", "col_attn", "proj"}


def test_default_configuration_keeps_its_parameters():
    """+H +W (the shipped weights) has exactly the parameter names of before this ablation."""
    names = {n.split(".")[0] for n, _ in _depth(True, True).named_parameters()}
    assert names == {
        "embed",
        "beam_block",
        "col_query",
        "col_norm",
        "col_attn",
        "to_rows",
        "row_embed",
        "row_block",
        "proj",
    }
