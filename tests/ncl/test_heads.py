"""The few-shot head interface (ncl.heads): every head implements it, a new head plugs in through the
registry alone, and the shipped weights load into the encoder/head layout."""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from ncl_helpers import TINY, easy_frames, tiny_model
from safetensors import safe_open
from torch import nn

import ncl
from ncl.adapt import AdaptConfig, adapt
from ncl.heads import HEADS, FewShotHead, HeadConfig, Support, register_head
from ncl.heads.prototype import pool_prototypes
from ncl.models import METHODS, FewShotSegmenter, Method, ModelConfig, build_model, register
from ncl.prototypes import cosine_maps
from ncl.weights import load, nest_flat_keys, provenance, save, shipped_path

BUILTIN = ("prototype", "panet", "cwt", "bam")
SHIPPED = ("ncl", "vision", "panet", "cwt", "bam")
# parameter_counts() of the shipped models, (trainable in adaptation, total)
SHIPPED_COUNTS = {
    "ncl": (48466, 73076),
    "vision": (15106, 20290),
    "panet": (33360, 57970),
    "cwt": (4419, 62389),
    "bam": (21736, 89020),
}


def _support_and_query(b=2, k=2, c=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.randn(b, k, c, 6, 8, generator=g),
        (torch.rand(b, k, 24, 32, generator=g) > 0.5).long(),
        torch.randn(b, c, 6, 8, generator=g),
        (torch.rand(b, 24, 32, generator=g) > 0.5).long(),
    )


# -- every head satisfies the interface --------------------------------------------------
def test_the_builtin_heads_are_registered():
    assert set(BUILTIN) <= set(HEADS)
    for name in BUILTIN:
        cls = HEADS[name]
        assert cls.name == name and issubclass(cls, FewShotHead) and cls.__doc__
        assert dataclasses.is_dataclass(cls.config_class) and issubclass(cls.config_class, HeadConfig)


@pytest.mark.parametrize("name", BUILTIN)
def test_head_interface(name):
    torch.manual_seed(0)
    head = HEADS[name](HEADS[name].config_class(), 8, (24, 32))
    s_feat, s_mask, q_feat, q_mask = _support_and_query()
    support = head.summarise(s_feat, s_mask)
    assert isinstance(support, Support) and support.batch == 2
    logits = head.logits(q_feat, support)
    assert logits.shape == (2, 2, 24, 32) and torch.isfinite(logits).all()
    # one support set shared by a batch of queries: the same logits as that set given per query
    one = head.summarise(s_feat[:1], s_mask[:1])
    shared = head.logits(q_feat, one.expand(2))
    assert torch.allclose(shared[0], head.logits(q_feat[:1], one)[0], atol=1e-6)
    with pytest.raises(ValueError, match="cannot serve 3 queries"):
        support.expand(3)
    loss, out = head.loss(s_feat, s_mask, q_feat, q_mask)
    assert loss.dim() == 0 and torch.isfinite(loss) and out.shape == (2, 2, 24, 32)
    loss, _ = head.loss(s_feat[:1], s_mask[:1], q_feat, q_mask)  # a shared support set
    assert torch.isfinite(loss)
    for k in (1, 3):
        adapt_loss = head.adaptation_loss(q_feat.repeat(2, 1, 1, 1)[:k], q_mask.repeat(2, 1, 1)[:k])
        assert adapt_loss is None or (adapt_loss.dim() == 0 and torch.isfinite(adapt_loss))
    assert (head.adaptation_loss(q_feat[:1], q_mask[:1]) is None) == (name == "bam")  # BAM: none at 1-shot


@pytest.mark.parametrize("name", BUILTIN)
def test_head_config_round_trips_through_the_model_config(name):
    config = build_model({"prototype": "ncl", "panet": "panet", "cwt": "cwt", "bam": "bam"}[name], **TINY).config
    assert config.head == name and isinstance(config.head_config, HEADS[name].config_class)
    data = json.loads(json.dumps(config.to_dict()))
    assert data["head"] == name and set(data["head_config"]) == {f.name for f in dataclasses.fields(config.head_config)}
    assert ModelConfig.from_dict(data) == config


def test_head_options_are_flat_options_of_the_method():
    m = build_model("ncl", **TINY, grid=2, hidden=8, negative=False)
    assert (m.config.head_config.grid, m.config.head_config.hidden, m.config.head_config.negative) == (2, 8, False)
    assert build_model("panet", **TINY, par_weight=0.5).config.head_config.par_weight == 0.5
    with pytest.raises(ValueError, match="unknown model option 'grid' for head 'cwt'; valid: .*inner_steps"):
        build_model("cwt", grid=2)
    with pytest.raises(ValueError, match="unknown head 'nope'; valid: .*prototype"):
        ModelConfig(head="nope")
    with pytest.raises(ValueError, match="takes a CWTConfig"):
        ModelConfig(head="cwt", head_config=HEADS["bam"].config_class())
    with pytest.raises(ValueError, match="pool"):
        build_model("ncl", pool="max")


# -- no string branches: a new head needs only the registry ---------------------------------
@dataclass(frozen=True)
class MeanConfig(HeadConfig):
    """The test head's cosine temperature."""

    scale: float = 1.0


