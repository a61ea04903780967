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


# Each interval against scipy's own on random inputs, and against an independent construction
# (the inverted test) where scipy is what the function calls.


def test_wilson_is_scipys_and_inverts_the_score_test():
    import numpy as np
    from scipy.stats import binomtest, norm

    from ncl_nav.experiments.stats import wilson

    rng = np.random.default_rng(1)
    z = norm.ppf(0.975)
    for n in [1, 2, 7, *rng.integers(3, 500, size=30)]:
        for k in {0, int(n), *rng.integers(0, n + 1, size=3)}:
            want = binomtest(int(k), int(n)).proportion_ci(0.95, "wilson")
            lo, hi = wilson(k, n)
            assert (lo, hi) == pytest.approx((want.low, want.high), abs=1e-12), (k, n)
            for bound in (lo, hi):  # the score statistic is z at each bound strictly inside (0, 1)
                if 0 < bound < 1:
                    assert (k - n * bound) ** 2 / (n * bound * (1 - bound)) == pytest.approx(z * z, rel=1e-9)
            assert (lo == 0.0) == (k == 0) and (hi == 1.0) == (k == n)
    assert wilson(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="k=3, n=2"):
        wilson(3, 2)


def test_t_interval_is_scipys_at_every_dof_the_old_table_rounded_up():
    import numpy as np
    from scipy import stats as st

    from ncl_nav.experiments.stats import mean_interval

    rng = np.random.default_rng(2)
    for n in [2, 3, 12, 16, 26, 45, 130, *rng.integers(2, 400, size=10)]:
        v = rng.gamma(2.0, size=int(n))
        m, lo, hi = mean_interval(v)
        want = st.t.interval(0.95, len(v) - 1, loc=v.mean(), scale=st.sem(v))
        assert m == pytest.approx(v.mean()) and (lo, hi) == pytest.approx(want, rel=1e-12, abs=1e-12), n
    # dof 11 and 25: a half-width of 2.201 and 2.060 standard errors (not 2.131 and 2.042).
    for n, t in [(12, 2.201), (26, 2.060)]:
        v = np.arange(n, dtype=float)
        m, lo, hi = mean_interval(v)
        assert (hi - m) / st.sem(v) == pytest.approx(t, abs=5e-4)
    assert mean_interval([3.0]) == (3.0, 3.0, 3.0)
    assert all(x != x for x in mean_interval([]))


def test_poisson_score_interval_inverts_the_poisson_score_test():
    import numpy as np
    from scipy.optimize import brentq
    from scipy.stats import chi2

    from ncl_nav.experiments.stats import poisson_score

    def rejects(lam, k):  # the score test's p minus 0.05: zero at the interval's bounds
        return chi2.sf((k - lam) ** 2 / lam, 1) - 0.05

    rng = np.random.default_rng(3)
    for k in [0, 1, 2, 5, *rng.integers(0, 300, size=12)]:
        exposure = float(rng.uniform(0.5, 40.0))
        lo, hi = poisson_score(int(k), exposure)
        want_hi = brentq(rejects, k + 1e-9, k + 50 + 10 * np.sqrt(k + 1), args=(k,))
        want_lo = 0.0 if k == 0 else brentq(rejects, 1e-12, k - 1e-9, args=(k,))
        assert (lo * exposure, hi * exposure) == pytest.approx((want_lo, want_hi), rel=1e-7, abs=1e-9), k
    assert poisson_score(3, 0.0) == (0.0, float("inf"))


def test_mcnemar_is_the_exact_two_sided_binomial_sum():
    import numpy as np
    from scipy.stats import binom

    from ncl_nav.experiments.stats import mcnemar_exact

    rng = np.random.default_rng(4)
    for a, b in [(0, 0), (0, 1), (5, 5), (10, 0), *rng.integers(0, 60, size=(20, 2))]:
        n = int(a + b)
        want = 1.0 if n == 0 else min(1.0, 2 * binom.cdf(min(a, b), n, 0.5))
        assert mcnemar_exact(int(a), int(b)) == pytest.approx(want, rel=1e-9), (a, b)
    with pytest.raises(ValueError, match="-1"):
        mcnemar_exact(-1, 3)


def test_paired_bootstrap_interval_is_scipys_percentile_interval():
    import numpy as np
    from scipy import stats as st

    from ncl_nav.experiments.stats import contacts_per_100

    rng = np.random.default_rng(5)
    for trial in range(4):
        n = int(rng.integers(15, 60))
        met_a, met_b = rng.integers(1, 5, size=n), rng.integers(1, 5, size=n)
        hit_a, hit_b = rng.binomial(met_a, 0.2), rng.binomial(met_b, 0.1)
        a = [_rec(i, True, contacts=int(hit_a[i]), met=int(met_a[i])) for i in range(n)]
        b = [_rec(i, True, contacts=int(hit_b[i]), met=int(met_b[i])) for i in range(n)]
        c = paired_tests(a, b, seed=trial)["contacts_per_100_encounters"]

        def diff(ca, ea, cb, eb, axis=-1):
            return contacts_per_100(ca, ea, axis) - contacts_per_100(cb, eb, axis)

        data = tuple(np.asarray(x, float) for x in (hit_a, met_a, hit_b, met_b))
        want = st.bootstrap(
            data,
            diff,
            paired=True,
            vectorized=True,
            n_resamples=4999,
            method="percentile",
            random_state=np.random.default_rng(trial),
        ).confidence_interval
        assert (c["low"], c["high"]) == pytest.approx((want.low, want.high), rel=1e-12)
        assert c["resamples_without_encounters"] == 0


