"""Model contracts for every registered method, and the two-stage depth module's attention."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ncl_helpers import easy_frames, tiny_model

from ncl.adapt import AdaptConfig, adapt
from ncl.encoders import DepthAttention
from ncl.models import METHODS, build_model


def _episode(b=2, k=2, h=24, w=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.rand(b, k, 3, h, w, generator=g),
        torch.rand(b, k, 360, generator=g) * 5,
        (torch.rand(b, k, h, w, generator=g) > 0.5).long(),
        torch.rand(b, 3, h, w, generator=g),
        torch.rand(b, 360, generator=g) * 5,
    )


@pytest.mark.parametrize("method", sorted(METHODS))
def test_forward_shapes_and_finite(method):
    torch.manual_seed(0)
    model = tiny_model(method)
    logits = model(*_episode())
    assert logits.shape == (2, 2, 24, 32)
    assert torch.isfinite(logits).all()


@pytest.mark.parametrize("method", sorted(METHODS))
def test_adaptation_trains_exactly_the_trainable_modules(method):
    torch.manual_seed(0)
    model = tiny_model(method)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    rgb, scan, mask = easy_frames(2)
    adapted = adapt(model, rgb, scan, mask, AdaptConfig(epochs=3, lr=1e-2, warmup_epochs=1))
    trainable = {f"{path}." for path in METHODS[method].trainable if model.get_submodule(path) is not None}
    assert trainable, "every method trains something during adaptation"
    for k, v in adapted.model.state_dict().items():
        changed = not torch.equal(v, before[k])
        if any(k.startswith(t) for t in trainable):
            assert changed, f"{method}: trainable {k} did not change"
        else:
            assert not changed, f"{method}: frozen {k} changed"
    # the pretrained model itself is never modified by adaptation
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())
    assert all(np.isfinite(adapted.losses))


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_trainable_parameter_gets_gradient(method):
    torch.manual_seed(0)
    model = tiny_model(method)
    s_rgb, s_scan, s_mask, q_rgb, q_scan = _episode()
    b, k = s_rgb.shape[:2]
    s_feat = model.features(s_rgb.flatten(0, 1), s_scan.flatten(0, 1)).unflatten(0, (b, k))
    loss, _ = model.episode_loss(s_feat, s_mask, model.features(q_rgb, q_scan), s_mask[:, 0])
    loss.backward()
    for mod in model.trainable_modules():
        for name, p in mod.named_parameters():
            assert p.grad is not None and p.grad.abs().sum() > 0, f"{method}: {name} got no gradient"


def test_parameter_split_reported():
    ncl = tiny_model("ncl")
    trainable, total = ncl.parameter_counts()
    depth = sum(p.numel() for p in ncl.encoder.depth.parameters())
    dec = sum(p.numel() for p in ncl.head.decoder.parameters())
    assert trainable == depth + dec and 0 < trainable < total
    vision = tiny_model("vision")
    assert vision.encoder.depth is None and vision.encoder.fusion is None
    assert vision.parameter_counts()[0] == sum(p.numel() for p in vision.head.decoder.parameters())


def _depth(**kw):
    torch.manual_seed(0)
    return DepthAttention(360, rows=6, cols=8, channels=8, dim=8, row_dim=4, heads=2, **kw)


def test_vertical_output_varies_down_each_column():
    out = _depth()(torch.rand(3, 360) * 5)
    assert out.shape == (3, 8, 6, 8)
    spread = out.std(dim=2)  # over rows, per (batch, channel, column)
    assert (spread.amax(dim=1) > 1e-3).all(), "some column is constant down its height"


def test_vertical_stage_is_real_attention_across_rows():
    """Perturbing one row's embedding changes the *other* rows: rows attend to each other
    (with a single key the softmax would be 1 and rows could not interact)."""
    m = _depth()
    scan = torch.rand(1, 360) * 5
    base = m(scan)
    with torch.no_grad():
        m.row_embed[0] += torch.tensor([1.0, -1.0, 0.5, 0.0])  # not a uniform shift: LayerNorm would cancel it
    moved = (m(scan) - base).abs()
    assert moved[:, :, 1:].amax() > 1e-4
    # ... and the −W ablation has no row stage at all (tests/ncl/test_depth_ablation.py)
    assert not hasattr(_depth(vertical=False), "row_embed")


def test_horizontal_stage_mixes_beams_into_columns():
    m = _depth()
    scan = torch.full((1, 360), 3.0)
    base = m.columns(scan)
    scan2 = scan.clone()
    scan2[0, 100] = 0.5  # one beam changes
    moved = (m.columns(scan2) - base).abs().amax(dim=2)[0]
    assert (moved > 1e-6).all(), "every column's query attends over all beams"


def test_every_depth_attention_parameter_gets_gradient():
    m = _depth()
    m(torch.rand(2, 360) * 5).pow(2).sum().backward()
    for name, p in m.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, f"{name} got no gradient"


def test_bad_inputs_are_named():
    model = tiny_model("ncl")
    with pytest.raises(ValueError, match="360"):
        model.features(torch.rand(1, 3, 24, 32), torch.rand(1, 359))
    with pytest.raises(ValueError, match="32"):
        model.features(torch.rand(1, 3, 24, 30), torch.rand(1, 360))
    with pytest.raises(ValueError, match="batch"):
        model.features(torch.rand(2, 3, 24, 32), torch.rand(1, 360))
    with pytest.raises(KeyError, match="valid: .*ncl"):
        build_model("nlc")
    with pytest.raises(ValueError, match="multiple of 4"):
        build_model("ncl", width=30, height=24)
    rgb, scan, mask = easy_frames(2)
    with pytest.raises(ValueError, match="support sizes differ"):
        adapt(model, rgb, scan[:1], mask)
    with pytest.raises(ValueError, match="masks"):
        adapt(model, rgb, scan, mask[:, :10])
