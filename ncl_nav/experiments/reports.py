"""Reports of the safety benchmark: the Markdown table, the bar plot of collision rates by
class, and the files ``ncl-nav benchmark safety`` writes.

``safety.json`` holds the report: the sweep's settings (``episodes``, ``domains``, ``suite``,
``seed``, ``max_steps``, ``sensors``, ``protocol``, ``seconds``), its ``provenance`` (command,
commit, machine, date, results version; ``episodes_from`` names the run that made the episodes
when they were taken from a store or re-tabulated), ``runs`` (one per perception × shield: its
``summary`` of :func:`~ncl_nav.experiments.stats.summarise`, ``by_domain`` and ``by_tier``
summaries, and every episode record), the ``paired`` tests and the ``goals`` checks. A figure is
``{"value", "low", "high", ...}`` (percentages for rates). The file is strict JSON
(:func:`strict_json`): a figure without a value — NaN (no successes to time, no leg met) or
infinite (no metres driven) — is written as ``null``, so any JSON parser reads it.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ncl_nav.experiments.goals import goal_lines
from ncl_nav.experiments.jsonfiles import strict_json
from ncl_nav.experiments.stats import wilson


def line(r: dict) -> str:
    """One configuration's figures on one line (``ncl-nav evaluate``)."""
    s = r["summary"]
    return (
        f"{r['perception']:>7} + {r['shield']:<5} success {s['success']['value']:5.1f}% "
        f"[{s['success']['low']:.1f}, {s['success']['high']:.1f}]  SPL {s['spl']['value']:.3f}  "
        f"collision {s['collision']['value']:5.1f}% [{s['collision']['low']:.1f}, {s['collision']['high']:.1f}]  "
        f"chair-leg {s['chair_leg_collision']['value']:5.1f}% "
        f"[{s['chair_leg_collision']['low']:.1f}, {s['chair_leg_collision']['high']:.1f}]  "
        f"per 100 m {s['collisions_per_100m']['value']:.2f}  "
        f"interventions/ep {s['interventions_per_episode']['value']:.1f}"
    )


def _undefined(v: float | None) -> bool:
    """A figure without a value: NaN in memory, ``null`` (None) once read back from the JSON."""
    return v is None or v != v


def _cell(m: dict, pct: bool = True) -> str:
    if _undefined(m["value"]):
        return "–"
    return (
        f"{m['value']:.1f} [{m['low']:.1f}, {m['high']:.1f}]"
        if pct
        else f"{m['value']:.2f} [{m['low']:.2f}, {m['high']:.2f}]"
    )


def _leg(s: dict, leg: str = "chair_leg") -> str:
    m = s.get(f"{leg}_contacts_per_100_encounters")
    if m is None:
        return "–"
    if not m["encounters"]:
        return "– (0 met)"
    return f"{m['value']:.1f} [{m['low']:.1f}, {m['high']:.1f}] ({m['contacts']}/{m['encounters']})"


def _num(v: float) -> str:
    return "–" if _undefined(v) else f"{v:.1f}"  # no successes to time


def _pct(s: dict, key: str) -> str:
    return _cell(s[key]) if key in s else "–"


def _reuse_lines(prov: dict, runs: list) -> list[str]:
    """Header lines of a report that took configurations from its store: how many, whose episodes
    (a pure re-tabulation's source run) and who ran each configuration."""
    made = prov.get("episodes_from")
    source = (
        f"; every episode from `{made.get('command')}` · commit `{made.get('commit')}` · "
        f"{made.get('date')} · {made.get('seconds') or 0:,.0f} s"
        if made
        else ""
    )
    total = prov["configurations_reused"] + prov["configurations_run"]
    made_by = [
        f"{r['perception']} + {r['shield']}: "
        + (
            f"`{r['provenance'].get('commit')}`, {r['provenance'].get('date')}, "
            f"{r['provenance'].get('seconds') or 0:,.0f} s"
            if isinstance(r.get("provenance"), dict)
            else "not recorded (stored before configurations kept their provenance)"
        )
        for r in runs
    ]
    return [
        f"*{prov['configurations_reused']} of {total} configurations taken from the store (finished by earlier runs)"
        f"{source}*",
        "",
        "*Each configuration was run by: " + "; ".join(made_by) + ".*",
    ]


