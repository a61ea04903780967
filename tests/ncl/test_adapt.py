"""The adaptation schedule, and a tiny adaptation that measurably improves IoU."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ncl_helpers import easy_frames, tiny_model

from ncl.adapt import AdaptConfig, WarmUpPolyLR, adapt, to_tensors
from ncl.metrics import SegMetrics


def test_warmup_poly_lr_values():
    """DFormer's schedule by hand: lr·t/5 for t < 5, then lr·(1 - t/120)^0.9."""
    opt = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=6e-5)
    sched = WarmUpPolyLR(opt, total=120, warmup=5, power=0.9)
    lrs = []
    for _ in range(120):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == 0.0
    assert lrs[2] == pytest.approx(6e-5 * 2 / 5)
    assert lrs[5] == pytest.approx(6e-5 * (115 / 120) ** 0.9)  # = 0.9625 × lr, not 1.0
    assert lrs[60] == pytest.approx(6e-5 * 0.5**0.9)
    assert lrs[-1] == pytest.approx(6e-5 * (1 / 120) ** 0.9)
    assert all(b <= a for a, b in zip(lrs[5:], lrs[6:]))


def test_warmup_poly_lr_rejects_bad_lengths():
    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    with pytest.raises(ValueError, match="warmup"):
        WarmUpPolyLR(opt, total=3, warmup=5)


def test_paper_defaults_and_bounds():
    c = AdaptConfig()
    assert (c.epochs, c.lr, c.weight_decay, c.warmup_epochs, c.power) == (120, 6e-5, 0.01, 5, 0.9)
    with pytest.raises(ValueError, match="epochs = -3"):
        AdaptConfig(epochs=-3)


def test_diverging_adaptation_is_a_clear_error():
    torch.manual_seed(0)
    model = tiny_model("ncl")
    rgb, scan, mask = easy_frames(1)
    with pytest.raises(ValueError, match="too high"):
        adapt(model, rgb, scan, mask, AdaptConfig(epochs=30, lr=1e12, warmup_epochs=0))


def test_adaptation_leaves_the_global_torch_rng_alone():
    model = tiny_model("vision")
    rgb, scan, mask = easy_frames(1)
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    adapt(model, rgb, scan, mask, AdaptConfig(epochs=2))
    assert torch.equal(torch.rand(3), expected)


@pytest.mark.parametrize("method", ["ncl", "vision"])
def test_tiny_adaptation_improves_iou_on_an_easy_episode(method):
    torch.manual_seed(0)
    model = tiny_model(method)
    s_rgb, s_scan, s_mask = easy_frames(2, seed=1)
    q_rgb, q_scan, q_mask = easy_frames(16, seed=2)

    def miou(epochs):
        a = adapt(model, s_rgb, s_scan, s_mask, AdaptConfig(epochs=epochs, lr=2e-2, warmup_epochs=2))
        m = SegMetrics()
        m.update(a.predict(q_rgb, q_scan), q_mask)
        return m.result()["miou"], a

    before, _ = miou(0)
    after, adapted = miou(60)
    assert adapted.losses[-1] < adapted.losses[0]
    assert after > before + 5, (before, after)


def test_a_repeated_scan_reuses_its_depth_feature_and_gives_the_same_bytes():
    # A lidar repeats its scan between revolutions (5.5 Hz scans, 10 Hz steps): the adapted
    # model keeps the last one-scan depth feature. Reusing it must change nothing.
    torch.manual_seed(0)
    adapted = adapt(tiny_model("ncl"), *easy_frames(1), AdaptConfig(epochs=2))
    rgb, scan, _ = easy_frames(3, seed=4)
    depth = adapted.model.encoder.depth
    calls = []
    handle = depth.register_forward_hook(lambda *_: calls.append(1))
    try:
        first = [adapted.predict(rgb[i : i + 1], scan[:1]) for i in range(3)]  # one scan, three images
        adapted.predict(rgb[:1], scan[1:2])
    finally:
        handle.remove()
    assert len(calls) == 2  # the first scan once, then the new one
    model = adapted.model
    for i, got in enumerate(first):
        r, s, _ = to_tensors(rgb[i : i + 1], scan[:1])
        with torch.no_grad():
            lo = model.head.logits(model.features(r, s), adapted.support.expand(1))
        assert np.array_equal(got[0], (lo[0, 1] > lo[0, 0]).to(torch.uint8).numpy())
