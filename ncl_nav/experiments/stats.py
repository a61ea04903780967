"""The benchmark's statistics: per-episode records → figures with 95 % intervals.

* success rate, collision rate (episodes with ≥ 1 contact), chair-leg collision rate —
  proportions, with 95 % **Wilson** score intervals (scipy's ``binomtest(...).proportion_ci``);
* SPL and shield interventions per episode — means, with 95 % Student-t intervals (the t
  quantile from ``scipy.stats.t.ppf`` at n − 1 degrees of freedom);
* collisions per 100 m driven — a rate, with the Poisson score (Wilson-style) interval;
* safe success (success with no contact of any kind) — a proportion (Wilson);
* chair-leg (and table-leg) contacts per 100 leg encounters — a proportion of encounters (Wilson;
  a leg is contacted at most once and only after it was encountered);
* time to goal (successes), interventions per metre, metres driven.

Two perceptions run the *same* episodes, so they are also compared pairwise
(:func:`paired_tests`): McNemar's exact test on safe success (:func:`mcnemar_exact`, scipy's
binomial test); on the difference of chair-leg contacts per 100 encounters, a paired bootstrap
interval (``scipy.stats.bootstrap``) and an exact conditional test (p) of equal per-encounter
contact rates, stratified by episode (:func:`conditional_rate_p`).

Across **training seeds** (:func:`seed_aggregate`), a figure is aggregated as rliable does
(Agarwal et al., NeurIPS 2021): the interquartile mean of the seeds × strata scores (strata:
domains or tiers), with a percentile interval from the stratified bootstrap (seeds resampled
with replacement within each stratum, by ``scipy.stats.bootstrap``).

Every bootstrap draws from a numpy Generator of a fixed seed, so a report re-tabulated from the
same episodes has the same bytes."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np


def wilson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion k/n (``(0, 1)`` for n = 0): scipy's
    ``binomtest(k, n).proportion_ci(confidence, "wilson")``, whose bounds are exactly 0 at k = 0
    and 1 at k = n."""
    from scipy.stats import binomtest

    if n <= 0:
        return 0.0, 1.0
    if not 0 <= k <= n or k != int(k) or n != int(n):
        raise ValueError(f"need whole numbers 0 <= k <= n, got k={k}, n={n}")
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def poisson_score(k: int, exposure: float, confidence: float = 0.95) -> tuple[float, float]:
    """Score interval of a Poisson rate k / exposure: the rates λ whose score test
    (k − λ)² / λ ≤ z² does not reject, the Wilson construction for counts. scipy has no such
    interval; the closed form below is the two roots of that quadratic in λ."""
    from scipy.stats import norm

    if exposure <= 0:
        return 0.0, float("inf")
    z = float(norm.ppf(0.5 + confidence / 2))
    a = k + z * z / 2
    half = z * math.sqrt(k + z * z / 4)
    return max(0.0, (a - half) / exposure), (a + half) / exposure