def _retabulated_lines(prov: dict) -> list[str]:
    """The header line of a report re-tabulated from the episodes it stores: whose episodes."""
    made = prov.get("episodes_from") or {}
    if not made.get("command") and not made.get("commit"):
        return ["*Re-tabulated from the episodes this report stores (the run that made them is not recorded)*"]
    seconds = f" · {made['seconds']:,.0f} s" if made.get("seconds") else ""
    return [
        f"*Re-tabulated from the episodes this report stores; they are those of `{made.get('command')}` · "
        f"commit `{made.get('commit')}` · {made.get('date')}{seconds}*"
    ]


def markdown(report: dict) -> str:
    """The safety tables: one row per perception × shield (95 % intervals in brackets), then the
    same figures per domain and per tier, then the paired tests; headed by the command, commit,
    machine and date that made them where the report records them."""
    prov = report.get("provenance")
    head = []
    if prov:
        version = f" · results version {prov['results_version']}" if prov.get("results_version") is not None else ""
        head = [
            f"*`{prov.get('command') or '(from Python)'}` · commit `{prov.get('commit')}` · {prov.get('machine')} · "
            f"{prov.get('date')}{version}*",
        ]
        if prov.get("retabulated"):
            head += _retabulated_lines(prov)
        elif prov.get("configurations_reused"):
            head += _reuse_lines(prov, report.get("runs", []))
        head.append("")
    lines = [
        *head,
        "| perception | shield | success % | safe success % | SPL | collision % | chair-leg contacts / 100 encounters "
        "| table-leg contacts / 100 encounters | collisions / 100 m | interventions / m | metres | time to goal s "
        "| timed out % | frozen % |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["runs"]:
        s = r["summary"]
        ttg = s.get("time_to_goal")  # absent from records made before the leg counts: dashes
        cells = [
            r["perception"],
            r["shield"],
            _cell(s["success"]),
            _pct(s, "safe_success"),
            _cell(s["spl"], False),
            _cell(s["collision"]),
            _leg(s) if ttg else "–",
            _leg(s, "table_leg") if ttg else "–",
            _cell(s["collisions_per_100m"], False),
            f"{s['interventions_per_metre']:.2f}" if ttg else "–",
            f"{s['collisions_per_100m']['metres']:.0f}",
            _num(ttg["value"]) if ttg else "–",
            _pct(s, "timed_out"),
            _pct(s, "frozen"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    for group, title in (("by_tier", "tier"), ("by_domain", "domain")):
        if not any(group in r for r in report["runs"]):
            continue
        lines += [
            "",
            f"**Per {title}**",
            "",
            f"| perception | shield | {title} | episodes | success % | safe success % | collision % "
            "| chair-leg contacts / 100 encounters | frozen % |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in report["runs"]:
            for name, s in r.get(group, {}).items():
                lines.append(
                    f"| {r['perception']} | {r['shield']} | {name} | {s['episodes']} | {_cell(s['success'])} | "
                    f"{_pct(s, 'safe_success')} | {_cell(s['collision'])} | {_leg(s)} | {_pct(s, 'frozen')} |"
                )
    lines += collision_lines(report)
    if report.get("paired"):
        lines += ["", *paired_lines(report["paired"])]
    if report.get("goals"):
        lines += ["", *goal_lines(report["goals"])]
    return "\n".join(lines)


def paired_lines(paired: list[dict], first: tuple[str, ...] = ("shield",)) -> list[str]:
    """The paired-tests table: one row per pair of perceptions that ran the same episodes, led by
    the columns ``first`` of each test record (e.g. protocol and seed in the seeds report)."""
    lines = [
        "**Paired tests** (same episodes): McNemar's exact test on safe success (episodes safe only "
        "with a / only with b); chair-leg contacts per 100 encounters, a − b with its 95 % paired-bootstrap "
        "interval and the exact conditional p of equal per-encounter rates (episodes as strata)",
        "",
        f"| {' | '.join(first)} | a | b | safe only a / only b | McNemar p | Δ contacts / 100 encounters [95 %] "
        "| conditional p |",
        "|" + "---|" * (len(first) + 6),
    ]
    for t in paired:
        ss, c = t["safe_success"], t["contacts_per_100_encounters"]
        # No encounters on a side: no rate, no interval, no test.
        diff = "–" if _undefined(c["difference"]) else f"{c['difference']:+.1f}"
        band = "" if _undefined(c["low"]) else f" [{c['low']:+.1f}, {c['high']:+.1f}]"
        p = "–" if _undefined(c["p"]) else f"{c['p']:.3g}"
        lines.append(
            f"| {' | '.join(str(t[k]) for k in first)} | {t['a']} | {t['b']} | {ss['a_only']} / {ss['b_only']} | "
            f"{ss['p']:.3g} | {diff}{band} | {p} |"
        )
    return lines


_CELL = {-1: "unknown", 0: "free", 1: "obstacle"}


def collision_lines(report: dict, limit: int = 40) -> list[str]:
    """Each collision's first contact (runs with a shield; at most ``limit`` rows): where, what,
    how fast, and what the shield's costmap held there — the remaining-collision analysis."""
    rows = []
    for r in report["runs"]:
        if r["shield"] == "none":
            continue
        for e in r["episodes"]:
            c = e.get("first_contact")
            if c:
                rows.append((r, e, c))
    if not rows:
        return []
    lines = [
        "",
        f"**Collisions** — the first contact of each collision episode with a shield ({len(rows)}"
        + (f", the first {limit} shown" if len(rows) > limit else "")
        + "): the costmap *held* the obstacle when a lethal cell lay within 0.1 m of the contact point, "
        "before the step (what the shield judged) and after it",
        "",
        "| perception | shield | domain | tier | seed | class | step | speed m/s | shield stepped in "
        "| held before / after | camera / lidar cell |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r, e, c in rows[:limit]:
        lines.append(
            f"| {r['perception']} | {r['shield']} | {e['domain']} | {e.get('tier') or '–'} | {e['seed']} | "
            f"{c['class']} | {c['step']} | {c['speed']:.2f} | {'yes' if c['shield_intervened'] else 'no'} | "
            f"{c.get('held_before', '?')} / {c['held_cells']} | "
            f"{_CELL.get(c['cell_camera'], '?')} / {_CELL.get(c['cell_lidar'], '?')} |"
        )
    return lines


#: Bar groups of the plot: every contact, then contacts by class (an episode counts once per class).
PLOT_CLASSES = (
    ("any contact", None, (90, 90, 220)),
    ("chair leg", ("chair_leg",), (60, 160, 60)),
    ("low obstacle", ("low_obstacle",), (230, 150, 40)),
    ("other", None, (150, 150, 150)),
)


def class_rates(run: dict) -> list[tuple[str, float, float, float]]:
    """(label, rate %, Wilson low, high) of episodes with a collision, overall and by class."""
    eps = run["episodes"]
    named = {c for _, classes, _ in PLOT_CLASSES if classes for c in classes}
    out = []
    for label, classes, _ in PLOT_CLASSES:
        if label == "any contact":
            k = sum(bool(e["collision_classes"]) for e in eps)
        elif classes is None:
            k = sum(any(c not in named for c in e["collision_classes"]) for e in eps)
        else:
            k = sum(any(c in classes for c in e["collision_classes"]) for e in eps)
        lo, hi = wilson(k, len(eps))
        out.append((label, 100.0 * k / len(eps), 100.0 * lo, 100.0 * hi))
    return out


def bar_plot(report: dict, out: str | Path, width: int = 960, height: int = 380) -> Path:
    """Collision rates per configuration — any contact, then by class — with 95 % Wilson intervals."""
    groups = [
        (
            r["perception"],
            r["shield"],
            [(v, lo, hi, c) for (_, v, lo, hi), (_, _, c) in zip(class_rates(r), PLOT_CLASSES)],
        )
        for r in report["runs"]
    ]
    legend = [(label, colour) for label, _, colour in PLOT_CLASSES]
    return grouped_bars(groups, legend, "episodes with a collision, by class (95% Wilson):", out, width, height)


#: Bars of the per-encounter plot: contacts per 100 encounters of each leg class.
LEG_BARS = (("chair leg", "chair_leg", (60, 160, 60)), ("table leg", "table_leg", (200, 120, 60)))
TIER_COLOURS = ((70, 130, 220), (230, 150, 40), (160, 80, 200), (220, 70, 70), (120, 120, 120))


def leg_plot(report: dict, out: str | Path) -> Path:
    """Leg contacts per 100 encounters per configuration, by class, with 95 % Wilson intervals."""
    groups = []
    for r in report["runs"]:
        bars = []
        for _, leg, colour in LEG_BARS:
            m = r["summary"].get(f"{leg}_contacts_per_100_encounters") or {"value": 0, "low": 0, "high": 0}
            bars.append((m["value"] if m.get("encounters") else 0.0, m["low"], m["high"], colour))
        groups.append((r["perception"], r["shield"], bars))
    legend = [(label, colour) for label, _, colour in LEG_BARS]
    return grouped_bars(groups, legend, "leg contacts per 100 encounters (95% Wilson):", out)


def tier_plot(report: dict, out: str | Path) -> Path | None:
    """Chair-leg contacts per 100 encounters per configuration, one bar per suite tier."""
    tiers = list(dict.fromkeys(t for r in report["runs"] for t in r.get("by_tier", {})))
    if not tiers:
        return None
    groups = []
    for r in report["runs"]:
        bars = []
        for i, t in enumerate(tiers):
            m = r.get("by_tier", {}).get(t, {}).get("chair_leg_contacts_per_100_encounters") or {}
            colour = TIER_COLOURS[i % len(TIER_COLOURS)]
            bars.append(
                (m.get("value", 0.0) if m.get("encounters") else 0.0, m.get("low", 0.0), m.get("high", 0.0), colour)
            )
        groups.append((r["perception"], r["shield"], bars))
    legend = [(t, TIER_COLOURS[i % len(TIER_COLOURS)]) for i, t in enumerate(tiers)]
    return grouped_bars(groups, legend, "chair-leg contacts / 100 encounters by tier:", out)


def grouped_bars(groups, legend, title: str, out: str | Path, width: int = 960, height: int = 380) -> Path:
    """One group of bars (value, low, high, RGB colour) per (perception, shield), with a legend."""
    img = np.full((height, width, 3), 255, np.uint8)
    left, bottom, top = 50, height - 70, 40
    top_val = max([hi for _, _, bars in groups for _, _, hi, _ in bars] + [10.0])
    scale = (bottom - top) / top_val
    slot = (width - left - 10) / max(1, len(groups))
    n = max(len(bars) for _, _, bars in groups) if groups else 1
    font = cv2.FONT_HERSHEY_SIMPLEX
    for i, (perception, shield, bars) in enumerate(groups):
        x0 = int(left + i * slot + slot * 0.08)
        bw = max(2, int(slot * 0.84 / n))
        for j, (value, lo, hi, colour) in enumerate(bars):
            x = x0 + j * bw
            cv2.rectangle(img, (x, int(bottom - value * scale)), (x + bw - 2, bottom), colour, -1)
            xc = x + bw // 2
            cv2.line(img, (xc, int(bottom - lo * scale)), (xc, int(bottom - hi * scale)), (0, 0, 0), 1)
        cv2.putText(img, perception, (x0, bottom + 16), font, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, shield, (x0, bottom + 32), font, 0.38, (80, 80, 80), 1, cv2.LINE_AA)
    for v in np.linspace(0, top_val, 5):
        y = int(bottom - v * scale)
        cv2.line(img, (left - 4, y), (width - 10, y), (225, 225, 225), 1)
        cv2.putText(img, f"{v:.0f}", (4, y + 4), font, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (left, 18), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    x = left + 9 * len(title) + 10
    for label, colour in legend:
        cv2.rectangle(img, (x, 8), (x + 12, 20), colour, -1)
        cv2.putText(img, label, (x + 16, 19), font, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        x += 30 + 9 * len(label)
    img = img[..., ::-1].copy()  # colours above are RGB; OpenCV writes BGR
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), img)
    return Path(out)


def write_report(report: dict, out: str | Path) -> dict:
    """safety.md, safety.json (strict JSON: :func:`strict_json`) and safety.png in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "safety.md").write_text(markdown(report) + "\n")
    (out / "safety.json").write_text(strict_json(report) + "\n")
    bar_plot(report, out / "safety.png")
    paths = {"markdown": str(out / "safety.md"), "json": str(out / "safety.json"), "plot": str(out / "safety.png")}
    if all("safe_success" in r["summary"] for r in report["runs"]):
        paths["legs_plot"] = str(leg_plot(report, out / "safety_legs.png"))
        tiers = tier_plot(report, out / "safety_tiers.png")
        if tiers:
            paths["tiers_plot"] = str(tiers)
    return paths
