"""The benchmark's statistics: per-encounter rates and the paired tests between perceptions."""

from __future__ import annotations

import pytest

from ncl_nav.experiments.stats import paired_tests, summarise


def _rec(i, safe, contacts=0, met=2):
    return {
        "seed": i,
        "domain": "lab",
        "success": safe,
        "safe_success": safe,
        "collision": bool(contacts),
        "chair_leg_collision": bool(contacts),
        "collision_classes": ["chair_leg"] if contacts else [],
        "leg_encounters": {"chair_leg": met, "table_leg": 0},
        "leg_contacts": {"chair_leg": contacts, "table_leg": 0},
        "path_length": 10.0,
        "shortest": 9.0,
        "spl": 0.9 * safe,
        "time_to_goal": 30.0 if safe else None,
        "interventions": 5,
        "steps": 100,
        "seconds": 1.0,
    }


def test_summary_gives_contacts_per_100_encounters_and_safe_success():
    recs = [_rec(i, i % 2 == 0, contacts=int(i < 3)) for i in range(10)]
    s = summarise(recs)
    legs = s["chair_leg_contacts_per_100_encounters"]
    assert (legs["contacts"], legs["encounters"]) == (3, 20) and legs["value"] == pytest.approx(15.0)
    assert legs["low"] < 15.0 < legs["high"]
    assert s["safe_success"]["count"] == 5 and s["interventions_per_metre"] == pytest.approx(0.5)
    assert s["table_leg_contacts_per_100_encounters"]["encounters"] == 0


def test_mcnemar_counts_only_discordant_episodes():
    a = [_rec(i, True) for i in range(20)]
    b = [_rec(i, i >= 10) for i in range(20)]  # 10 episodes safe with a only
    t = paired_tests(a, b)
    assert (t["safe_success"]["a_only"], t["safe_success"]["b_only"]) == (10, 0)
    assert t["safe_success"]["p"] == pytest.approx(2 * 0.5**10)
    assert paired_tests(a, a)["safe_success"]["p"] == 1.0


def test_paired_contact_difference_is_significant_only_when_it_is_large():
    n = 40
    clean = [_rec(i, True, contacts=0) for i in range(n)]
    hits = [_rec(i, True, contacts=1) for i in range(n)]  # one of two legs touched every episode
    big = paired_tests(hits, clean)["contacts_per_100_encounters"]
    assert big["difference"] == pytest.approx(50.0) and big["low"] > 0 and big["p"] < 0.01
    few = [_rec(i, True, contacts=int(i == 0)) for i in range(n)]
    small = paired_tests(few, clean)["contacts_per_100_encounters"]
    assert small["p"] > 0.5 and small["low"] <= 0 <= small["high"]


def test_contact_p_does_not_reject_on_fewer_encounters_alone():
    # a meets twice the legs and touches none; b touches one leg once: no evidence of a rate gap.
    # Swapping whole episodes between a and b (the old permutation test) gave p ~ 2e-4 here.
    n = 40
    a = [_rec(i, True, contacts=0, met=4) for i in range(n)]
    b = [_rec(i, i > 0, contacts=int(i == 0), met=2) for i in range(n)]
    c = paired_tests(a, b)["contacts_per_100_encounters"]
    assert c["p"] == pytest.approx(1 / 3)  # the one contact falls on b with probability 2 / 6


def test_conditional_rate_p_is_fishers_exact_test_in_one_stratum():
    from scipy.stats import fisher_exact

    from ncl_nav.experiments.stats import conditional_rate_p

    for ca, ea, cb, eb in [(7, 30, 1, 10), (0, 3, 3, 3), (2, 5, 0, 9), (4, 4, 0, 4)]:
        want = fisher_exact([[ca, ea - ca], [cb, eb - cb]]).pvalue
        assert conditional_rate_p([ca], [ea], [cb], [eb]) == pytest.approx(want), (ca, ea, cb, eb)
    assert conditional_rate_p([0, 0], [3, 0], [0, 0], [2, 0]) == 1.0  # no contacts: no evidence
    # Two strata, each one-sided toward b: stronger evidence than either alone.
    one = conditional_rate_p([0], [3], [3], [3])
    assert conditional_rate_p([0, 0], [3, 3], [3, 3], [3, 3]) < one


def test_conditional_rate_p_refuses_impossible_counts():
    from ncl_nav.experiments.stats import conditional_rate_p

    with pytest.raises(ValueError, match="whole numbers"):
        conditional_rate_p([1.4, 1.4], [2, 2], [0, 0], [2, 2])
    with pytest.raises(ValueError, match="more contacts than encounters"):
        conditional_rate_p([1], [0], [0], [3])


def test_paired_tests_refuse_different_episodes():
    with pytest.raises(ValueError, match="same episodes"):
        paired_tests([_rec(0, True)], [_rec(1, True)])


def test_resamples_without_encounters_are_left_out_of_the_interval():
    a = [_rec(i, True, contacts=int(i < 2), met=2 if i < 3 else 0) for i in range(20)]  # 3 episodes meet legs
    b = [_rec(i, True, contacts=0, met=2 if i < 3 else 0) for i in range(20)]
    c = paired_tests(a, b)["contacts_per_100_encounters"]
    assert c["resamples_without_encounters"] > 0
    assert c["low"] == c["low"] and c["high"] == c["high"] and c["low"] <= c["difference"] <= c["high"]
    assert 0 < c["p"] <= 1


def test_iqm_trims_a_quarter_each_side_and_ignores_missing_cells():
    from ncl_nav.experiments.stats import iqm

    assert iqm([0, 1, 2, 3, 4, 5, 6, 100]) == pytest.approx(3.5)  # the outlier is trimmed
    assert iqm([[1.0, float("nan")], [3.0, 5.0]]) == pytest.approx(3.0)


def test_the_stratified_bootstrap_interval_covers_the_iqm_and_widens_with_seed_spread():
    import numpy as np

    from ncl_nav.experiments.stats import seed_aggregate

    tight = seed_aggregate(np.array([[80, 60, 70], [81, 61, 71], [79, 59, 69]], float))
    loose = seed_aggregate(np.array([[95, 75, 85], [65, 45, 55], [80, 60, 70]], float))
    assert tight["low"] <= tight["iqm"] <= tight["high"] and loose["low"] <= loose["iqm"] <= loose["high"]
    assert loose["high"] - loose["low"] > 3 * (tight["high"] - tight["low"])
    assert (tight["seeds"], tight["strata"]) == (3, 3)
    # Strata are resampled separately: a seed's good domain never stands in for another domain.
    one = seed_aggregate(np.array([[100.0, 0.0]] * 4))
    assert one["low"] == one["high"] == pytest.approx(50.0)
    with pytest.raises(ValueError, match="seeds x strata"):
        seed_aggregate(np.array([1.0, 2.0]))


def test_the_collision_rate_interval_holds_its_value_beside_the_leg_figures():
    recs = [_rec(i, i % 2 == 0, contacts=int(i < 3)) for i in range(10)]
    for r in recs[:3]:
        r["collision"] = True
    rate = summarise(recs)["collisions_per_100m"]
    assert rate["value"] == pytest.approx(3.0) and rate["low"] < 3.0 < rate["high"]