def test_seed_iqm_interval_is_scipys_stratified_bootstrap():
    import numpy as np
    from scipy import stats as st

    from ncl_nav.experiments.stats import iqm, seed_aggregate

    rng = np.random.default_rng(6)
    for trial in range(4):
        m = rng.normal(60, 15, size=(int(rng.integers(2, 7)), int(rng.integers(1, 6))))
        got = seed_aggregate(m, reps=500, seed=trial)
        # Each stratum (column) is a sample of its own, resampled over seeds apart from the rest.
        want = st.bootstrap(
            tuple(m.T),
            lambda *cols: iqm(np.concatenate(cols)),
            n_resamples=500,
            vectorized=False,
            method="percentile",
            random_state=np.random.default_rng(trial),
        ).confidence_interval
        assert got["iqm"] == pytest.approx(st.trim_mean(m.ravel(), 0.25))
        assert (got["low"], got["high"]) == pytest.approx((want.low, want.high), rel=1e-9)
    assert seed_aggregate(m, seed=3) == seed_aggregate(m, seed=3)  # seeded: the same on a rerun


def test_no_hand_written_quantile_table_is_left():
    import inspect

    from ncl_nav.experiments import stats

    src = inspect.getsource(stats)
    assert not hasattr(stats, "_t95") and "12.706" not in src and "1.95996" not in src


def _strict(text: str):
    import json

    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def test_strict_json_writes_undefined_figures_as_null():
    import numpy as np

    from ncl_nav.experiments.jsonfiles import strict_json

    obj = {"a": float("nan"), "b": [float("inf"), -float("inf"), np.float64("nan")], "c": np.int64(3), "d": 0.5}
    assert _strict(strict_json(obj)) == {"a": None, "b": [None, None, None], "c": 3, "d": 0.5}


def test_a_safety_report_is_retabulated_from_its_episodes_into_strict_json(tmp_path):
    import json

    from ncl_nav.experiments.retabulate import retabulate_safety

    eps_a = [_rec(i, i % 3 > 0, contacts=int(i < 2)) for i in range(12)]
    eps_b = [_rec(i, i % 2 > 0) for i in range(12)]
    stale = {"value": -1.0, "low": -1.0, "high": -1.0}
    report = {
        "episodes": 12,
        "seconds": 30.0,
        "provenance": {"command": "ncl-nav benchmark safety", "commit": "abc1234", "date": "d", "results_version": 9},
        "runs": [
            {"perception": "ncl", "shield": "mask", "summary": {"spl": stale}, "episodes": eps_a},
            {"perception": "vision", "shield": "mask", "summary": {}, "episodes": eps_b},
        ],
    }
    (tmp_path / "safety.json").write_text(json.dumps(report))
    redo = retabulate_safety(tmp_path / "safety.json")
    stored = _strict((tmp_path / "safety.json").read_text())  # NaN (no table leg met) is null
    legs = stored["runs"][0]["summary"]["table_leg_contacts_per_100_encounters"]
    assert legs["encounters"] == 0 and legs["value"] is None
    assert stored["runs"][0]["summary"] == json.loads(json.dumps(summarise(eps_a)).replace("NaN", "null"))
    assert stored["paired"][0]["safe_success"] == redo["paired"][0]["safe_success"]
    prov = stored["provenance"]
    assert prov["retabulated"] and prov["results_version"] == 9 and prov["episodes_from"]["commit"] == "abc1234"
    assert prov["episodes_from"]["seconds"] == 30.0
    text = (tmp_path / "safety.md").read_text()
    assert "Re-tabulated from the episodes this report stores" in text and "| ncl | mask |" in text
    # The file it wrote, null figures and all, re-tabulates to the same bytes but for the date.
    before = (tmp_path / "safety.json").read_text()
    retabulate_safety(tmp_path / "safety.json")
    after = (tmp_path / "safety.json").read_text()
    strip = lambda t: {**_strict(t), "provenance": None}  # noqa: E731
    assert strip(after) == strip(before)
    assert _strict(after)["provenance"]["episodes_from"] == prov["episodes_from"]
    (tmp_path / "other.json").write_text(json.dumps({"runs": [{"perception": "x", "shield": "none"}]}))
    with pytest.raises(ValueError, match="x \\+ none stores no episodes"):
        retabulate_safety(tmp_path / "other.json")
