"""The CWT and BAM baselines: the model contracts at toy scale, and their parts on hand-made inputs."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import test_models as contract  # the per-method contract tests, called here for the baselines
import torch
from ncl_helpers import easy_frames, tiny_changes, tiny_model

from ncl.adapt import AdaptConfig, adapt, to_tensors
from ncl.heads.bam import BAMEnsemble, gram_distance, gram_matrix, prior_mask, summarise_support
from ncl.heads.cwt import ClassifierWeightTransformer, classify, fit_classifier
from ncl.models import METHODS
from ncl.train import PretrainConfig, pretrain
from ncl.weights import load, save

BASELINES = ("cwt", "bam")


def _features(model, episode):
    s_rgb, s_scan, s_mask, q_rgb, q_scan = episode
    b, k = s_rgb.shape[:2]
    s_feat = model.features(s_rgb.flatten(0, 1), s_scan.flatten(0, 1)).unflatten(0, (b, k))
    return s_feat, s_mask, model.features(q_rgb, q_scan)


# -- contracts -------------------------------------------------------------------------
@pytest.mark.parametrize("method", BASELINES)
def test_contract_shapes_adaptation_split_and_gradients(method):
    contract.test_forward_shapes_and_finite(method)
    contract.test_adaptation_trains_exactly_the_trainable_modules(method)
    contract.test_every_trainable_parameter_gets_gradient(method)


@pytest.mark.parametrize("method", BASELINES)
def test_registered_with_split_and_counts(method):
    m = METHODS[method]
    model = tiny_model(method)
    assert model.config.method == method and model.config.head == method and m.description
    trainable, total = model.parameter_counts()
    expected = sum(p.numel() for name in m.trainable for p in model.get_submodule(name).parameters())
    assert 0 < trainable == expected < total
    assert model.encoder.depth is not None and model.encoder.fusion is not None  # the shared RGB-D encoder


def test_existing_methods_keep_their_parameters():
    """No baseline module leaks into ncl/vision/panet (their shipped weights load strictly)."""
    for method in ("ncl", "vision", "panet"):
        keys = tiny_model(method).state_dict().keys()
        assert not [k for k in keys if k.split(".")[1] in ("transformer", "meta", "base", "ensemble")]
        # a shipped config (flat, without CWT's fields) loads as the method's own head
        assert load(method).config.head == {"ncl": "prototype", "vision": "prototype", "panet": "panet"}[method]
    assert load("cwt").config.head_config.inner_steps == 10


@pytest.mark.parametrize("method", BASELINES)
def test_episode_loss_with_per_episode_and_shared_support(method):
    torch.manual_seed(0)
    model = tiny_model(method)
    s_feat, s_mask, q_feat = _features(model, contract._episode())
    loss, logits = model.episode_loss(s_feat, s_mask, q_feat, s_mask[:, 1])
    assert loss.dim() == 0 and torch.isfinite(loss) and logits.shape == (2, 2, 24, 32)
    # one support set shared by both queries (the adaptation layout)
    loss, logits = model.episode_loss(s_feat[:1], s_mask[:1], q_feat, s_mask[:, 1])
    assert torch.isfinite(loss) and logits.shape == (2, 2, 24, 32)


@pytest.mark.parametrize("method", BASELINES)
@pytest.mark.parametrize("fill", [0, 1])
def test_empty_support_class_is_finite(method, fill):
    """A support without any obstacle (fill 1) or without any freespace (fill 0)."""
    torch.manual_seed(0)
    model = tiny_model(method)
    s_rgb, s_scan, s_mask, q_rgb, q_scan = contract._episode()
    s_mask = torch.full_like(s_mask, fill)
    assert torch.isfinite(model(s_rgb, s_scan, s_mask, q_rgb, q_scan)).all()
    s_feat, _, q_feat = _features(model, (s_rgb, s_scan, s_mask, q_rgb, q_scan))
    loss, _ = model.episode_loss(s_feat, s_mask, q_feat, s_mask[:, 0])
    loss.backward()
    assert torch.isfinite(loss)
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


@pytest.mark.parametrize("method", BASELINES)
def test_adapt_then_predict_at_toy_scale(method):
    torch.manual_seed(0)
    model = tiny_model(method)
    rgb, scan, mask = easy_frames(3)
    shots = 2 if method == "bam" else 1  # BAM does not train on a single support (next test)
    adapted = adapt(model, rgb[:shots], scan[:shots], mask[:shots], AdaptConfig(epochs=3, lr=1e-2, warmup_epochs=1))
    pred = adapted.predict(rgb[shots:], scan[shots:])
    assert pred.shape == (3 - shots, 24, 32) and pred.dtype == np.uint8 and set(np.unique(pred)) <= {0, 1}
    assert len(adapted.losses) == 3 and all(np.isfinite(adapted.losses))


def test_bam_adapts_leave_one_out_and_not_at_one_shot():
    """A support frame predicting itself would see its own label as BAM's prior mask, so BAM
    adapts each frame from the *other* support frames, and a 1-shot support not at all."""
    torch.manual_seed(0)
    model = tiny_model("bam")
    rgb, scan, mask = easy_frames(3)
    one = adapt(model, rgb[:1], scan[:1], mask[:1], AdaptConfig(epochs=3, lr=1e-2, warmup_epochs=1))
    assert one.losses == []
    assert all(torch.equal(a, b) for a, b in zip(one.model.state_dict().values(), model.state_dict().values()))
    r, s, m = to_tensors(rgb[:2], scan[:2], mask[:2])
    with torch.no_grad():
        feat = model.features(r, s)
        loo = model.adaptation_loss(feat, m)
        swapped = model.episode_loss(feat.flip(0)[:, None], m.flip(0)[:, None], feat, m)[0]
        itself = model.episode_loss(feat[None], m[None], feat, m)[0]
    assert torch.allclose(loo, swapped) and not torch.allclose(loo, itself)
    # every other method keeps the paper's protocol: the support set predicts itself
    ncl = tiny_model("ncl")
    with torch.no_grad():
        feat = ncl.features(r, s)
        assert torch.allclose(ncl.adaptation_loss(feat, m), ncl.episode_loss(feat[None], m[None], feat, m)[0])


def _duck_data(root):
    """Six easy frames in two buildings, shaped as FrameArrays is (what pretrain reads)."""
    rgb, scan, mask = easy_frames(6)
    buildings = {0: np.arange(3), 1: np.arange(3, 6)}
    return SimpleNamespace(rgb=rgb, scan=scan, mask=mask, resolution=(32, 24), root=root, buildings=buildings)


def _pretrain_changes(method):
    """The toy model options pretrain does not take from the data."""
    return {k: v for k, v in tiny_changes(method).items() if k not in ("width", "height", "num_beams")}


@pytest.mark.parametrize("method", BASELINES)
def test_pretrain_steps_and_weights_round_trip(method, tmp_path):
    """ncl.train.pretrain runs unchanged (on a duck-typed FrameArrays) and the result saves/loads."""
    data = _duck_data(tmp_path)
    changes = _pretrain_changes(method)
    torch.manual_seed(0)
    fresh = tiny_model(method)
    model, figures = pretrain(
        data, PretrainConfig(method=method, steps=2, batch=2, log_every=1), log=lambda s: None, **changes
    )
    assert math.isfinite(figures["final_loss"]) and len(figures["history"]) == 2
    if method == "bam":  # the base learner is trained in pretraining (BAM's first stage)
        assert not torch.equal(model.head.base.net[0].weight, fresh.head.base.net[0].weight)
    again = load(save(model, tmp_path / f"{method}.safetensors"))
    assert again.config == model.config
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), again.state_dict().values()))


# -- CWT parts -------------------------------------------------------------------------
def _two_cluster_support():
    """1 shot, C=2, 2×2 cells: freespace cells near (1, 0), obstacle cells near (0, 1)."""
    feat = torch.tensor([[[1.0, 0.9], [0.1, 0.0]], [[0.0, 0.2], [0.8, 1.0]]]).view(1, 1, 2, 2, 2)
    frac = torch.tensor([[1.0, 1.0], [0.0, 0.0]]).view(1, 1, 2, 2)
    return feat, frac


def test_fit_classifier_starts_at_nearest_mean_and_separates_the_support():
    feat, frac = _two_cluster_support()
    weights = fit_classifier(feat, frac, steps=0)
    obst, free = weights[:, :1], weights[:, 1:]
    p_free, p_obst = torch.tensor([0.95, 0.1]), torch.tensor([0.05, 0.9])
    assert torch.allclose(free[0, 0], torch.cat([p_free, -0.5 * p_free.pow(2).sum()[None]]))
    assert torch.allclose(obst[0, 0], torch.cat([p_obst, -0.5 * p_obst.pow(2).sum()[None]]))
    logits = classify(fit_classifier(feat, frac, steps=20, lr=1.0), feat[:, 0])
    assert torch.equal(logits.argmax(1), frac[:, 0].long())
    # the steps lower the support cross-entropy
    target = frac[:, 0].long()
    before = torch.nn.functional.cross_entropy(classify(fit_classifier(feat, frac, 0), feat[:, 0]), target)
    after = torch.nn.functional.cross_entropy(logits, target)
    assert after < before


def test_fit_classifier_gradient_step_matches_autograd():
    torch.manual_seed(0)
    feat, frac = torch.randn(2, 2, 3, 2, 2), torch.rand(2, 2, 2, 2)
    w = fit_classifier(feat, frac, steps=0).clone().requires_grad_(True)
    x = torch.cat([feat.permute(0, 1, 3, 4, 2).reshape(2, 8, 3), torch.ones(2, 8, 1)], -1)
    target = torch.stack([1 - frac.reshape(2, 8), frac.reshape(2, 8)], -1)
    logp = torch.log_softmax(torch.einsum("bnc,bkc->bnk", x, w), -1)
    (-(target * logp).sum(-1).mean(1)).sum().backward()
    step = 0.5 / x.pow(2).sum(-1).mean(1)
    expected = w.detach() - step[:, None, None] * w.grad
    assert torch.allclose(fit_classifier(feat, frac, steps=1, lr=0.5), expected, atol=1e-6)


def test_classifier_weight_transformer_adapts_to_the_query():
    torch.manual_seed(0)
    t = ClassifierWeightTransformer(4)
    weights = torch.randn(1, 2, 5)
    a = t(weights, torch.randn(1, 4, 3, 3))
    b = t(weights, torch.randn(1, 4, 3, 3))
    assert a.shape == (1, 2, 5) and not torch.allclose(a, b)  # query-dependent weights


# -- BAM parts -------------------------------------------------------------------------
def test_gram_distance_is_zero_for_identical_and_rescaled_features():
    torch.manual_seed(0)
    f = torch.randn(2, 4, 3, 5)
    assert torch.allclose(gram_distance(f, f), torch.zeros(2), atol=1e-6)
    scale = torch.tensor([3.0, 0.5, 1.0, 7.0]).view(1, 4, 1, 1)  # the Gram matrix ignores channel scale
    assert torch.allclose(gram_distance(f, f * scale), torch.zeros(2), atol=1e-6)


def test_gram_matrix_and_distance_on_a_hand_computed_pair():
    # query: channel 0 fires on pixel 0, channel 1 on pixel 1 → orthogonal channels, G = I
    q = torch.tensor([[1.0, 0.0], [0.0, 1.0]]).view(1, 2, 1, 2)
    # support: both channels fire on pixel 0 → parallel channels, G = all ones
    s = torch.tensor([[1.0, 0.0], [2.0, 0.0]]).view(1, 2, 1, 2)
    assert torch.allclose(gram_matrix(q)[0], torch.eye(2), atol=1e-6)
    assert torch.allclose(gram_matrix(s)[0], torch.ones(2, 2), atol=1e-6)
    # |I − 1|_F = √2 (two off-diagonal −1s), divided by |1|_F = 2
    assert gram_distance(q, s).item() == pytest.approx(math.sqrt(2) / 2, abs=1e-6)
    # K shots are averaged: one identical shot (0) and the one above (√2/2)
    assert gram_distance(q, torch.stack([q, s], 1)).item() == pytest.approx(math.sqrt(2) / 4, abs=1e-6)


def test_prior_mask_on_a_hand_built_example():
    # C=2 query pixels (1, 0), (0, 1), (1, 1); support cells (1, 0) free, (0, 1) and (−1, 0) obstacle
    query = torch.tensor([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]).view(1, 2, 1, 3)
    bank = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]])
    free_w, obst_w = torch.tensor([[1.0, 0.0, 0.0]]), torch.tensor([[0.0, 1.0, 0.5]])
    r = 1 / math.sqrt(2)
    free = prior_mask(query, bank, free_w, normalise=False)
    assert free.shape == (1, 1, 1, 3)
    assert torch.allclose(free.flatten(), torch.tensor([1.0, 0.0, r]), atol=1e-6)
    # obstacle: max over (0, 1) and (−1, 0): q1 → max(0, −1) = 0, q2 → 1, q3 → max(r, −r) = r
    obst = prior_mask(query, bank, obst_w, normalise=False)
    assert torch.allclose(obst.flatten(), torch.tensor([0.0, 1.0, r]), atol=1e-6)
    # min-max normalised per query: (p − min) / (max − min)
    bank2 = torch.tensor([[[1.0, 1.0]]])  # one cell on the diagonal: sims r, r, 1
    norm = prior_mask(query, bank2, torch.ones(1, 1))
    assert torch.allclose(norm.flatten(), torch.tensor([0.0, 0.0, 1.0]), atol=1e-5)
    # no cell of the class → zero map
    assert torch.equal(prior_mask(query, bank, torch.zeros(1, 3)), torch.zeros(1, 1, 1, 3))


def test_bam_support_holds_prototypes_cells_and_shots():
    feat, frac = _two_cluster_support()
    s = summarise_support(feat, frac)
    assert s.free_proto.shape == s.obstacle_proto.shape == (1, 1, 2) and s.cells.shape == (1, 4, 2)
    assert torch.allclose(s.free_proto[0, 0], torch.tensor([0.95, 0.1]))
    assert torch.allclose(s.obstacle_proto[0, 0], torch.tensor([0.05, 0.9]))
    assert torch.equal(s.cells, feat.permute(0, 1, 3, 4, 2).reshape(1, 4, 2))
    assert torch.equal(s.free_share, frac.reshape(1, 4))
    assert torch.equal(s.shots, feat)  # the per-shot maps the Gram matrices read
    shared = s.expand(3)  # one support set for three queries, without copying
    assert shared.cells.shape == (3, 4, 2) and shared.cells.data_ptr() == s.cells.data_ptr()
    assert shared.shots.shape == (3, 1, 2, 2, 2) and torch.equal(shared.free_share[2], s.free_share[0])


def test_ensemble_starts_as_the_meta_learner_and_uses_distance_and_base():
    torch.manual_seed(0)
    ens = BAMEnsemble()
    meta, base = torch.randn(2, 2, 3, 3), torch.randn(2, 2, 3, 3)
    out = ens(meta, base, torch.tensor([0.2, 0.7]))
    assert torch.allclose(out, meta.softmax(1))  # initialised to pass the meta prediction through
    with torch.no_grad():
        ens.adjust.weight[1, 1] = 1.0  # freespace map shifted by ψ
        ens.merge.weight[0, 1] = 1.0  # base obstacle probability added to the obstacle map
    out = ens(meta, base, torch.tensor([0.2, 0.7]))
    pm, pb = meta.softmax(1), base.softmax(1)
    assert torch.allclose(out[:, 1], pm[:, 1] + torch.tensor([0.2, 0.7]).view(2, 1, 1))
    assert torch.allclose(out[:, 0], pm[:, 0] + pb[:, 0])


def test_bam_base_loss_only_while_the_base_learner_trains():
    torch.manual_seed(0)
    model = tiny_model("bam")
    s_feat, s_mask, q_feat = _features(model, contract._episode())
    s_feat, q_feat = s_feat.detach(), q_feat.detach()
    with_base, _ = model.episode_loss(s_feat, s_mask, q_feat, s_mask[:, 1])
    model.head.base.requires_grad_(False)  # as in adaptation
    without, _ = model.episode_loss(s_feat, s_mask, q_feat, s_mask[:, 1])
    base = torch.nn.functional.interpolate(model.head.base(q_feat), size=(24, 32), mode="bilinear", align_corners=False)
    base_ce = torch.nn.functional.cross_entropy(base, s_mask[:, 1]).item()
    assert with_base.item() == pytest.approx(without.item() + base_ce, rel=1e-5)


def test_interrupted_pretraining_resumes_to_the_same_weights(tmp_path):
    """A run stopped after a checkpoint and restarted ends bit for bit where an uninterrupted one does."""
    data, changes = _duck_data(tmp_path), _pretrain_changes("ncl")
    config = PretrainConfig(method="ncl", steps=6, batch=2, log_every=2)
    whole, _ = pretrain(data, config, log=lambda s: None, **changes)

    class Stop(Exception):
        pass

    ckpt = tmp_path / "run.checkpoint.pt"

    def stop_after_step_4(line):
        if line.startswith("step 4/"):
            raise Stop  # as a kill after the step-4 checkpoint would

    with pytest.raises(Stop):
        pretrain(data, config, log=stop_after_step_4, checkpoint=ckpt, checkpoint_every=2, **changes)
    assert ckpt.is_file()
    lines = []
    resumed, figures = pretrain(data, config, log=lines.append, checkpoint=ckpt, checkpoint_every=2, **changes)
    assert any("resuming" in s and "step 2" in s for s in lines) and not ckpt.exists()
    assert all(torch.equal(a, b) for a, b in zip(whole.state_dict().values(), resumed.state_dict().values()))
    assert len(figures["history"]) == 3


def test_a_model_reads_another_beam_convention():
    """The front 90° of a 0.25° scanner (beam i at 44.75 - 0.25 i degrees): the depth module's beam
    bearings follow the config, and mirroring a scan maps each beam to its mirrored bearing."""
    from ncl.data import mirror_scan

    torch.manual_seed(0)
    model = tiny_model("ncl", num_beams=360, beam_start_deg=44.75, beam_step_deg=-0.25)
    feat = model.encoder.depth.angle_feat
    assert torch.allclose(feat[0], torch.tensor([math.cos(math.radians(44.75)), math.sin(math.radians(44.75))]))
    assert torch.allclose(feat[-1], torch.tensor([math.cos(math.radians(-45.0)), math.sin(math.radians(-45.0))]))
    full = tiny_model("ncl", num_beams=360)
    assert not torch.allclose(full.encoder.depth.angle_feat, feat)
    scan = np.arange(360, dtype=np.float32)
    mirrored = mirror_scan(scan, (44.75, -0.25))
    assert mirrored[0] == 358 and mirrored[179] == 179 and mirrored[359] == 0  # +44.75° ↔ -44.75°, 0° stays
    r, s = torch.rand(2, 3, 24, 32), torch.rand(2, 360) * 5
    assert model.features(r, s).shape == full.features(r, s).shape
