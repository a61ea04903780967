"""The paper's tables: ablation registrations, fusion variants, test-time lidar yaw misregistration,
cross-building support, the paper's numbers and the Fig. 5 layout (toy scale; the CLI end to end is
tests/ncl_nav/cli/test_fss_tables_cli.py)."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
from ncl_helpers import TINY, TINY_HEADS, tiny_model

import ncl.evaluate as ev
from ncl.adapt import AdaptConfig
from ncl.data import FrameArrays
from ncl.encoders import warp_scan_to_columns
from ncl.evaluate import EvalConfig, evaluate, rotate_scan, sample_episodes, yaw_shift
from ncl.fusion import CMXFusion, DFormerFusion
from ncl.heads import PrototypeSupport
from ncl.models import METHODS, canonical_name, get_method, variant_name, with_fusion
from ncl.qualitative import FOV_LEFT, FOV_RIGHT, fig5_figure, scan_profile
from ncl.tables import PAPER, TABLES, paper_row, table_markdown
from ncl.weights import load, save

ABLATIONS = ("ncl_-h-w", "ncl_-h+w", "ncl_+h-w", "ncl_p2p", "ncl_gap", "vision_p2p")


def _model(name, **kw):
    torch.manual_seed(0)
    return tiny_model(name, **kw)


def _top(module):
    return {n.split(".")[0] for n, _ in module.named_parameters()}


# -- registrations --------------------------------------------------------------------------------


def test_every_table_method_is_registered_and_builds():
    for spec in TABLES.values():
        for base, _ in spec.rows:
            assert base in METHODS
    for name in ABLATIONS:
        assert name in METHODS
        logits = _model(name)(
            torch.rand(1, 1, 3, 24, 32),
            torch.rand(1, 1, 360) * 5,
            (torch.rand(1, 1, 24, 32) > 0.5).long(),
            torch.rand(1, 3, 24, 32),
            torch.rand(1, 360) * 5,
        )
        assert logits.shape == (1, 2, 24, 32) and torch.isfinite(logits).all()


def test_depth_ablations_change_only_the_depth_module():
    full, hw, h_w, hw_ = (_model(n) for n in ("ncl", "ncl_-h-w", "ncl_-h+w", "ncl_+h-w"))
    # -H -W: the geometric warp path and nothing learned but the per-pixel projection
    d_full, d_hw, d_h_w, d_hw_ = (m.encoder.depth for m in (full, hw, h_w, hw_))
    assert d_hw.warped and _top(d_hw) == {"lift", "proj"}
    assert d_hw.warp.shape == (TINY["width"] // 4, 360)
    # -H +W: the baseline's warp instead of horizontal attention, vertical attention added
    assert not d_h_w.horizontal and "col_embed" in _top(d_h_w) and "col_attn" not in _top(d_h_w)
    assert d_h_w.row_block.attn is not None and d_h_w.warp.shape == d_hw.warp.shape
    # +H -W: horizontal attention, then the baseline's row duplication (no row stage)
    assert "col_attn" in _top(d_hw_) and "row_block" not in _top(d_hw_)
    assert d_full.row_block.attn is not None and "col_attn" in _top(d_full)
    for m in (hw, h_w, hw_):  # same everything else, same trainable split
        assert m.config.method != "ncl" and get_method(m.config.method).trainable == ("encoder.depth", "head.decoder")
        other = {k for k in m.state_dict() if not k.startswith("encoder.depth.")}
        assert other == {k for k in full.state_dict() if not k.startswith("encoder.depth.")}


def test_p2p_has_no_negative_prototypes():
    full, p2p = _model("ncl"), _model("ncl_p2p")
    assert full.config.head_config.negative and not p2p.config.head_config.negative
    per_polarity = 1 + TINY_HEADS["prototype"]["grid"] ** 2
    assert full.head.decoder.net[0].in_channels == 2 * per_polarity
    assert p2p.head.decoder.net[0].in_channels == per_polarity
    q = torch.rand(2, TINY["channels"], 6, 8)
    pos = torch.rand(2, per_polarity, TINY["channels"])
    neg_a, neg_b = torch.rand_like(pos), torch.rand_like(pos)
    with torch.no_grad():
        a, b = PrototypeSupport(pos, neg_a), PrototypeSupport(pos, neg_b)
        assert torch.equal(p2p.head.logits(q, a), p2p.head.logits(q, b)), "p2p must ignore the negatives"
        assert not torch.allclose(full.head.logits(q, a), full.head.logits(q, b))
    assert p2p.head.summarise(torch.rand(1, 1, TINY["channels"], 6, 8), torch.ones(1, 1, 24, 32)).neg is None
    assert _model("vision_p2p").encoder.depth is None and not _model("vision_p2p").config.head_config.negative


def test_gap_pooling_gives_one_prototype_per_polarity():
    m = _model("ncl_gap")
    feat = torch.rand(1, 1, TINY["channels"], 6, 8)
    support = m.head.summarise(feat, (torch.rand(1, 1, 24, 32) > 0.5).long())
    assert support.pos.shape == support.neg.shape == (1, 1, TINY["channels"])
    assert m.head.decoder.net[0].in_channels == 2
    local = _model("ncl").head.summarise(feat, torch.ones(1, 1, 24, 32))
    assert local.pos.shape[1] == 1 + TINY_HEADS["prototype"]["grid"] ** 2


def test_fusion_variants_by_suffix():
    m = _model("ncl_p2p@dformer")
    assert isinstance(m.encoder.fusion, DFormerFusion) and isinstance(_model("ncl_p2p").encoder.fusion, CMXFusion)
    assert m.config.method == "ncl_p2p" and m.config.fusion == "dformer" and not m.config.head_config.negative
    assert variant_name(m.config) == "ncl_p2p@dformer" and variant_name(_model("ncl_p2p").config) == "ncl_p2p"
    assert canonical_name("ncl@cmx") == "ncl" and with_fusion("ncl", "dformer") == "ncl@dformer"
    assert with_fusion("vision", "dformer") == "vision" and with_fusion("ncl@dformer", "cmx") == "ncl"
    # the fusion is frozen in adaptation: the trainable count is the base method's
    assert m.parameter_counts()[0] == _model("ncl_p2p").parameter_counts()[0]
    assert m.parameter_counts()[1] != _model("ncl_p2p").parameter_counts()[1]
    for bad, msg in (("vision@dformer", "no lidar"), ("ncl@nope", "unknown fusion"), ("nope@cmx", "valid: ")):
        with pytest.raises(KeyError, match=msg):
            get_method(bad)


def test_fusion_variant_round_trips_through_a_weights_file(tmp_path):
    m = _model("ncl_-h-w@dformer")
    back = load(save(m, tmp_path / "ncl_-h-w@dformer.safetensors"))
    assert variant_name(back.config) == "ncl_-h-w@dformer" and back.encoder.depth.warped
    for k, v in m.state_dict().items():
        assert torch.equal(v, back.state_dict()[k])


# -- lidar yaw misregistration ------------------------------------------------------------------


def test_rotate_scan_by_hand():
    scan = np.arange(8, dtype=np.float32)  # 8 beams, 45° apart
    assert rotate_scan(scan, 90.0).tolist() == [2, 3, 4, 5, 6, 7, 0, 1]  # turned left 2 beams
    assert rotate_scan(scan, -45.0).tolist() == [7, 0, 1, 2, 3, 4, 5, 6]
    assert rotate_scan(scan, 0.0) is scan and rotate_scan(scan, 10.0).tolist() == scan.tolist()  # < half a beam
    assert yaw_shift(360, 5) == 5 and yaw_shift(360, 20) == 20 and yaw_shift(720, 10) == 20
    batch = np.stack([scan, scan + 10])
    assert rotate_scan(batch, 45.0)[1].tolist() == [11, 12, 13, 14, 15, 16, 17, 10]


def test_rotation_matches_the_simulator_and_warp_conventions():
    # envs.sensors: a lidar turned 10° left sees an obstacle straight ahead at beam 350
    scan = np.full(360, 5.0, np.float32)
    scan[0] = 1.0
    assert np.flatnonzero(rotate_scan(scan, 10.0) < 2).tolist() == [350]
    # column_weights' yaw_offset_deg undoes it: a warp told the mount offset sees the true scene
    s = torch.arange(1.0, 9.0)[None]
    turned = torch.from_numpy(rotate_scan(s.numpy(), 45.0))
    assert torch.allclose(
        warp_scan_to_columns(turned, 5, 100.0, yaw_offset_deg=45.0), warp_scan_to_columns(s, 5, 100.0)
    )


@pytest.fixture(scope="module")
def tiny(tiny_dataset):
    return FrameArrays(tiny_dataset[0])


def _cfg(**kw):
    return EvalConfig(
        **{
            "shots": (1,),
            "seeds": 1,
            "episodes_per_domain": 1,
            "queries": 3,
            "min_gap": 2,
            "adapt": AdaptConfig(epochs=0),
            **kw,
        }
    )


def test_evaluation_turns_the_scans_it_is_told_to(tiny, monkeypatch):
    seen = []
    real = ev.adapt

    def spy(model, rgb, scan, mask, config):
        seen.append(("support", scan.copy()))
        adapted = real(model, rgb, scan, mask, config)
        predict = adapted.predict
        adapted.predict = lambda r, s, b=64: seen.append(("query", s.copy())) or predict(r, s, b)
        return adapted

    monkeypatch.setattr(ev, "adapt", spy)
    model = {"ncl_-h-w": _model("ncl_-h-w", width=64, height=48)}
    eps = sample_episodes(tiny, _cfg(), 0)
    for frames, yaw in (("all", 20.0), ("query", 20.0)):
        seen.clear()
        rep = evaluate(model, tiny, _cfg(yaw_offset_deg=yaw, yaw_frames=frames))
        assert rep["yaw_shift_beams"] == 20 and rep["yaw_frames"] == frames
        supports = [s for kind, s in seen if kind == "support"]
        queries = [s for kind, s in seen if kind == "query"]
        for ep, s, q in zip(eps, supports, queries):
            assert np.array_equal(q, np.roll(tiny.scan[ep.queries], -20, axis=1))
            want = np.roll(tiny.scan[ep.support[:1]], -20, axis=1) if frames == "all" else tiny.scan[ep.support[:1]]
            assert np.array_equal(s, want)


def test_yaw_offset_leaves_vision_unchanged(tiny):
    models = {"vision": _model("vision", width=64, height=48)}
    a = evaluate(models, tiny, _cfg(adapt=AdaptConfig(epochs=2, lr=1e-2)))["results"]
    b = evaluate(models, tiny, _cfg(adapt=AdaptConfig(epochs=2, lr=1e-2), yaw_offset_deg=90.0))["results"]
    assert a["vision"][1]["per_seed_miou"] == b["vision"][1]["per_seed_miou"]


# -- cross-building support ---------------------------------------------------------------------


def test_cross_support_comes_from_another_building(tiny):
    k = 2
    same = sample_episodes(tiny, _cfg(shots=(1, k)), 0)
    cross = sample_episodes(tiny, _cfg(shots=(1, k), support="cross"), 0)
    xdom = sample_episodes(tiny, _cfg(shots=(1, k), support="cross-domain"), 0)
    assert len(same) == len(cross) == len(xdom) == 2  # one building per domain (office, lab)
    for s, c, x in zip(same, cross, xdom):
        assert s.support_building == s.building and s.support_domain == s.domain
        assert set(s.support) <= set(tiny.buildings[s.building].tolist())
        # identical queries in every setting; only the support moves
        assert s.building == c.building == x.building and np.array_equal(s.queries, c.queries)
        assert np.array_equal(s.queries, x.queries)
        assert c.support_building != c.building and c.support_domain == c.domain
        assert x.support_domain != x.domain and x.support_building != x.building
        for ep in (c, x):
            assert len(ep.support) == k and set(ep.support) <= set(tiny.buildings[ep.support_building].tolist())
            assert set(tiny.building[ep.support]) == {ep.support_building}
            assert str(tiny.domain[ep.support[0]]) == ep.support_domain
            assert not set(ep.support) & set(ep.queries)


def test_cross_support_needs_a_second_building():
    fake = SimpleNamespace(domain=np.array(["lab"] * 30 + ["office"] * 30), building=np.repeat([0, 1], 30))
    fake.buildings = {0: np.arange(30), 1: np.arange(30, 60)}
    assert sample_episodes(fake, _cfg(support="cross-domain"), 0)[0].support_domain == "office"
    with pytest.raises(ValueError, match="another lab building"):
        sample_episodes(fake, _cfg(support="cross"), 0)
    one = SimpleNamespace(domain=np.array(["lab"] * 60), building=np.repeat([0, 1], 30), buildings=fake.buildings)
    assert sample_episodes(one, _cfg(support="cross", episodes_per_domain=2), 0)[0].support_domain == "lab"
    with pytest.raises(ValueError, match="outside lab"):
        sample_episodes(one, _cfg(support="cross-domain"), 0)
    with pytest.raises(ValueError, match="support"):
        _cfg(support="elsewhere")
    with pytest.raises(ValueError, match="yaw_frames"):
        _cfg(yaw_frames="some")


def test_support_draw_fixes_the_episodes_whatever_the_shots(tiny):
    a = sample_episodes(tiny, _cfg(shots=(1, 3)), 1)
    b = sample_episodes(tiny, _cfg(shots=(1,), support_draw=3), 1)
    assert all(np.array_equal(x.support, y.support) and np.array_equal(x.queries, y.queries) for x, y in zip(a, b))
    with pytest.raises(ValueError, match="support_draw"):
        _cfg(shots=(1, 5), support_draw=2)


# -- the paper's numbers and the table layout --------------------------------------------------


def test_paper_numbers_as_printed():
    one_shot = {k: v["1"][2] for k, v in PAPER.items()}
    assert {k: one_shot[k + "@dformer"] for k in ("panet", "cwt", "bam", "ncl")} == {
        "panet": 64.8,
        "cwt": 75.8,
        "bam": 81.47,
        "ncl": 88.95,
    }
    assert [one_shot[f"{m}@dformer"] for m in ("ncl_-h-w", "ncl_-h+w", "ncl_+h-w", "ncl")] == [
        77.47,
        80.03,
        83.53,
        88.95,
    ]
    assert one_shot["ncl_p2p@dformer"] == 80.66
    # mIoU is the mean of the two IoUs to the paper's rounding, except one row as printed in the paper
    off = {
        (key, k)
        for key, v in PAPER.items()
        for k in ("1", "5")
        if k in v and abs((v[k][0] + v[k][1]) / 2 - v[k][2]) >= 0.06
    }
    assert off == {("bam@cmx", "1")}  # (86.03 + 73.39) / 2 = 79.71, printed 78.91
    for key in PAPER:
        get_method(key)  # every key is a real method variant


def test_paper_rows_beside_ours():
    assert paper_row("ncl", "main")["key"] == "ncl@cmx" and paper_row("ncl", "main")["same_backbone"]
    assert paper_row("ncl_p2p", "contrastive") == {
        "key": "ncl_p2p@dformer",
        "numbers": PAPER["ncl_p2p@dformer"],
        "backbone": "DFormer",
        "same_backbone": False,
    }
    assert paper_row("ncl_gap@dformer", "pooling") is None and paper_row("vision", "main") is None


def _fake_report(kind="plain"):
    row = {
        "freespace_iou": 90.0,
        "obstacle_iou": 80.0,
        "miou": 85.0,
        "miou_std": 0.5,
        "per_seed_miou": [84.5, 85.5],
        "freespace_iou_std": 0.1,
        "obstacle_iou_std": 0.2,
        "trainable_params": 48466,
        "total_params": 73618,
        "fusion": "DFormer",
    }
    spec = dataclasses.asdict(TABLES["contrastive" if kind == "plain" else "misregistration"])
    settings = ["same"] if kind == "plain" else [0.0, 5.0]
    rows = [
        {
            "method": "ncl_p2p@dformer",
            "label": "+p2p -n2p",
            "results": {str(s): {"1": row} for s in settings},
            "paper": paper_row("ncl_p2p@dformer", "contrastive") if kind == "plain" else None,
        }
    ]
    protocol = {
        "data": "toy",
        "seeds": 2,
        "episodes_per_seed": 6,
        "queries_per_episode": 40,
        "epochs": 120,
        "pretrain_steps": 4000,
        "pretrain_batch": 8,
        "yaw_frames": "all",
    }
    return {"spec": spec, "settings": settings, "rows": rows, "protocol": protocol}


def test_table_markdown_labels_ours_and_the_papers():
    text = table_markdown(_fake_report())
    assert "paper Table IV" in text and "ours 1-shot mIoU" in text and "paper 1-shot F / O / mIoU" in text
    assert (
        "| DFormer | ncl_p2p@dformer | +p2p -n2p | 90.00 ± 0.10 | 80.00 ± 0.20 | **85.00 ± 0.50** | "
        "48.5K / 73.6K | 88.36 / 72.96 / **80.66** | – |" in text
    )
    yaw = table_markdown(_fake_report("yaw"))
    assert "ours 1-shot mIoU, 0°" in yaw and "ours 1-shot mIoU, 5°" in yaw and "not in the paper" in yaw


# -- Fig. 5 -------------------------------------------------------------------------------------


def test_scan_profile_marks_the_camera_fov():
    img = scan_profile(np.full(360, 2.5, np.float32), 5.0, 80.0, width=361, height=101)
    assert img.shape == (101, 361, 3)
    x_left, x_right = round((180 - 40) / 360 * 360), round((180 + 40) / 360 * 360)  # +40° is left of centre
    assert (img[:, x_left] == FOV_LEFT).all(1).any() and (img[:, x_right] == FOV_RIGHT).all(1).any()
    assert not (img == FOV_LEFT).all(2)[:, x_right].any()
    assert (img[50, 10:30] > 150).all() and (img[20, 10:30] < 100).all(), "a 2.5 m range is drawn half-way up"


def test_fig5_figure_layout(tiny, tmp_path):
    kw = dict(width=64, height=48)
    out = tmp_path / "fig5.png"
    res = fig5_figure(
        _model("vision_p2p", **kw),
        _model("ncl_p2p", **kw),
        _model("ncl", **kw),
        tiny,
        out,
        rows=2,
        height=48,
        adapt_config=AdaptConfig(epochs=1),
    )
    img = cv2.imread(str(out))
    assert img.shape == (2 * 48, 6 * 64, 3) and res["size"] == [6 * 64, 2 * 48]
    assert len(res["frames"]) == 2 and list(res["frames"][0]["columns"]) == list(res["columns"])
    assert [c["method"] for c in res["frames"][0]["columns"].values()] == ["vision_p2p", "ncl_p2p", "ncl"]
    assert all(0 <= c["miou"] <= 100 for f in res["frames"] for c in f["columns"].values())
    fig5_figure(
        _model("vision_p2p", **kw),
        _model("ncl_p2p", **kw),
        _model("ncl", **kw),
        tiny,
        out,
        rows=1,
        height=48,
        truth=False,
        adapt_config=AdaptConfig(epochs=0),
    )
    assert cv2.imread(str(out)).shape == (48, 5 * 64, 3)
    with pytest.raises(ValueError, match="expects 32x24"):
        fig5_figure(_model("vision_p2p"), _model("ncl_p2p", **kw), _model("ncl", **kw), tiny, out)


def test_reports_carry_per_domain_rows_that_pool_to_the_whole(tiny):
    models = {"vision": _model("vision", width=64, height=48)}
    rep = evaluate(models, tiny, _cfg(seeds=2, adapt=AdaptConfig(epochs=1, lr=1e-2)))
    row = rep["results"]["vision"][1]
    per = row["per_domain"]
    assert set(per) == {"office", "lab"}
    assert sum(r["queries"] for r in per.values()) == row["queries"]
    assert all(r["miou_std"] is not None for r in per.values())  # two seeds: a spread per domain
    from ncl.tables import markdown

    text = markdown(rep)
    assert "Per query domain" in text and "| vision | 1 | lab |" in text and "| vision | 1 | office |" in text
