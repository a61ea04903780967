"""Mask pooling and cosine maps on hand-made features with known answers."""

from __future__ import annotations

import pytest
import torch

from ncl.prototypes import cell_fraction, cosine_maps, mask_pool, num_prototypes


def _two_region_feature():
    """4×4 feature, C=2: left half (cols 0-1) is (1, 0), right half is (0, 1)."""
    f = torch.zeros(1, 1, 2, 4, 4)
    f[..., 0, :, :2] = 1.0
    f[..., 1, :, 2:] = 1.0
    return f


def test_gap_is_the_masked_average():
    f = _two_region_feature()
    w = torch.zeros(1, 1, 4, 4)
    w[..., :, 1:3] = 1.0  # one column of each half
    p = mask_pool(f, w, pool="gap")
    assert p.shape == (1, 1, 2)
    assert torch.allclose(p[0, 0], torch.tensor([0.5, 0.5]))


def test_local_prototypes_keep_where_things_are():
    f = _two_region_feature()
    w = torch.ones(1, 1, 4, 4)
    p = mask_pool(f, w, pool="local", grid=2)
    assert p.shape == (1, num_prototypes("local", 2), 2)
    assert torch.allclose(p[0, 0], torch.tensor([0.5, 0.5]))  # global first
    # bins in row-major order: top-left, top-right, bottom-left, bottom-right
    expected = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    assert torch.allclose(p[0, 1:], expected)


def test_local_bins_cover_the_mask_bounding_box_only():
    f = _two_region_feature()
    w = torch.zeros(1, 1, 4, 4)
    w[..., 2:, :2] = 1.0  # bottom-left quadrant: all (1, 0)
    p = mask_pool(f, w, pool="local", grid=2)
    assert torch.allclose(p[0], torch.tensor([[1.0, 0.0]] * 5))


def test_shots_pool_sums_not_averages():
    f = torch.zeros(1, 2, 1, 2, 2)
    f[0, 0] = 1.0
    f[0, 1] = 3.0
    w = torch.zeros(1, 2, 2, 2)
    w[0, 0] = 1.0  # 4 cells of value 1
    w[0, 1, 0, 0] = 1.0  # 1 cell of value 3
    p = mask_pool(f, w, pool="gap")
    assert p[0, 0, 0].item() == pytest.approx((4 * 1 + 3) / 5)


def test_local_bins_are_laid_over_the_box_not_the_whole_map():
    f = _two_region_feature()
    w = torch.zeros(1, 1, 4, 4)
    w[..., :, :3] = 1.0  # box = columns 0-2: left bins see (1,0), right bins straddle the border
    p = mask_pool(f, w, pool="local", grid=2)
    # adaptive 2-bin split of 3 columns: bins [0,2) and [1,3)
    assert torch.allclose(p[0, 1:], torch.tensor([[1.0, 0.0], [0.5, 0.5], [1.0, 0.0], [0.5, 0.5]]))


def test_empty_polarity_gives_zero_prototypes_and_no_nan():
    f = _two_region_feature()
    w = torch.zeros(1, 1, 4, 4)
    for pool in ("gap", "local"):
        p = mask_pool(f, w, pool=pool, grid=3)
        assert torch.isfinite(p).all() and (p == 0).all()
        maps = cosine_maps(f[:, 0], p)
        assert torch.isfinite(maps).all() and (maps == 0).all()


def test_empty_bins_fall_back_to_the_global_prototype():
    f = _two_region_feature()
    w = torch.zeros(1, 1, 4, 4)
    w[..., 0, 0] = 1.0
    w[..., 3, 3] = 1.0  # box = whole map, but only two corners are masked
    p = mask_pool(f, w, pool="local", grid=4)
    g = p[0, 0]
    assert torch.allclose(g, torch.tensor([0.5, 0.5]))
    assert torch.allclose(p[0, 1], torch.tensor([1.0, 0.0]))  # bin (0,0)
    assert torch.allclose(p[0, 2], g)  # bin (0,1) is empty → global


def test_cosine_maps_known_values():
    q = torch.tensor([[1.0, 0.0], [0.0, 2.0]]).t().reshape(1, 2, 1, 2)  # pixel0=(1,0), pixel1=(0,2)
    protos = torch.tensor([[[1.0, 1.0], [0.0, -3.0]]])
    maps = cosine_maps(q, protos)
    s = 2**-0.5
    assert torch.allclose(maps[0, :, 0], torch.tensor([[s, s], [0.0, -1.0]]), atol=1e-6)


def test_cell_fraction_is_area_share():
    m = torch.zeros(8, 8)
    m[:4, :2] = 1
    frac = cell_fraction(m, (2, 2))
    assert torch.allclose(frac, torch.tensor([[0.5, 0.0], [0.0, 0.0]]))


def test_bad_shapes_and_pools():
    with pytest.raises(ValueError, match="valid: local, gap"):
        num_prototypes("roi", 2)
    with pytest.raises(ValueError, match="mask_pool needs"):
        mask_pool(torch.zeros(1, 1, 2, 4, 4), torch.zeros(1, 1, 3, 4))
    with pytest.raises(ValueError, match="disagree"):
        cosine_maps(torch.zeros(1, 2, 3, 3), torch.zeros(1, 1, 3))