def mean_interval(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float, float]:
    """Mean and its Student-t interval, with the t quantile of scipy (``scipy.stats.t.ppf``)
    at n − 1 degrees of freedom. NaN for no values; a point for one."""
    from scipy.stats import t

    v = np.asarray(values, float)
    if len(v) == 0:
        return float("nan"), float("nan"), float("nan")
    m = float(v.mean())
    if len(v) < 2:
        return m, m, m
    half = float(t.ppf(0.5 + confidence / 2, len(v) - 1)) * float(v.std(ddof=1)) / math.sqrt(len(v))
    return m, m - half, m + half


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided p of McNemar's exact test from the discordant pairs (a yes and b no, and the
    reverse): scipy's binomial test of ``only_a`` in ``only_a + only_b`` at 1/2 (1 without
    discordant pairs)."""
    from scipy.stats import binomtest

    if only_a < 0 or only_b < 0:
        raise ValueError(f"discordant counts must be non-negative, got {only_a} and {only_b}")
    n = int(only_a) + int(only_b)
    return float(binomtest(int(only_a), n, 0.5).pvalue) if n else 1.0


def spl(success: bool, shortest: float, path: float) -> float:
    """Success weighted by path length (Anderson et al. 2018) of one episode."""
    if shortest <= 0:
        raise ValueError(f"shortest path length must be positive, got {shortest}")
    return float(success) * shortest / max(path, shortest)


def summarise(records: Sequence[dict]) -> dict:
    """The benchmark's figures (percentages for rates) with 95 % intervals."""
    n = len(records)

    def prop(key):
        k = sum(bool(r[key]) for r in records)
        lo, hi = wilson(k, n)
        return {"value": 100 * k / n if n else float("nan"), "low": 100 * lo, "high": 100 * hi, "count": k}

    dist = sum(r["path_length"] for r in records)
    k = sum(r["collision"] for r in records)
    rate_lo, rate_hi = poisson_score(k, dist / 100.0)
    s_m, s_lo, s_hi = mean_interval([r["spl"] for r in records])
    i_m, i_lo, i_hi = mean_interval([r["interventions"] for r in records])
    s_lo, s_hi, i_lo = max(0.0, s_lo), min(1.0, s_hi), max(0.0, i_lo)  # the t interval, clipped to the range
    steps = sum(r["steps"] for r in records)
    extra = {}
    if records and "safe_success" in records[0]:  # records from before the leg counts lack them
        extra["safe_success"] = prop("safe_success")
        for leg in ("chair_leg", "table_leg"):
            met = sum(r["leg_encounters"][leg] for r in records)
            hit = sum(r["leg_contacts"][leg] for r in records)
            lo, hi = wilson(hit, met)
            extra[f"{leg}_contacts_per_100_encounters"] = {
                "value": 100 * hit / met if met else float("nan"),
                "low": 100 * lo,
                "high": 100 * hi,
                "contacts": hit,
                "encounters": met,
            }
        t_m, t_lo, t_hi = mean_interval([r["time_to_goal"] for r in records if r["success"]])
        extra["time_to_goal"] = {"value": t_m, "low": t_lo, "high": t_hi}
        if "timed_out" in records[0]:  # records from before the freeze count lack it
            extra["timed_out"], extra["frozen"] = prop("timed_out"), prop("frozen")
        extra["interventions_per_metre"] = sum(r["interventions"] for r in records) / dist if dist else float("nan")
        extra["metres"] = dist
    return {
        "episodes": n,
        "success": prop("success"),
        "collision": prop("collision"),
        "chair_leg_collision": prop("chair_leg_collision"),
        "spl": {"value": s_m, "low": s_lo, "high": s_hi},
        "collisions_per_100m": {
            "value": 100 * k / dist if dist else float("nan"),
            "low": rate_lo,
            "high": rate_hi,
            "metres": dist,
        },
        "interventions_per_episode": {"value": i_m, "low": i_lo, "high": i_hi},
        "steps_per_second": steps / max(1e-9, sum(r["seconds"] for r in records)),
        **extra,
    }


def contacts_per_100(contacts: np.ndarray, encounters: np.ndarray, axis: int = -1) -> np.ndarray:
    """100 × total contacts / total encounters along ``axis`` (NaN without encounters)."""
    met = encounters.sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(met > 0, 100.0 * contacts.sum(axis=axis) / np.maximum(met, 1), np.nan)