class MeanHead(FewShotHead):
    """A minimal head: global prototypes, scaled cosine maps, a learned 1×1 mixing of the two maps."""

    config_class = MeanConfig

    def __init__(self, config: MeanConfig, channels: int, image_size: tuple[int, int]):
        super().__init__(config, channels, image_size)
        self.mix = nn.Conv2d(2, 2, 1)

    def summarise(self, support_feat, support_mask):
        return pool_prototypes(support_feat, support_mask, "gap")

    def logits(self, query_feat, support):
        maps = torch.cat([cosine_maps(query_feat, support.neg), cosine_maps(query_feat, support.pos)], 1)
        return self.upsample(self.mix(maps * self.config.scale))


@pytest.fixture
def mean_head():
    register_head("test_mean")(MeanHead)
    register(
        Method(
            "test_mean",
            "test: a minimal custom head",
            {"head": "test_mean", "scale": 2.0},
            ("encoder.depth", "head.mix"),
        )
    )
    yield "test_mean"
    del HEADS["test_mean"], METHODS["test_mean"]


def test_a_custom_head_runs_end_to_end(mean_head, tmp_path):
    torch.manual_seed(0)
    model = build_model(mean_head, **TINY)
    assert isinstance(model.head, MeanHead) and model.config.head_config == MeanConfig(scale=2.0)
    mix = sum(p.numel() for p in model.head.mix.parameters())
    depth = sum(p.numel() for p in model.encoder.depth.parameters())
    assert model.parameter_counts()[0] == mix + depth
    rgb, scan, mask = easy_frames(4)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    adapted = adapt(model, rgb[:2], scan[:2], mask[:2], AdaptConfig(epochs=3, lr=1e-2, warmup_epochs=1))
    assert len(adapted.losses) == 3 and all(np.isfinite(adapted.losses))
    changed = {k for k, v in adapted.model.state_dict().items() if not torch.equal(v, before[k])}
    assert changed and all(k.startswith(("head.mix.", "encoder.depth.")) for k in changed)
    pred = adapted.predict(rgb[2:], scan[2:])
    assert pred.shape == (2, 24, 32) and set(np.unique(pred)) <= {0, 1}
    again = load(save(adapted.model, tmp_path / "mean.safetensors"))
    assert again.config == model.config
    assert all(torch.equal(a, b) for a, b in zip(adapted.model.state_dict().values(), again.state_dict().values()))


def test_no_head_name_branches_in_ncl():
    """Heads differ by class, never by comparing a head name with a string literal."""
    branch = re.compile(r"""\bhead\w*\s*(==|!=)\s*["']|\bhead\w*\s+(not\s+)?in\s*[(\[{]\s*["']""")
    root = Path(ncl.__file__).parent
    hits = [
        f"{p.relative_to(root)}:{i}"
        for p in root.rglob("*.py")
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if branch.search(line)
    ]
    assert not hits, hits


def test_segmenter_rejects_a_head_that_is_not_its_configs():
    model = tiny_model("ncl")
    other = tiny_model("cwt")
    with pytest.raises(ValueError, match="not the config's 'prototype' head"):
        FewShotSegmenter(model.encoder, other.head, model.config)


# -- the shipped weights load into the new layout --------------------------------------------
@pytest.mark.parametrize("method", SHIPPED)
def test_shipped_weights_load_through_the_key_remap(method):
    with safe_open(str(shipped_path(method)), framework="pt") as f:
        stored, meta = set(f.keys()), f.metadata()
    model = FewShotSegmenter.from_config(ModelConfig.from_dict(json.loads(meta["config"])))
    expected = set(model.state_dict())
    renamed = set(nest_flat_keys(dict.fromkeys(stored)))
    assert renamed == expected, (sorted(renamed - expected)[:3], sorted(expected - renamed)[:3])
    loaded = load(method)  # strict: no missing or unexpected keys
    assert loaded.parameter_counts() == SHIPPED_COUNTS[method]
    # the provenance file's model entry (same flat layout) reads as the same config
    assert ModelConfig.from_dict(provenance(method)["model"]) == loaded.config == model.config


def test_flat_configs_map_to_each_head():
    heads = {m: load(m).config for m in SHIPPED}
    assert {m: c.head for m, c in heads.items()} == {
        "ncl": "prototype",
        "vision": "prototype",
        "panet": "panet",
        "cwt": "cwt",
        "bam": "bam",
    }
    assert heads["ncl"].head_config == HEADS["prototype"].config_class(pool="local", grid=3, negative=True, hidden=32)
    assert heads["panet"].head_config == HEADS["panet"].config_class(scale=20.0, par_weight=1.0)
    assert heads["cwt"].head_config == HEADS["cwt"].config_class(inner_steps=10, inner_lr=1.0)
    assert heads["bam"].head_config == HEADS["bam"].config_class(hidden=32)
    with pytest.raises(ValueError, match="head = 'mystery'.*valid there: decoder, cosine, cwt, bam"):
        ModelConfig.from_dict({"head": "mystery", "grid": 3})
