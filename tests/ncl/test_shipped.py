"""The shipped weights: small safetensors with provenance, and a stated mIoU on a fixed set.

The fixed set is one novel building (lab, seed 99, 40 frames at 160×120, realistic sensors)
generated here;
each method is adapted 1-shot with the paper's protocol on its first frame and predicts the
other 39. The floors are the mIoUs measured when the weights were shipped
(`python -m pytest tests/ncl/test_shipped.py -s` prints them) minus a 3-point margin for
numerical differences across machines.
"""

from __future__ import annotations

import pytest
import torch

from envs.dataset import DatasetConfig, generate
from ncl.adapt import AdaptConfig, adapt
from ncl.data import FrameArrays
from ncl.metrics import SegMetrics
from ncl.weights import load, provenance, shipped_path

# Measured 2026-12-16 with the weights shipped then (pretrained on the realistic standard base set;
# printed by this test with -s; cwt and bam after BAM's leave-one-out adaptation, i.e. BAM 1-shot is
# not trained at test time).
STATED_MIOU = {"ncl": 98.14, "vision": 90.77, "panet": 97.52, "cwt": 97.07, "bam": 97.41}
# The same to full precision with one torch thread (this project's 2-core x86_64 machine): a
# refactor of the segmenters must reproduce them. The tolerance (0.01 points, under a hundred
# pixels of the 40-frame set) absorbs the last-bit differences of torch's CPU kernels between
# processors. Re-recorded on 2026-12-17 for generator 1.1: the base controller's anti-windup
# moves the recording robot, so the fixed set's frames moved (ncl 98.135 -> 98.125, vision
# 90.765 -> 90.780, panet 97.517 -> 97.204, cwt 97.070 -> 97.063, bam 97.408 -> 97.463).
RECORDED_MIOU = {
    "ncl": 98.12510827023202,
    "vision": 90.77986068074597,
    "panet": 97.204403971627,
    "cwt": 97.06288965768692,
    "bam": 97.46329275582201,
}
# The shipped weights' own test set: the default (realistic) sensors, as their pretraining data.
FIXED = DatasetConfig(domains="lab", samples=40, resolution=(160, 120), seed=99, samples_per_shard=40)


@pytest.fixture(scope="module")
def fixed_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("fixed") / "lab"
    generate(FIXED, out, workers=1)
    return FrameArrays(out)


@pytest.mark.parametrize("method", sorted(STATED_MIOU))
def test_shipped_weights_are_small_safetensors_with_provenance(method):
    path = shipped_path(method)
    assert path.is_file(), f"shipped weights for {method} are missing: run `ncl-nav fss pretrain --method {method}`"
    assert path.stat().st_size < 5e6
    prov = provenance(method)
    for key in ("command", "pretrain", "data", "date", "figures", "params"):
        assert key in prov, f"{method} provenance lacks {key}"
    assert prov["pretrain"]["method"] == method and "seed" in prov["pretrain"]
    assert prov["data"]["sensors"] == "realistic"  # pretrained on the default sensors
    assert prov["params"]["total"] == load(method).parameter_counts()[1]
    model = load(method)
    assert model.config.method == method and (model.config.width, model.config.height) == (160, 120)


@pytest.mark.parametrize("method", sorted(STATED_MIOU))
def test_shipped_weights_reach_the_stated_miou(method, fixed_set):
    model = load(method)
    d = fixed_set
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        adapted = adapt(model, d.rgb[:1], d.scan[:1], d.mask[:1], AdaptConfig())
        m = SegMetrics()
        m.update(adapted.predict(d.rgb[1:], d.scan[1:]), d.mask[1:], d.labels[1:])
    finally:
        torch.set_num_threads(threads)
    r = m.result()
    assert r["miou"] == pytest.approx(RECORDED_MIOU[method], abs=0.01)
    print(f"{method}: fixed-set 1-shot mIoU {r['miou']:.2f}, chair-leg recall {r['chair_leg_recall']:.1f}")
    assert r["miou"] >= STATED_MIOU[method] - 3.0
