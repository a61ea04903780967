"""The benchmark over training seeds: one row per seed and protocol, IQM across seeds, a store
shared by the seeds, and clear errors."""

from __future__ import annotations

import json

import pytest

from envs.config import ConfigError
from ncl_nav.experiments import safety
from ncl_nav.experiments.execution import ExecutionConfig
from ncl_nav.experiments.seeds import SeedsConfig, run_seeds
from ncl_nav.rl.policy import SHIPPED_POLICY


def _refuse(token):
    raise ValueError(f"non-standard JSON token {token}")


def test_two_seeds_in_both_protocols_give_per_seed_rows_and_an_aggregate(tmp_path, monkeypatch):
    config = SeedsConfig(
        policies=("random", ""),  # two "seeds": the random adversary and the shipped policy
        own_policies=("vision=random",),
        perceptions=("oracle", "none"),
        shields=("mask",),
        suite="none",
        episodes=2,
        domains="lab,lobby",
        max_steps=8,
        execution=ExecutionConfig(workers=1),
        out=str(tmp_path),
    )
    report = run_seeds(config)
    rows = [(r["protocol"], r["perception"], r["seed_index"], r["seed"]) for r in report["rows"]]
    # Labelled by the training seed in the policy file (the shipped one's is 0), not by position.
    assert rows == [
        ("a", "oracle", 0, "random"),
        ("a", "none", 0, "random"),
        ("a", "oracle", 1, 0),
        ("a", "none", 1, 0),
        ("b", "vision", 0, "random"),
    ]
    (a, _, b) = report["aggregates"]
    assert a["strata"] == ["lab", "lobby"] and a["safe_success"]["seeds"] == 2 and b["frozen"]["seeds"] == 1
    assert a["collision"]["low"] <= a["collision"]["iqm"] <= a["collision"]["high"]
    # oracle against none within each seed, then over both seeds' episodes pooled.
    pairs = [(t["protocol"], t["seed"], t["a"], t["b"]) for t in report["paired"]]
    assert pairs == [("a", "random", "oracle", "none"), ("a", 0, "oracle", "none"), ("a", "all", "oracle", "none")]
    per_seed = [t["safe_success"]["a_only"] for t in report["paired"][:2]]
    assert report["paired"][2]["safe_success"]["a_only"] == sum(per_seed)
    text = (tmp_path / "seeds.md").read_text()
    assert (
        "**Across seeds**" in text
        and "| b | vision | mask | 1 |" in text
        and "| a | all | mask | oracle | none |" in text
    )
    assert json.loads((tmp_path / "seeds.json").read_text())["rows"][0]["policy"] == "random"
    # Strict JSON: a figure without a value (no table leg met in these short episodes) is null.
    written = json.loads((tmp_path / "seeds.json").read_text(), parse_constant=_refuse)
    assert written["rows"][0]["summary"]["table_leg_contacts_per_100_encounters"]["value"] is None
    # Each seed's configuration was stored apart (the policy is in the key): a rerun runs none.
    assert len(list((tmp_path / "configs").glob("*.json"))) == 5

    def boom(*a, **k):
        raise AssertionError("a stored configuration was run again")

    monkeypatch.setattr(safety, "evaluate_policy", boom)
    again = run_seeds(config)["aggregates"]
    assert json.dumps(again) == json.dumps(report["aggregates"])  # NaN-safe: NaN where no leg was met

    # --retabulate rebuilds every figure from the stored episodes alone, keeping who ran them.
    stored = json.loads((tmp_path / "seeds.json").read_text())
    for r in stored["rows"]:
        r["summary"], r["by_domain"] = {}, {}  # stale figures: rebuilt from the episodes
    del stored["rows"][0]["seed"]  # a row of an older run: its seed comes from its policy file
    stored["paired"] = []
    (tmp_path / "seeds.json").write_text(json.dumps(stored))
    redo = run_seeds(SeedsConfig(retabulate=True, out=str(tmp_path)))
    assert json.dumps(redo["aggregates"]) == json.dumps(report["aggregates"])
    assert json.dumps(redo["rows"], sort_keys=True) == json.dumps(report["rows"], sort_keys=True)
    assert json.dumps(redo["paired"]) == json.dumps(report["paired"])
    assert redo["episodes_from"]["commit"] == report["commit"] and redo["seconds"] == 0.0
    assert "*Re-tabulated; the episodes are those of" in (tmp_path / "seeds.md").read_text()
    twice = run_seeds(SeedsConfig(retabulate=True, out=str(tmp_path)))  # the source run stays the first one
    assert twice["episodes_from"] == redo["episodes_from"]
    with pytest.raises(ConfigError, match="--strata tier: row a/oracle/mask/0's episodes have no tiers"):
        run_seeds(SeedsConfig(retabulate=True, strata="tier", out=str(tmp_path)))
    stored["rows"][2]["policy"] = str(tmp_path / "gone.safetensors")
    del stored["rows"][2]["seed"]
    (tmp_path / "seeds.json").write_text(json.dumps(stored))
    with pytest.raises(ConfigError, match="records no training seed and its policy .* cannot be read"):
        run_seeds(SeedsConfig(retabulate=True, out=str(tmp_path)))
    stored["rows"][2]["policy"] = str(SHIPPED_POLICY)
    stored["rows"][2]["policy_sha256"] = "0" * 64  # a row whose file was since replaced
    (tmp_path / "seeds.json").write_text(json.dumps(stored))
    with pytest.raises(ConfigError, match="is not the file that ran its episodes"):
        run_seeds(SeedsConfig(retabulate=True, out=str(tmp_path)))


