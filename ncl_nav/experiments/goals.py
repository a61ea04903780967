"""The issue's headline goals, checked on a report's own paired tests.

Step 3 asks, on the gauntlet with protocol (a) and the mask shield: are NCL's chair-leg contacts
per 100 encounters at most a third of vision-only's, at a safe success at least vision-only's,
with the paired test at p < 0.05, and is NCL's safe success within 5 points of the oracle's?
Each check reads one paired-test record (:func:`ncl_nav.experiments.stats.paired_tests`, which
carries both sides' counts), so a verdict rests on the same episodes as the test beside it, and
compares whole counts, so a case on the boundary is decided exactly.

A verdict is ``True`` (held), ``False`` (did not) or ``None`` (not shown): a contact ratio within
the bound but not significant at :data:`ALPHA`, or no contact on either side, is not rounded
into a finding.
"""

from __future__ import annotations

from collections.abc import Sequence
from fractions import Fraction

#: The contact-rate goal: the subject's rate at most this fraction of the baseline's.
RATIO = Fraction(1, 3)
#: The near-oracle goal: the subject's safe success at most this many points below the reference's.
MARGIN = 5
#: The significance level the goal names.
ALPHA = 0.05
#: The shields the goals are checked on (the issue names the mask shield).
GOAL_SHIELDS = ("mask",)


def _test(paired: Sequence[dict], where: dict, a: str, b: str) -> tuple[dict, dict, dict] | None:
    """The paired test of ``a`` against ``b`` (in either order) among the records matching
    ``where``, with ``a``'s and ``b``'s figures: (test, a's side, b's side). None without one, or
    for a record made before the tests carried each side's figures."""
    for t in paired:
        if any(t.get(k) != v for k, v in where.items()) or {t["a"], t["b"]} != {a, b}:
            continue
        ss, c = t["safe_success"], t["contacts_per_100_encounters"]
        if "a_safe" not in ss or "a_counts" not in c:
            return None
        one, two = ("a", "b") if t["a"] == a else ("b", "a")
        return t, _side(ss, c, one), _side(ss, c, two)
    return None


def _side(ss: dict, c: dict, x: str) -> dict:
    """One side (``x``: ``a`` or ``b``) of a paired test: safe episodes and %, discordant episodes,
    chair-leg contacts and encounters."""
    return {"safe": ss[f"{x}_safe"], "percent": ss[f"{x}_percent"], "only": ss[f"{x}_only"], **c[f"{x}_counts"]}


def _rate(side: dict) -> str:
    rate = 100.0 * side["contacts"] / side["encounters"] if side["encounters"] else float("nan")
    return f"{rate:.2f} ({side['contacts']} / {side['encounters']})"


def goal_checks(
    paired: Sequence[dict],
    group: Sequence[str] = ("shield",),
    subject: str = "ncl",
    baseline: str = "vision",
    reference: str = "oracle",
    shields: Sequence[str] = GOAL_SHIELDS,
) -> list[dict]:
    """The three goals for every group (the values of ``group``'s keys, e.g. protocol × seed ×
    shield) on ``shields`` whose paired tests include ``subject`` against ``baseline`` (the first
    two) or ``reference`` (the third). Records made before the tests carried each side's figures
    are skipped. Each check: the group's keys, ``goal``, ``subject`` and ``other`` (their figures,
    as text), ``held`` (True, False, or None: not shown), ``evidence`` (text) and ``p``."""
    checks: list[dict] = []
    groups = dict.fromkeys(tuple(t.get(k) for k in group) for t in paired if t.get("shield") in shields)
    for values in groups:
        where = dict(zip(group, values))
        found = _test(paired, where, subject, baseline)
        if found:
            test, s, o = found
            p = test["contacts_per_100_encounters"]["p"]
            significant = p == p and p < ALPHA
            if s["contacts"] + o["contacts"] == 0:
                held, evidence = None, "no chair-leg contact on either side: no evidence either way"
            elif not (s["encounters"] and o["encounters"]):
                held, evidence = None, "a side met no leg: no rate to compare"
            else:
                # cs / es ≤ RATIO · co / eo, in whole numbers (exact on the boundary)
                within = s["contacts"] * o["encounters"] * RATIO.denominator <= (
                    RATIO.numerator * o["contacts"] * s["encounters"]
                )
                held = (True if significant else None) if within else False
                evidence = (
                    f"{'within' if within else 'above'} ⅓; conditional p = {p:.3g} "
                    f"({'significant' if significant else 'not significant'} at {ALPHA})"
                )
            checks.append(
                {
                    **where,
                    "goal": f"{subject}'s chair-leg contacts / 100 encounters ≤ ⅓ of {baseline}'s, p < {ALPHA}",
                    "subject": _rate(s),
                    "other": _rate(o),
                    "held": held,
                    "evidence": evidence,
                    "p": p,
                }
            )
            mcnemar = test["safe_success"]["p"]
            checks.append(
                {
                    **where,
                    "goal": f"{subject}'s safe success ≥ {baseline}'s",
                    "subject": f"{s['percent']:.1f} %",
                    "other": f"{o['percent']:.1f} %",
                    "held": s["safe"] >= o["safe"],
                    "evidence": f"safe only with {subject} / only with {baseline}: {s['only']} / {o['only']}, "
                    f"McNemar p = {mcnemar:.3g} ({'significant' if mcnemar < ALPHA else 'not significant'})",
                    "p": mcnemar,
                }
            )
        found = _test(paired, where, subject, reference)
        if found:
            test, s, o = found
            n = test["episodes"]
            # 100 · (ks − ko) / n ≥ −MARGIN, in whole numbers
            checks.append(
                {
                    **where,
                    "goal": f"{subject}'s safe success within {MARGIN} points of {reference}'s",
                    "subject": f"{s['percent']:.1f} %",
                    "other": f"{o['percent']:.1f} %",
                    "held": 100 * (s["safe"] - o["safe"]) >= -MARGIN * n,
                    "evidence": f"{s['percent'] - o['percent']:+.1f} points, McNemar p = "
                    f"{test['safe_success']['p']:.3g}",
                    "p": test["safe_success"]["p"],
                }
            )
    return checks


_VERDICT = {True: "yes", False: "**no**", None: "not shown"}


def goal_lines(checks: Sequence[dict], group: Sequence[str] = ("shield",)) -> list[str]:
    """The goals table (Markdown lines): one row per check, led by the columns ``group``."""
    if not checks:
        return []
    lines = [
        "**Goals** (the benchmark's headline goals, set on the gauntlet with protocol a and the mask shield; "
        "checked on this report's episodes and the paired tests above; *not shown*: within the bound but not "
        "significant, or no contact to compare)",
        "",
        f"| {' | '.join(group)} | goal | subject | other | held? | evidence |",
        "|" + "---|" * (len(group) + 5),
    ]
    for c in checks:
        lead = " | ".join(str(c.get(k)) for k in group)
        lines.append(
            f"| {lead} | {c['goal']} | {c['subject']} | {c['other']} | {_VERDICT[c['held']]} | {c['evidence']} |"
        )
    return lines
