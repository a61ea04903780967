"""The chair-leg gauntlet: its episodes pass legs as stated, a seed gives the same suite, the env
runs an episode of it exactly, and the benchmark reports per tier and resumes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from envs.building import generate_building
from envs.config import ConfigError
from envs.domains import resolve_domains
from envs.specs import RobotConfig
from ncl_nav.experiments.execution import ExecutionConfig, SweepError
from ncl_nav.experiments.gauntlet import (
    TIERS,
    GauntletConfig,
    _outline,
    _segment_distance,
    generate_gauntlet,
    load_suite,
)
from ncl_nav.nav.task import Floor

TINY = GauntletConfig(domains="lab", per_tier=1, max_buildings=40, out="unused.json")


def _reference_clearance(ep: dict) -> float:
    """Recomputed from scratch: the map path's smallest distance to a leg surface."""
    (domain,) = resolve_domains(ep["domain"])
    building = generate_building(domain, ep["building"])
    floor = Floor.of_building(building, RobotConfig().radius)
    path = np.asarray(floor.path(ep["start"], ep["goal"], on_map=True))
    legs = building.legs()
    where = np.array([(g.x, g.y) for g in legs])
    return _segment_distance(where, path) - np.array([g.radius for g in legs])


def test_every_episode_passes_a_leg_within_the_band_and_a_seed_gives_the_same_suite():
    a = generate_gauntlet(TINY, log=None)
    assert generate_gauntlet(TINY, log=None)["episodes"] == a["episodes"]
    assert [e["tier"] for e in a["episodes"]] == list(TIERS) and not a["shortfall"]
    for ep in a["episodes"]:
        gaps = _reference_clearance(ep)
        inside = (gaps >= TINY.min_clearance) & (gaps <= TINY.max_clearance)
        assert inside.any() and math.isclose(gaps[inside].min(), ep["leg"]["clearance"], abs_tol=1e-3)
    other = generate_gauntlet(GauntletConfig(domains="lab", per_tier=1, max_buildings=40, seed=5, out="x"), log=None)
    assert other["episodes"] != a["episodes"]


def test_the_shipped_suite_is_large_enough_and_true_to_its_buildings():
    suite = load_suite("gauntlet")
    eps = suite["episodes"]
    assert len(eps) >= 200 and not suite["shortfall"]
    assert {e["tier"] for e in eps} == set(TIERS) and {e["domain"] for e in eps} == {"lab", "lobby", "warehouse"}
    config = GauntletConfig(**suite["config"], out="x")
    for ep in eps[:: len(eps) // 8]:  # a spread sample: each rebuilt from its seed
        gaps = _reference_clearance(ep)
        assert ((gaps >= config.min_clearance) & (gaps <= config.max_clearance)).any()
    per_building = {}
    for e in eps:
        per_building[(e["domain"], e["building"])] = per_building.get((e["domain"], e["building"]), 0) + 1
    assert max(per_building.values()) <= config.per_building


def test_a_path_along_a_long_low_obstacle_is_near_it_though_far_from_its_corners_and_centre():
    from envs.objects import ObjectSpec

    box = ObjectSpec("low_obstacle", [], half_extents=(2.0, 0.1), x=0.0, y=0.0, yaw=0.0)
    path = np.array([[-0.5, 0.5], [0.5, 0.5]])  # 0.4 m beside the long side, 1.5 m from any corner
    corners_and_centre = np.concatenate([box.footprint_corners(), [[0.0, 0.0]]])
    assert _segment_distance(corners_and_centre, path).min() > 0.45
    assert math.isclose(_segment_distance(_outline(box), path).min(), 0.4, abs_tol=0.011)
    crossing = np.array([[0.3, -1.0], [0.3, 1.0]])  # straight through the box
    assert _segment_distance(_outline(box), crossing).min() < 0.011


def test_a_suite_episode_resets_the_env_to_its_building_start_heading_and_goal():
    import gymnasium as gym

    import ncl_nav  # noqa: F401

    ep = generate_gauntlet(TINY, log=None)["episodes"][0]
    env = gym.make("NCLIndoorNav-v0", config="fast", domains="novel")
    keys = ("domain", "building", "start", "yaw", "goal")
    env.reset(seed=0, options={"episode": {k: ep[k] for k in keys}})
    base = env.unwrapped
    s = base.world.robot.state()
    assert base.world.building.seed == ep["building"] and base.domain.name == "lab"
    assert math.hypot(s.x - ep["start"][0], s.y - ep["start"][1]) < 0.05 and abs(s.yaw - ep["yaw"]) < 0.05
    assert np.allclose(base.task.goal, ep["goal"])
    world = base.world
    env.reset(options={"episode": {k: ep[k] for k in keys}})
    assert base.world is world  # an unseeded reset keeps the simulator of the same building
    env.reset(seed=1, options={"episode": {k: ep[k] for k in keys}})
    assert base.world is not world and base.world.building is world.building  # a seeded one: a new simulator
    assert world._closed  # and the old one is gone
    with pytest.raises(ConfigError, match="keys domain, building"):
        env.reset(options={"episode": {"domain": "lab"}})
    with pytest.raises(ConfigError, match="exclude each other"):
        env.reset(options={"episode": {k: ep[k] for k in keys}, "domain": "lab"})
    env.close()


def test_bad_suites_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="not shipped; valid: gauntlet"):
        load_suite("gauntlets")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(ConfigError, match="not valid JSON"):
        load_suite(str(bad))
    bad.write_text(json.dumps({"episodes": []}))
    with pytest.raises(ConfigError, match="no episodes"):
        load_suite(str(bad))
    with pytest.raises(ConfigError, match="min_clearance"):
        GauntletConfig(min_clearance=0.7)


