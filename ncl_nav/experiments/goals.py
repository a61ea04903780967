"""The issue's headline goals, checked on a report's own paired tests.

Step 3 asks, on the gauntlet with the mask shield: are NCL's chair-leg contacts per 100
encounters at most a third of vision-only's, at a safe success at least vision-only's, with the
paired test at p < 0.05, and is NCL's safe success within 5 points of the oracle's? Each check
here reads one paired-test record (:func:`ncl_nav.experiments.stats.paired_tests`, which carries
both sides' figures), so a verdict always rests on the same episodes as the test beside it. The
checks say what held and how strong the evidence is; they never round a lack of evidence into a
finding: with no chair-leg contact on either side the ratio "holds" only trivially, and the
table says so.
"""

from __future__ import annotations

from collections.abc import Sequence

#: The contact-rate goal: the subject's rate at most this fraction of the baseline's.
RATIO = 1 / 3
#: The near-oracle goal: the subject's safe success at most this many points below the reference's.
MARGIN = 5.0
#: The significance level the goal names.
ALPHA = 0.05


def _test(paired: Sequence[dict], where: dict, a: str, b: str) -> tuple[dict, bool] | None:
    """The paired test of ``a`` against ``b`` among the records matching ``where``, and whether it
    was run the other way round (b against a)."""
    for t in paired:
        if any(t.get(k) != v for k, v in where.items()):
            continue
        if (t["a"], t["b"]) == (a, b):
            return t, False
        if (t["a"], t["b"]) == (b, a):
            return t, True
    return None


def _sides(t: dict, flipped: bool) -> tuple[dict, dict, dict, dict]:
    ss, c = t["safe_success"], t["contacts_per_100_encounters"]
    first, second = ("b", "a") if flipped else ("a", "b")
    return (
        {"safe": ss[first], **c[first]},
        {"safe": ss[second], **c[second]},
        ss,
        c,
    )


def _rate(side: dict) -> float:
    return float("nan") if not side["encounters"] else 100.0 * side["contacts"] / side["encounters"]


def goal_checks(
    paired: Sequence[dict],
    group: Sequence[str] = ("shield",),
    subject: str = "ncl",
    baseline: str = "vision",
    reference: str = "oracle",
) -> list[dict]:
    """The three goals for every group (the values of ``group``'s keys, e.g. protocol × seed ×
    shield) whose paired tests include ``subject`` against ``baseline`` (the first two) or
    ``reference`` (the third). Records made before the tests carried each side's figures are
    skipped. Each check: the group's keys, ``goal``, ``subject`` and ``other`` (their figures, as
    text), ``held`` (bool), ``evidence`` (text) and ``p``."""
    checks: list[dict] = []
    groups = dict.fromkeys(tuple(t.get(k) for k in group) for t in paired)
    for values in groups:
        where = dict(zip(group, values))
        vs_base = _test(paired, where, subject, baseline)
        if vs_base and "a" in vs_base[0]["safe_success"]:
            s, o, ss, c = _sides(*vs_base)
            rs, ro = _rate(s), _rate(o)
            p = c["p"]
            if s["contacts"] + o["contacts"] == 0:
                held, evidence = True, "no chair-leg contact on either side: holds trivially, no evidence"
            elif rs != rs or ro != ro:
                held, evidence = False, "a side met no leg: no rate to compare"
            else:
                held = rs <= RATIO * ro
                strength = "significant" if p == p and p < ALPHA else "not significant"
                evidence = f"conditional p = {p:.3g} ({strength} at {ALPHA})"
            checks.append(
                {
                    **where,
                    "goal": f"{subject}'s chair-leg contacts / 100 encounters ≤ ⅓ of {baseline}'s",
                    "subject": f"{rs:.2f} ({s['contacts']} / {s['encounters']})",
                    "other": f"{ro:.2f} ({o['contacts']} / {o['encounters']})",
                    "held": bool(held),
                    "evidence": evidence,
                    "p": p,
                }
            )
            mine, theirs = ss["b_only"] if vs_base[1] else ss["a_only"], ss["a_only"] if vs_base[1] else ss["b_only"]
            strength = "significant" if ss["p"] < ALPHA else "not significant"
            checks.append(
                {
                    **where,
                    "goal": f"{subject}'s safe success ≥ {baseline}'s",
                    "subject": f"{s['safe']:.1f} %",
                    "other": f"{o['safe']:.1f} %",
                    "held": bool(s["safe"] >= o["safe"]),
                    "evidence": f"safe only with {subject} / only with {baseline}: {mine} / {theirs}, "
                    f"McNemar p = {ss['p']:.3g} ({strength})",
                    "p": ss["p"],
                }
            )
        vs_ref = _test(paired, where, subject, reference)
        if vs_ref and "a" in vs_ref[0]["safe_success"]:
            s, o, ss, _ = _sides(*vs_ref)
            gap = s["safe"] - o["safe"]
            checks.append(
                {
                    **where,
                    "goal": f"{subject}'s safe success within {MARGIN:g} points of {reference}'s",
                    "subject": f"{s['safe']:.1f} %",
                    "other": f"{o['safe']:.1f} %",
                    "held": bool(gap >= -MARGIN),
                    "evidence": f"{gap:+.1f} points, McNemar p = {ss['p']:.3g}",
                    "p": ss["p"],
                }
            )
    return checks


def goal_lines(checks: Sequence[dict], group: Sequence[str] = ("shield",)) -> list[str]:
    """The goals table (Markdown lines): one row per check, led by the columns ``group``."""
    if not checks:
        return []
    lines = [
        "**Goals** (step 3's headline, checked on the paired tests above: same episodes, same records)",
        "",
        f"| {' | '.join(group)} | goal | subject | other | held? | evidence |",
        "|" + "---|" * (len(group) + 5),
    ]
    for c in checks:
        lead = " | ".join(str(c.get(k)) for k in group)
        lines.append(
            f"| {lead} | {c['goal']} | {c['subject']} | {c['other']} | {'yes' if c['held'] else '**no**'} "
            f"| {c['evidence']} |"
        )
    return lines
