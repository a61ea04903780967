"""Hand-drawn support labels in the few-shot stack: ignored (255) support pixels in every head's summary
and loss, teacher pseudo labels (ncl.labels) and the support label model of the evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from ncl_helpers import easy_frames, tiny_model

import ncl.evaluate as ev
from envs.annotation import IGNORE, LabelModelConfig
from ncl.adapt import AdaptConfig, adapt, to_tensors
from ncl.data import FrameArrays
from ncl.evaluate import EvalConfig, evaluate, sample_episodes, teacher_frame
from ncl.heads.bam import summarise_support
from ncl.heads.cwt import fit_classifier
from ncl.heads.prototype import pool_prototypes
from ncl.labels import pseudo_labels
from ncl.prototypes import cell_shares, cross_entropy
from ncl.tables import markdown

METHODS = ("ncl", "vision", "panet", "cwt", "bam")


def _cells(c=3, h=4, w=5, seed=0):
    """Features [1, 1, C, h, w] and a mask at feature resolution (so a cell is a pixel) with 0, 1 and 255."""
    g = torch.Generator().manual_seed(seed)
    feat = torch.randn(1, 1, c, h, w, generator=g)
    mask = (torch.rand(1, 1, h, w, generator=g) > 0.5).long()
    mask[0, 0, 1:3, 1:4] = IGNORE
    return feat, mask


# -- ignored pixels in the support summaries and losses ----------------------------------------------


def test_cell_shares_count_only_their_own_class():
    mask = torch.tensor([[1, 0, IGNORE, IGNORE], [1, 1, 0, IGNORE]]).view(1, 1, 2, 4)
    free, obstacle = cell_shares(mask, (1, 2))
    assert torch.equal(free, torch.tensor([[[[0.75, 0.0]]]]))
    assert torch.equal(obstacle, torch.tensor([[[[0.25, 0.25]]]]))
    exact = (torch.rand(2, 3, 24, 32) > 0.5).long()  # no 255: exactly (frac, 1 − frac)
    free, obstacle = cell_shares(exact, (6, 8))
    assert torch.equal(obstacle, 1.0 - free)


@pytest.mark.parametrize("pool", ["gap", "local"])
def test_prototypes_are_averages_over_the_labelled_pixels(pool):
    feat, mask = _cells()
    protos = pool_prototypes(feat, mask, pool, grid=2)
    f = feat[0, 0].flatten(1)  # [C, hw]
    m = mask.flatten()
    assert torch.allclose(protos.pos[0, 0], f[:, m == 1].mean(1), atol=1e-6)
    assert torch.allclose(protos.neg[0, 0], f[:, m == 0].mean(1), atol=1e-6)
    # the same as a mask whose ignored pixels belong to the other class, for each polarity
    as_obstacle = mask.masked_fill(mask == IGNORE, 0)
    as_free = mask.masked_fill(mask == IGNORE, 1)
    assert torch.equal(protos.pos, pool_prototypes(feat, as_obstacle, pool, grid=2).pos)
    assert torch.allclose(protos.neg, pool_prototypes(feat, as_free, pool, grid=2).neg, atol=1e-6)


def test_bam_summary_ignores_the_ignored_cells():
    feat, mask = _cells()
    s = summarise_support(feat, *cell_shares(mask, feat.shape[-2:]))
    m = mask.flatten()
    assert torch.equal(s.free_share == 0, torch.as_tensor(m != 1)[None])
    assert torch.equal(s.obstacle_share == 0, torch.as_tensor(m != 0)[None])
    assert torch.allclose(s.obstacle_proto[0, 0], feat[0, 0].flatten(1)[:, m == 0].mean(1), atol=1e-6)


def test_cwt_fit_equals_the_fit_on_the_labelled_cells_alone():
    feat, mask = _cells()
    frac, obstacle = cell_shares(mask, feat.shape[-2:])
    labelled = (mask != IGNORE).float()
    got = fit_classifier(feat, frac, steps=5, lr=1.0, obstacle=obstacle, labelled=labelled)
    keep = mask.flatten() != IGNORE
    sub = feat.flatten(3)[..., keep].unsqueeze(3)  # [1, 1, C, 1, n]: only the labelled cells
    want = fit_classifier(sub, mask.flatten()[keep].float().view(1, 1, 1, -1), steps=5, lr=1.0)
    assert torch.allclose(got, want, atol=1e-5)


def test_cross_entropy_skips_ignored_pixels_and_all_ignored_is_zero():
    torch.manual_seed(0)
    logits = torch.randn(2, 2, 4, 5, requires_grad=True)
    target = (torch.rand(2, 4, 5) > 0.5).long()
    assert torch.equal(cross_entropy(logits, target), F.cross_entropy(logits, target))  # no 255: as ever
    target[:, 1:3] = IGNORE
    keep = target != IGNORE
    want = F.cross_entropy(logits.permute(0, 2, 3, 1)[keep], target[keep])
    assert torch.allclose(cross_entropy(logits, target), want)
    none = cross_entropy(logits, torch.full_like(target, IGNORE))
    assert none.item() == 0.0
    none.backward()
    assert torch.equal(logits.grad, torch.zeros_like(logits))


def _kept_ce(logits, target):
    keep = target != IGNORE
    return F.cross_entropy(logits.permute(0, 2, 3, 1)[keep], target[keep])


@pytest.mark.parametrize("method", METHODS)
def test_head_losses_skip_ignored_query_pixels(method):
    torch.manual_seed(0)
    model = tiny_model(method).train()
    rgb, scan, mask = easy_frames(3, seed=1)
    r, s, m = to_tensors(rgb, scan, mask)
    feat = model.features(r, s)
    s_feat, s_mask, q_feat, exact = feat[:2].unsqueeze(0), m[:2].unsqueeze(0), feat[2:], m[2:]
    q = exact.clone()
    q[:, :5] = IGNORE
    loss, logits = model.episode_loss(s_feat, s_mask, q_feat, q)
    loss0, logits0 = model.episode_loss(s_feat, s_mask, q_feat, exact)
    assert torch.isfinite(loss) and torch.equal(logits, logits0)
    if method == "bam":  # final + meta + (in pretraining) base cross-entropies, each over the kept pixels
        head = model.head
        support = head.summarise(s_feat, s_mask).expand(1)
        parts = [head.upsample(x) for x in head.predict(q_feat, support)]
        assert torch.allclose(loss, sum(_kept_ce(p, q) for p in parts), atol=1e-6)
    else:  # the query cross-entropy over the kept pixels, + PANet's PAR term (which reads no query mask)
        rest = loss0 - F.cross_entropy(logits0, exact)
        assert torch.allclose(loss, _kept_ce(logits, q) + rest, atol=1e-6)
        if method != "panet":
            assert torch.allclose(rest, torch.zeros(()), atol=1e-7)


@pytest.mark.parametrize("method", METHODS)
def test_an_all_ignored_support_adapts_without_nan(method):
    torch.manual_seed(0)
    model = tiny_model(method)
    rgb, scan, mask = easy_frames(3, seed=2)
    ignored = np.full_like(mask, IGNORE)
    a = adapt(model, rgb[:2], scan[:2], ignored[:2], AdaptConfig(epochs=3, lr=1e-2, warmup_epochs=1))
    assert all(np.isfinite(a.losses))
    r, s, _ = to_tensors(rgb[2:], scan[2:])
    assert torch.isfinite(a.logits(r, s)).all()
    for t in a.support._tensors().values():
        assert torch.isfinite(t).all()


def test_adapt_refuses_other_mask_values():
    model = tiny_model("vision")
    rgb, scan, mask = easy_frames(1)
    with pytest.raises(ValueError, match="255"):
        adapt(model, rgb, scan, mask + 1, AdaptConfig(epochs=0))


# -- teacher pseudo labels -----------------------------------------------------------------------------


def test_pseudo_labels_ignore_the_teachers_unsure_pixels():
    torch.manual_seed(0)
    model = tiny_model("ncl")
    rgb, scan, mask = easy_frames(4, seed=3)
    teacher = adapt(model, rgb[:1], scan[:1], mask[:1], AdaptConfig(epochs=10, lr=1e-2, warmup_epochs=1))
    prob = teacher.probabilities(rgb[1:], scan[1:], batch=2)
    assert prob.shape == (3, 2) + mask.shape[1:] and np.allclose(prob.sum(1), 1.0, atol=1e-6)
    pred = teacher.predict(rgb[1:], scan[1:])
    assert np.array_equal(pseudo_labels(teacher, rgb[1:], scan[1:], 0.5), pred)  # max prob ≥ 0.5 always
    conf = float(np.median(prob.max(1)))
    lab = pseudo_labels(teacher, rgb[1:], scan[1:], conf, batch=2)
    unsure = prob.max(1) < conf
    assert 0 < unsure.sum() < unsure.size
    assert np.array_equal(lab == IGNORE, unsure)
    assert np.array_equal(lab[~unsure], pred[~unsure])


# -- the evaluation's support label model --------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny(tiny_dataset):
    return FrameArrays(tiny_dataset[0])


def _cfg(**kw):
    base = dict(shots=(1, 2), seeds=1, episodes_per_domain=1, queries=3, min_gap=2, adapt=AdaptConfig(epochs=0))
    return EvalConfig(**{**base, **kw})


def _models():
    torch.manual_seed(0)
    a = tiny_model("ncl_-h-w", width=64, height=48)
    torch.manual_seed(1)
    return {"ncl_-h-w": a, "vision": tiny_model("vision", width=64, height=48)}


def _spy(monkeypatch):
    seen = []
    real = ev.adapt

    def spy(model, rgb, scan, mask, config):
        seen.append((model, mask.copy()))
        return real(model, rgb, scan, mask, config)

    monkeypatch.setattr(ev, "adapt", spy)
    return seen


def test_exact_labels_give_the_supports_and_numbers_of_before(tiny, monkeypatch):
    models = _models()
    a = evaluate(models, tiny, _cfg(adapt=AdaptConfig(epochs=2, lr=1e-2)))
    seen = _spy(monkeypatch)
    b = evaluate(models, tiny, _cfg(adapt=AdaptConfig(epochs=2, lr=1e-2), labels=LabelModelConfig(kind="exact")))
    eps = sample_episodes(tiny, _cfg(), 0)
    want = [tiny.mask[ep.support[:k]] for _ in models for k in (1, 2) for ep in eps]
    assert len(seen) == len(want) and all(np.array_equal(m, w) for (_, m), w in zip(seen, want))
    for name in models:
        for k in (1, 2):
            assert a["results"][name][k]["per_seed_miou"] == b["results"][name][k]["per_seed_miou"]
    st = b["support_labels"]
    assert st["kind"] == "exact" and st["stats"][1]["ignore_fraction"] == st["stats"][1]["error_fraction"] == 0
    assert "Support labels" not in markdown(b)


def test_polygon_supports_are_shared_by_every_method_and_recorded(tiny, monkeypatch):
    seen = _spy(monkeypatch)
    models = _models()
    cfg = _cfg(labels=LabelModelConfig(kind="polygon", scale=0.5, miss_prob=1.0))
    rep = evaluate(models, tiny, cfg)
    eps = sample_episodes(tiny, cfg, 0)
    per_model = {name: [m for mod, m in seen if mod is model] for name, model in models.items()}
    a, b = per_model.values()
    assert len(a) == len(b) == 2 * len(eps) and all(np.array_equal(x, y) for x, y in zip(a, b))
    for one, two in zip(a[: len(eps)], a[len(eps) :]):  # the 1-shot support is the first 2-shot frame
        assert np.array_equal(one[0], two[0])
    assert any((m == IGNORE).any() for m in a) and set(np.unique(np.concatenate([m.ravel() for m in a]))) <= {
        0,
        1,
        IGNORE,
    }
    st = rep["support_labels"]
    assert st["kind"] == "polygon" and st["scale"] == 0.5 and set(st["stats"]) == {1, 2}
    for k in (1, 2):
        assert 0 < st["stats"][k]["ignore_fraction"] < 1 and st["stats"][k]["pixels"] == k * len(eps) * 64 * 48
    assert rep["support_labels"]["stats"][2]["error_fraction"] is not None
    # a rerun annotates the same way (the annotation stream is the episode's)
    assert evaluate(models, tiny, cfg)["support_labels"]["stats"] == st["stats"]
    text = markdown(rep)
    assert "support labels: polygons at 0.5×" in text and "Support labels against the exact ones: 1-shot:" in text
    assert markdown(json.loads(json.dumps(rep))) == text  # the JSON report reads back the same


def test_pseudo_supports_come_from_a_teacher_adapted_on_an_extra_frame(tiny, monkeypatch):
    seen = _spy(monkeypatch)
    models = _models()
    cfg = _cfg(labels=LabelModelConfig(kind="pseudo", teacher="ncl_-h-w", confidence=0.5))
    rep = evaluate(models, tiny, cfg)
    eps = sample_episodes(tiny, cfg, 0)
    teacher_masks = [m for mod, m in seen if mod is models["ncl_-h-w"] and len(m) == 1][: len(eps)]
    for i, ep in enumerate(eps):
        t = teacher_frame(tiny, ep, cfg, 0, i)
        assert t not in set(ep.support) | set(ep.queries) and tiny.building[t] == ep.building
        drive = tiny.buildings[ep.building].tolist()
        others = [f for f in drive if f not in set(ep.support) | set(ep.queries)]
        gap = {f: min(abs(drive.index(f) - drive.index(q)) for q in ep.queries) for f in others}
        if max(gap.values()) > cfg.min_gap:  # away from the queries where the drive allows it
            assert gap[t] > cfg.min_gap
        assert np.array_equal(teacher_masks[i], tiny.mask[[t]])  # the teacher learns from an exact label
    students = [m for mod, m in seen if mod is models["vision"]]
    assert len(students) == 2 * len(eps)
    assert rep["support_labels"]["teacher"] == "ncl_-h-w" and rep["support_labels"]["teacher_adapt_seconds"] >= 0
    assert rep["support_labels"]["stats"][1]["ignore_fraction"] == 0  # confidence 0.5 keeps every pixel
    with pytest.raises(ValueError, match="teacher"):
        evaluate(models, tiny, _cfg(labels=LabelModelConfig(kind="pseudo", teacher="no_such_method")))