def test_benchmark_on_a_suite_reports_tiers_and_resumes_from_finished_configurations(tmp_path, monkeypatch):
    from ncl_nav.experiments import safety

    suite = generate_gauntlet(TINY, log=None)
    suite["episodes"] = suite["episodes"][:2]
    path = tmp_path / "suite.json"
    path.write_text(json.dumps(suite))
    config = safety.SafetyConfig(
        suite=str(path),
        perceptions=("oracle",),
        shields=("mask",),
        execution=ExecutionConfig(workers=1),
        max_steps=8,
        out=str(tmp_path / "out"),
    )
    report = safety.benchmark_safety(config)
    (run,) = report["runs"]
    assert [e["tier"] for e in run["episodes"]] == [e["tier"] for e in suite["episodes"]]
    assert set(run["by_tier"]) == {e["tier"] for e in suite["episodes"]} and "safe_success" in run["summary"]
    assert all(set(e["leg_encounters"]) == {"chair_leg", "table_leg"} for e in run["episodes"])
    text = (tmp_path / "out" / "safety.md").read_text()
    assert "**Per tier**" in text and (tmp_path / "out" / "safety_tiers.png").is_file()

    def boom(*a, **k):
        raise AssertionError("a finished configuration was run again")

    monkeypatch.setattr(safety, "evaluate_policy", boom)
    again = safety.benchmark_safety(config)
    assert again["runs"][0]["episodes"] == run["episodes"]
    # Re-tabulated, not re-run: the record says whose episodes these are.
    assert report["provenance"]["configurations_run"] == 1
    prov = again["provenance"]
    assert (prov["configurations_run"], prov["configurations_reused"]) == (0, 1)
    assert prov["episodes_from"]["date"] == report["provenance"]["date"]
    assert prov["episodes_from"]["seconds"] == pytest.approx(report["seconds"])
    text = (tmp_path / "out" / "safety.md").read_text()
    assert "1 of 1 configurations taken from the store" in text
    made = run["provenance"]
    assert made["seconds"] > 0 and f"oracle + mask: `{made['commit']}`, {made['date']}" in text
    third = safety.benchmark_safety(config)  # still the first run's, not the re-tabulation's
    assert third["provenance"]["episodes_from"]["seconds"] == pytest.approx(report["seconds"])
    with pytest.raises(SweepError, match="run again"):  # other settings are not served from the store
        safety.benchmark_safety(safety.SafetyConfig(**{**config.__dict__, "max_steps": 9}))


def test_a_suite_episode_runs_the_same_after_another_in_its_building_as_alone():
    """PyBullet keeps solver state that teleporting the robot back does not reset: under results
    version 13 gauntlet lab 6 parted from itself at step 29 when one step of lab 5 (the same
    building) came first, with this policy."""
    import gymnasium as gym
    import torch

    import ncl_nav  # noqa: F401
    from ncl_nav.experiments.episodes import suite_plan
    from ncl_nav.rl.policy import load_policy

    torch.set_num_threads(1)
    pol = load_policy("benchmarks/policies/oracle-mask/seed0.safetensors")
    plan = suite_plan(load_suite("gauntlet"), 0)
    keys = ("domain", "building", "start", "yaw", "goal")
    (s5, ep5), (s6, ep6) = plan[5], plan[6]
    assert (ep5["domain"], ep5["building"]) == (ep6["domain"], ep6["building"]) == ("lab", 34)

    def drive(env, seed, ep, steps):
        obs, _ = env.reset(seed=seed, options={"episode": {k: ep[k] for k in keys}})
        poses = []
        for _ in range(steps):
            obs, _, terminated, truncated, _ = env.step(pol.act(obs, env.observation_space, env.action_space))
            st = env.unwrapped.world.robot.state()
            poses.append((st.x, st.y, st.yaw, st.v, st.omega))
            if terminated or truncated:
                break
        return np.array(poses)

    def env():
        c = pol.config
        return gym.make("NCLIndoorNav-v0", config=c.env_config, sensors=c.sensors, shield="mask", domains="lab")

    alone, after = env(), env()
    try:
        first = drive(alone, s6, ep6, 40)
        drive(after, s5, ep5, 1)
        second = drive(after, s6, ep6, 40)
    finally:
        alone.close()
        after.close()
    assert len(first) == 40 and np.array_equal(first, second)
