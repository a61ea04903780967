"""The episode runner's records: a collision is described where it happened, a robot that does
not move is counted frozen, and the random-policy adversary drives the benchmark."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import ncl_nav  # noqa: F401
from envs.config import ConfigError
from ncl_nav.experiments.episodes import FREEZE_STEPS, episode_plan, run_episodes
from ncl_nav.rl.policy import RandomPolicy


def _env(shield: str, steps: int):
    return gym.make("NCLIndoorNav-v0", config="fast", shield=shield, domains="office", max_episode_steps=steps)


def test_full_speed_ahead_without_a_shield_hits_something_and_the_contact_is_described():
    env = _env("none", 400)
    try:
        records = run_episodes(env, lambda o: np.array([1.0, 0.0], np.float32), episode_plan(["office"], 3, 0))
    finally:
        env.close()
    hits = [r for r in records if r["collision"]]
    assert hits, "driving straight at full speed for 40 s never touched anything"
    for r in hits:
        c = r["first_contact"]
        assert c["class"] in r["collision_classes"] and c["speed"] > 0.2 and c["located"]
        assert c["held_cells"] == c["held_before"] == 0 and not c["shield_intervened"]  # no shield: nothing held
        assert not r["timed_out"] and not r["frozen"]
    assert all(r["first_contact"] is None for r in records if not r["collision"])


def test_a_robot_that_stands_still_times_out_frozen():
    env = _env("mask", FREEZE_STEPS + 20)
    try:
        (r,) = run_episodes(env, lambda o: np.zeros(2, np.float32), episode_plan(["office"], 1, 0))
    finally:
        env.close()
    assert r["timed_out"] and r["frozen"] and not r["success"] and r["first_contact"] is None


def test_the_random_policy_holds_each_draw_and_stays_in_bounds():
    space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    pol = RandomPolicy(seed=3, hold=4)
    acts = np.array([pol.act({}, None, space) for _ in range(12)])
    assert (np.abs(acts) <= 1).all() and acts.dtype == np.float32
    assert all((acts[i] == acts[i - i % 4]).all() for i in range(12))
    assert not (acts[0] == acts[4]).all()
    again = RandomPolicy(seed=3, hold=4)
    assert (np.array([again.act({}, None, space) for _ in range(12)]) == acts).all()
    with pytest.raises(ConfigError, match="hold = 0"):
        RandomPolicy(hold=0)


def test_a_random_policy_episode_is_the_same_wherever_it_falls_in_the_plan():
    """``begin`` reseeds the policy from the episode's seed: episode 1 of a plan is the episode a
    replay of it alone drives (under results version 13 its draws went on from episode 0's)."""
    plan = episode_plan(["office"], 2, 0)
    records = []
    for part in (plan, plan[1:]):
        env, pol = _env("mask", 40), RandomPolicy(seed=0, hold=5)
        try:
            act = lambda o, pol=pol, space=env.action_space: pol.act(o, None, space)  # noqa: E731
            records.append(run_episodes(env, act, part, begin=pol.reset)[-1])
        finally:
            env.close()
    whole, alone = records
    assert whole["seed"] == alone["seed"] == plan[1][0]
    keys = ("steps", "path_length", "interventions", "first_contact", "collision_classes")
    assert [whole[k] for k in keys] == [alone[k] for k in keys]
    assert whole["path_length"] > 0.1  # it drove somewhere


def test_the_safety_benchmark_takes_the_random_policy(tmp_path):
    from ncl_nav.experiments import safety
    from ncl_nav.experiments.execution import ExecutionConfig

    config = safety.SafetyConfig(
        policy="random",
        perceptions=("oracle",),
        shields=("mask",),
        episodes=2,
        domains="office",
        execution=ExecutionConfig(workers=1),
        max_steps=30,
        out=str(tmp_path),
    )
    report = safety.benchmark_safety(config)
    (run,) = report["runs"]
    assert run["policy"] == "random" and len(run["episodes"]) == 2
    assert {"timed_out", "frozen"} <= set(run["summary"])
    text = (tmp_path / "safety.md").read_text()
    assert "frozen %" in text
    # The tables name what made them: commit, machine, date, results version.
    prov = report["provenance"]
    assert prov["results_version"] == safety.RESULTS_VERSION and prov["date"].endswith("UTC")
    assert f"commit `{prov['commit']}`" in text.splitlines()[0] and prov["date"] in text.splitlines()[0]


def test_the_report_lists_each_shielded_collision_with_what_the_costmap_held():
    from ncl_nav.experiments.reports import collision_lines

    contact = {"class": "chair_leg", "step": 40, "speed": 0.31, "shield_intervened": True, "held_cells": 0}
    contact["held_before"] = 2
    contact |= {"cell_camera": -1, "cell_lidar": 0}
    episodes = [{"domain": "lab", "seed": 3, "tier": "open", "first_contact": contact}, {"first_contact": None}]
    report = {"runs": [{"perception": "oracle", "shield": "mask", "episodes": episodes}]}
    lines = collision_lines(report)
    assert "(1)" in lines[1] and lines[-1].endswith("| chair_leg | 40 | 0.31 | yes | 2 / 0 | unknown / free |")
    report["runs"][0]["shield"] = "none"  # without a shield nothing was meant to stop it
    assert collision_lines(report) == []