def paired_tests(a: Sequence[dict], b: Sequence[dict], leg: str = "chair_leg", seed: int = 0) -> dict:
    """Compare two configurations that ran the same episodes (records in the same order).

    ``safe_success``: McNemar's exact test — a two-sided binomial test on the discordant pairs
    (a safe and b not, and the reverse). ``contacts``: the difference a − b of contacts per 100
    encounters, its 95 % paired-bootstrap percentile interval (episodes resampled together;
    resamples without encounters on one side are left out and counted) and the two-sided p of
    :func:`conditional_rate_p`. Both carry each side's own figures: its safe episodes
    (``a_safe``, ``a_percent``, …) and its contacts and encounters (``a_counts``, ``b_counts``)."""
    from scipy import stats as st

    if len(a) != len(b) or any((x["seed"], x["domain"]) != (y["seed"], y["domain"]) for x, y in zip(a, b)):
        raise ValueError("paired tests need the same episodes in the same order")
    sa = np.array([r["safe_success"] for r in a], bool)
    sb = np.array([r["safe_success"] for r in b], bool)
    only_a, only_b = int((sa & ~sb).sum()), int((~sa & sb).sum())
    p_mcnemar = mcnemar_exact(only_a, only_b)
    ca = np.array([r["leg_contacts"][leg] for r in a], float)
    ea = np.array([r["leg_encounters"][leg] for r in a], float)
    cb = np.array([r["leg_contacts"][leg] for r in b], float)
    eb = np.array([r["leg_encounters"][leg] for r in b], float)

    def diff(ca, ea, cb, eb, axis=-1):
        return contacts_per_100(ca, ea, axis) - contacts_per_100(cb, eb, axis)

    observed = float(diff(ca, ea, cb, eb))
    contacts = {"difference": observed, "low": float("nan"), "high": float("nan"), "p": float("nan")}
    if ea.sum() > 0 and eb.sum() > 0 and len(a) > 1:
        rng = np.random.default_rng(seed)
        if (ca + cb).sum() > 0:
            # The resampled distribution itself: a resample without encounters on one side has no rate
            # (scipy warns about those; they are left out and counted here instead).
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", getattr(st, "DegenerateDataWarning", RuntimeWarning))
                res = st.bootstrap(
                    (ca, ea, cb, eb),
                    diff,
                    paired=True,
                    vectorized=True,
                    n_resamples=4999,
                    random_state=rng,
                    method="percentile",
                )
            contacts["low"], contacts["high"] = _percentile_interval(res)
            contacts["resamples_without_encounters"] = int(np.isnan(res.bootstrap_distribution).sum())

            contacts["p"] = conditional_rate_p(ca, ea, cb, eb)
        else:
            contacts.update(low=0.0, high=0.0, p=1.0)
    # Each side's own figures beside the test, so a reader (and the goal checks) need not pool
    # the episodes again to know what was compared.
    contacts["a_counts"] = {"contacts": int(ca.sum()), "encounters": int(ea.sum())}
    contacts["b_counts"] = {"contacts": int(cb.sum()), "encounters": int(eb.sum())}
    safe = {"a_only": only_a, "b_only": only_b, "p": p_mcnemar}
    safe.update(a_safe=int(sa.sum()), b_safe=int(sb.sum()), a_percent=_pct(sa), b_percent=_pct(sb))
    return {"episodes": len(a), "safe_success": safe, "contacts_per_100_encounters": contacts}


def _pct(flags: np.ndarray) -> float:
    return 100.0 * float(flags.mean()) if len(flags) else float("nan")


def conditional_rate_p(ca, ea, cb, eb) -> float:
    """Two-sided exact p that an encounter ends in a contact as often with a as with b,
    conditional on each episode's contacts and encounters (episodes as strata).

    A leg is contacted at most once and only after it was encountered, so episode *i* holds
    ea_i + eb_i encounters of which K_i = ca_i + cb_i ended in contact. Under the null the K_i
    contacts fall on a's ea_i encounters as a draw without replacement: ca_i is hypergeometric
    (Fisher's exact test in one episode; over episodes, the exact stratified test of a common
    odds ratio of 1). The sum of ca_i has the convolution of those distributions, and p sums the
    outcomes no likelier than the observed one, as :func:`scipy.stats.fisher_exact` does.

    Why conditional: a configuration that stalls meets fewer legs, and a test that swaps whole
    episodes (contacts with their encounters) between a and b rejects on that difference in
    exposure alone. On the gauntlet it gave p = 0.0002 for 0 contacts in 426 encounters against 1
    in 232. Counts must be whole numbers with contacts ≤ encounters (ValueError otherwise)."""
    from scipy.stats import hypergeom

    arrays = [np.asarray(x, float) for x in (ca, ea, cb, eb)]
    if any((x < 0).any() or (x != np.rint(x)).any() for x in arrays):
        raise ValueError("contacts and encounters must be non-negative whole numbers")
    ca, ea, cb, eb = (np.rint(x).astype(int) for x in arrays)
    if (ca > ea).any() or (cb > eb).any():
        raise ValueError("an episode has more contacts than encounters (a leg is contacted once, once met)")
    k = ca + cb
    pmf = np.ones(1)
    for ki, ai, bi in zip(k[k > 0], ea[k > 0], eb[k > 0]):
        pmf = np.convolve(pmf, hypergeom.pmf(np.arange(ki + 1), ai + bi, ai, ki))
    observed = int(ca[k > 0].sum())
    return float(min(1.0, pmf[pmf <= pmf[observed] * (1 + 1e-7)].sum()))


