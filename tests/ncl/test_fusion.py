"""Contract of every registered RGB-D fusion module (ncl.fusion.FUSIONS), on tiny tensors."""

from __future__ import annotations

import pytest
import torch

from ncl.fusion import FUSIONS, CMXFusion, DFormerFusion, make_fusion

C = 8


def _inputs(b=2, h=5, w=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, C, h, w, generator=g), torch.randn(b, C, h, w, generator=g)


@pytest.mark.parametrize("name", sorted(FUSIONS))
@pytest.mark.parametrize("size", [(5, 6), (9, 10)])  # below and above DFormer's 7×7 pooled grid
def test_output_shape_and_finite(name, size):
    torch.manual_seed(0)
    m = make_fusion(name, C)
    rgb, depth = _inputs(h=size[0], w=size[1])
    out = m(rgb, depth)
    assert out.shape == rgb.shape
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("name", sorted(FUSIONS))
def test_gradient_reaches_every_parameter(name):
    torch.manual_seed(0)
    m = make_fusion(name, C)
    rgb, depth = _inputs()
    rgb.requires_grad_(True)
    depth.requires_grad_(True)
    m(rgb, depth).pow(2).mean().backward()
    for pname, p in m.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, f"{name}: {pname} got no gradient"
    assert rgb.grad.abs().sum() > 0 and depth.grad.abs().sum() > 0


@pytest.mark.parametrize("name", sorted(FUSIONS))
def test_depth_input_changes_output(name):
    torch.manual_seed(0)
    m = make_fusion(name, C).eval()
    rgb, depth = _inputs()
    _, other = _inputs(seed=1)
    with torch.no_grad():
        assert (m(rgb, depth) - m(rgb, other)).abs().amax() > 1e-4


@pytest.mark.parametrize("name", sorted(FUSIONS))
def test_mismatched_features_are_named(name):
    m = make_fusion(name, C)
    with pytest.raises(ValueError, match="matching RGB and depth"):
        m(torch.zeros(1, C, 4, 4), torch.zeros(1, C, 4, 5))


def test_unknown_fusion_lists_the_valid_ones():
    with pytest.raises(KeyError, match="nope") as err:
        make_fusion("nope", C)
    for name in FUSIONS:
        assert name in str(err.value)


def test_registry_holds_both_frameworks_of_the_paper():
    assert FUSIONS["cmx"] is CMXFusion and FUSIONS["dformer"] is DFormerFusion


def test_parameter_counts_are_comparable():
    """At the model's default width (32 channels) the DFormer block costs about what CMX does."""
    counts = {name: sum(p.numel() for p in make_fusion(name, 32).parameters()) for name in FUSIONS}
    print("fusion parameters at C=32:", counts)
    assert counts["cmx"] == 19426  # a change here would break the shipped CMX weights
    assert 0.8 < counts["dformer"] / counts["cmx"] < 1.25


def test_dformer_local_attention_is_depth_gated():
    """A depth change confined to one pixel moves the output most near that pixel (the local
    depth-wise attention), yet reaches far pixels too (the pooled global attention)."""
    torch.manual_seed(0)
    m = DFormerFusion(C).eval()
    rgb, depth = _inputs(b=1, h=12, w=12)
    moved = depth.clone()
    moved[0, :, 6, 6] += 3.0
    with torch.no_grad():
        diff = (m(rgb, moved) - m(rgb, depth)).abs().amax(1)[0]  # [h, w]
    assert diff[6, 6] > diff[0, 0]
    assert diff[0, 0] > 0  # beyond the 7×7 kernel: only the global path can carry it