def test_the_same_policy_twice_is_refused_before_anything_runs(tmp_path):
    config = SeedsConfig(policies=("", str(SHIPPED_POLICY)), suite="none", episodes=1, out=str(tmp_path))
    with pytest.raises(ConfigError, match="is the same file as"):
        run_seeds(config)
    assert not (tmp_path / "configs").exists()


def test_protocol_b_pairs_policies_by_training_seed_not_by_position():
    from ncl_nav.experiments.seeds import _paired

    def row(perception, seed, safe):
        eps = [
            {
                "seed": i,
                "domain": "lab",
                "safe_success": s,
                "leg_contacts": {"chair_leg": 0},
                "leg_encounters": {"chair_leg": 1},
            }
            for i, s in enumerate(safe)
        ]
        return {"protocol": "b", "shield": "mask", "perception": perception, "seed": seed, "episodes": eps}

    # ncl's policies given as seeds 0, 1; vision's as 1, 0: each seed meets its own.
    rows = [
        row("ncl", 0, [1, 1, 0]),
        row("ncl", 1, [1, 0, 0]),
        row("vision", 1, [0, 0, 0]),
        row("vision", 0, [1, 1, 1]),
    ]
    tests = {t["seed"]: t["safe_success"] for t in _paired(rows)}
    assert (tests[0]["a_only"], tests[0]["b_only"]) == (0, 1)
    assert (tests[1]["a_only"], tests[1]["b_only"]) == (1, 0)
    assert (tests["all"]["a_only"], tests["all"]["b_only"]) == (1, 1)
    # The goals are checked per training seed and on the pooled seeds, on those same pairs.
    from ncl_nav.experiments.goals import goal_checks
    from ncl_nav.experiments.seeds import GOAL_GROUP

    safe = [(c["seed"], c["subject"], c["other"], c["held"]) for c in goal_checks(_paired(rows), GOAL_GROUP)[1::2]]
    assert safe == [(0, "66.7 %", "100.0 %", False), (1, "33.3 %", "0.0 %", True), ("all", "50.0 %", "50.0 %", True)]


def test_the_two_protocols_of_one_perception_are_paired_by_training_seed():
    from ncl_nav.experiments.seeds import CROSS, _paired

    def row(protocol, perception, seed, safe):
        eps = [
            {"seed": i, "domain": "lab", "safe_success": s, "leg_contacts": {"chair_leg": c},
             "leg_encounters": {"chair_leg": 2}}
            for i, (s, c) in enumerate(safe)
        ]  # fmt: skip
        return {"protocol": protocol, "shield": "mask", "perception": perception, "seed": seed, "episodes": eps}

    rows = [
        row("a", "ncl", 1, [(1, 0), (0, 1), (0, 1)]),
        row("a", "ncl", 0, [(1, 0), (1, 0), (0, 0)]),
        row("a", "vision", 0, [(0, 0), (0, 0), (0, 0)]),  # in (a) only: no cross-protocol test
        row("b", "ncl", 0, [(0, 1), (1, 0), (1, 0)]),
        row("b", "ncl", 1, [(1, 0), (1, 0), (1, 0)]),
    ]
    cross = {t["seed"]: t for t in _paired(rows) if t["protocol"] == CROSS}
    assert set(cross) == {0, 1, "all"}
    assert {(t["a"], t["b"]) for t in cross.values()} == {("ncl (a)", "ncl (b)")}
    safe = {k: (t["safe_success"]["a_only"], t["safe_success"]["b_only"]) for k, t in cross.items()}
    assert safe == {0: (1, 1), 1: (0, 2), "all": (1, 3)}  # seed 0 (a) met seed 0 (b), not position 0
    # 2 of 6 encounters touched in (a) seed 1 against none in (b) seed 1: +33.3 per 100 encounters
    assert cross[1]["contacts_per_100_encounters"]["difference"] == pytest.approx(100 * 2 / 6)


def test_bad_seed_configs_are_one_line_errors(tmp_path):
    (tmp_path / "seeds.json").write_text("{}")
    with pytest.raises(ConfigError, match="give --policies"):
        SeedsConfig()
    with pytest.raises(ConfigError, match="must be PERCEPTION=PATH"):
        SeedsConfig(own_policies=("ncl",))
    with pytest.raises(ConfigError, match="--retabulate: .*seeds.json does not exist"):
        SeedsConfig(retabulate=True, out="/nonexistent/seeds")
    with pytest.raises(ConfigError, match="--retabulate runs nothing"):
        SeedsConfig(retabulate=True, policies=("random",), out=str(tmp_path))
    with pytest.raises(ConfigError, match="perceptions = oracle,oracle names one twice"):
        SeedsConfig(policies=("random",), perceptions=("oracle", "oracle"), suite="none")
    with pytest.raises(ConfigError, match="shields must name at least one"):
        SeedsConfig(policies=("random",), shields=(), suite="none")
    with pytest.raises(ConfigError, match="strata = 'tier' needs a suite"):
        SeedsConfig(policies=("random",), suite="none", strata="tier")