def iqm(scores) -> float:
    """Interquartile mean: the mean of the middle 50 % of the scores (25 % trimmed each side)."""
    from scipy.stats import trim_mean

    flat = np.asarray(scores, float).ravel()
    flat = flat[~np.isnan(flat)]
    return float(trim_mean(flat, 0.25)) if len(flat) else float("nan")


def _percentile_interval(res, confidence: float = 0.95) -> tuple[float, float]:
    """The percentile interval of a :func:`scipy.stats.bootstrap` result; where some resamples
    have no value (NaN: a resample without encounters, or with no scored cell), the same
    percentiles of the resamples that have one, since scipy's interval is then NaN."""
    boot = np.asarray(res.bootstrap_distribution, float)
    finite = boot[np.isfinite(boot)]
    if len(finite) == len(boot):
        return float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not len(finite):
        return float("nan"), float("nan")
    a = 100 * (1.0 - confidence) / 2
    lo, hi = np.percentile(finite, [a, 100 - a])
    return float(lo), float(hi)


def _iqm_rows(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """:func:`iqm` of every slice along ``axis`` at once (NaN left out, as there): the bootstrap's
    statistic over thousands of resamples."""
    x = np.sort(np.moveaxis(np.asarray(x, float), axis, -1), axis=-1)  # NaN sorts last
    valid = (~np.isnan(x)).sum(axis=-1, keepdims=True)
    cut = (valid * 0.25).astype(int)  # scipy's trim_mean: int(0.25 * n) off each end
    at = np.arange(x.shape[-1])
    keep = (at >= cut) & (at < valid - cut)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(keep, x, 0.0).sum(axis=-1) / keep.sum(axis=-1)


def seed_aggregate(scores, reps: int = 2000, seed: int = 0, confidence: float = 0.95) -> dict:
    """IQM of a seeds × strata score matrix and its stratified-bootstrap percentile interval,
    as rliable computes it: :func:`scipy.stats.bootstrap` with each stratum's column as its own
    sample (so resampled over seeds independently of the other strata) and the IQM of all the
    resampled cells as the statistic, seeded by ``seed``. NaN cells (a stratum where a seed met
    no leg) are left out of every IQM. With one seed there is nothing to resample: the interval
    is the IQM itself."""
    from scipy import stats as st

    m = np.asarray(scores, float)
    if m.ndim != 2 or m.shape[0] < 1:
        raise ValueError(f"scores must be a seeds x strata matrix, got shape {m.shape}")
    n, k = m.shape
    centre = iqm(m)
    if n == 1 or np.isnan(m).all():
        lo = hi = centre
    else:
        with warnings.catch_warnings():
            # Identical seeds make a degenerate distribution: its percentiles are still the answer.
            warnings.simplefilter("ignore", getattr(st, "DegenerateDataWarning", RuntimeWarning))
            res = st.bootstrap(
                tuple(m.T),
                lambda *columns, axis=-1: _iqm_rows(np.concatenate(columns, axis=axis), axis),
                n_resamples=reps,
                vectorized=True,
                confidence_level=confidence,
                method="percentile",
                random_state=np.random.default_rng(seed),
            )
        lo, hi = _percentile_interval(res, confidence)
    return {
        "iqm": centre,
        "mean": float(np.nanmean(m)) if not np.isnan(m).all() else float("nan"),
        "low": float(lo),
        "high": float(hi),
        "seeds": n,
        "strata": k,
    }
