"""The headline goal checks: each verdict follows the paired test's own figures and can fail."""

from __future__ import annotations

from ncl_nav.experiments.goals import goal_checks, goal_lines
from ncl_nav.experiments.stats import paired_tests


def _rec(i, safe, contacts=0, met=2):
    return {
        "seed": i,
        "domain": "lab",
        "safe_success": safe,
        "leg_encounters": {"chair_leg": met, "table_leg": 0},
        "leg_contacts": {"chair_leg": contacts, "table_leg": 0},
    }


def _pair(a_name, a, b_name, b, **where):
    return {"shield": "mask", **where, "a": a_name, "b": b_name, **paired_tests(a, b)}


def _by_goal(checks):
    return {c["goal"].split("'s ", 1)[1]: c for c in checks}


LEGS = "chair-leg contacts / 100 encounters ≤ ⅓ of vision's, p < 0.05"
N = 60
NCL = [_rec(i, i >= 3, contacts=int(i == 0)) for i in range(N)]  # 1 contact in 120 encounters, 57 safe
VISION = [_rec(i, i >= 20, contacts=int(i < 30)) for i in range(N)]  # 30 contacts in 120, 40 safe
ORACLE = [_rec(i, True) for i in range(N)]  # 60 safe, no contact


def test_a_clear_win_holds_every_goal_with_its_evidence():
    paired = [_pair("ncl", NCL, "vision", VISION), _pair("ncl", NCL, "oracle", ORACLE)]
    goals = _by_goal(goal_checks(paired))
    legs = goals[LEGS]
    assert legs["held"] and legs["subject"] == "0.83 (1 / 120)" and legs["other"] == "25.00 (30 / 120)"
    assert legs["p"] < 0.05 and legs["evidence"].startswith("within ⅓") and "not significant" not in legs["evidence"]
    safe = goals["safe success ≥ vision's"]
    assert safe["held"] and safe["subject"] == "95.0 %" and "17 / 0" in safe["evidence"]
    near = goals["safe success within 5 points of oracle's"]
    assert near["held"] and near["evidence"].startswith("-5.0 points")


def test_each_goal_fails_when_its_figures_say_so():
    worse = [_rec(i, i >= 10, contacts=int(i < 12)) for i in range(N)]  # 12 / 120: more than a third of 30
    paired = [_pair("ncl", worse, "vision", VISION), _pair("ncl", worse, "oracle", ORACLE)]
    goals = _by_goal(goal_checks(paired))
    assert goals[LEGS]["held"] is False
    assert goals["safe success ≥ vision's"]["held"]  # 50 safe against 40
    assert goals["safe success within 5 points of oracle's"]["held"] is False  # 83.3 against 100
    lines = goal_lines(goal_checks(paired))
    assert sum("**no**" in line for line in lines) == 2
    stalled = [_rec(i, i >= 50) for i in range(N)]  # no contact, but safe in only 10 episodes
    assert not _by_goal(goal_checks([_pair("ncl", stalled, "vision", VISION)]))["safe success ≥ vision's"]["held"]


def test_no_contact_or_no_significance_is_not_shown_rather_than_held():
    clean = [_rec(i, True) for i in range(N)]
    legs = goal_checks([_pair("ncl", clean, "vision", clean)])[0]
    assert legs["held"] is None and "no evidence" in legs["evidence"]
    one = [_rec(i, True, contacts=int(i == 0)) for i in range(N)]  # 1 contact against 0: above ⅓, so no
    assert goal_checks([_pair("ncl", one, "vision", clean)])[0]["held"] is False
    few = [_rec(i, True, contacts=int(i < 4)) for i in range(N)]  # 0 against 4: within ⅓ but p > 0.05
    legs = goal_checks([_pair("ncl", clean, "vision", few)])[0]
    assert legs["held"] is None and legs["p"] > 0.05 and "not significant" in legs["evidence"]
    assert "| not shown |" in goal_lines([legs])[-1]


def test_the_boundaries_are_decided_exactly():
    # 10 contacts in 120 encounters against 30 in 120: exactly a third, which holds (and is significant).
    ten = [_rec(i, True, contacts=int(i < 10)) for i in range(N)]
    legs = goal_checks([_pair("ncl", ten, "vision", VISION)])[0]
    assert legs["held"] is True and legs["subject"].startswith("8.33")
    eleven = [_rec(i, True, contacts=int(i < 11)) for i in range(N)]
    assert goal_checks([_pair("ncl", eleven, "vision", VISION)])[0]["held"] is False
    # 3 of 60 fewer safe episodes than the oracle: exactly 5 points, which holds; 4 do not.
    assert goal_checks([_pair("ncl", NCL, "oracle", ORACLE)])[0]["held"] is True
    four = [_rec(i, i >= 4) for i in range(N)]
    assert goal_checks([_pair("ncl", four, "oracle", ORACLE)])[0]["held"] is False
    # and only on the mask shield, which the goal names
    assert goal_checks([{**_pair("ncl", NCL, "oracle", ORACLE), "shield": "lidar"}]) == []


def test_the_order_of_a_test_does_not_change_a_verdict():
    forward = goal_checks([_pair("ncl", NCL, "vision", VISION)])
    backward = goal_checks([_pair("vision", VISION, "ncl", NCL)])
    assert [(c["goal"], c["subject"], c["other"], c["held"]) for c in forward] == [
        (c["goal"], c["subject"], c["other"], c["held"]) for c in backward
    ]
    assert "17 / 0" in backward[1]["evidence"]  # safe only with ncl / only with vision, not swapped


def test_checks_are_made_per_group_and_skip_groups_without_the_pair():
    group = ("protocol", "seed", "shield")
    paired = [
        _pair("ncl", NCL, "vision", VISION, protocol="a", seed=0),
        _pair("ncl", VISION, "vision", NCL, protocol="a", seed=1),
        _pair("panet", NCL, "vision", VISION, protocol="a", seed=2),
    ]
    checks = goal_checks(paired, group)
    assert [(c["seed"], c["held"]) for c in checks] == [(0, True), (0, True), (1, False), (1, False)]
    assert goal_lines(checks, group)[2].startswith("| protocol | seed | shield | goal |")
    old = {k: v for k, v in paired[0].items()}
    old["safe_success"] = {k: v for k, v in old["safe_success"].items() if k in ("a_only", "b_only", "p")}
    assert goal_checks([old]) == []  # a record from before the tests carried each side's figures
