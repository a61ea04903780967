"""Reports of the safety benchmark: the Markdown table, the bar plot of collision rates by
class, and the files ``ncl-nav benchmark safety`` writes."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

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


def _cell(m: dict, pct: bool = True) -> str:
    return (
        f"{m['value']:.1f} [{m['low']:.1f}, {m['high']:.1f}]"
        if pct
        else f"{m['value']:.2f} [{m['low']:.2f}, {m['high']:.2f}]"
    )


def markdown(report: dict) -> str:
    """The safety table: one row per perception × shield, 95 % intervals in brackets."""
    lines = [
        "| perception | shield | success % | SPL | collision % | chair-leg collision % | collisions / 100 m | "
        "shield interventions / episode |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in report["runs"]:
        s = r["summary"]
        lines.append(
            f"| {r['perception']} | {r['shield']} | {_cell(s['success'])} | {_cell(s['spl'], False)} | "
            f"{_cell(s['collision'])} | {_cell(s['chair_leg_collision'])} | "
            f"{_cell(s['collisions_per_100m'], False)} | {_cell(s['interventions_per_episode'], False)} |"
        )
    return "\n".join(lines)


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
    runs = report["runs"]
    rates = [class_rates(r) for r in runs]
    img = np.full((height, width, 3), 255, np.uint8)
    left, bottom, top = 50, height - 70, 40
    top_val = max([hi for rs in rates for _, _, _, hi in rs] + [10.0])
    scale = (bottom - top) / top_val
    slot = (width - left - 10) / max(1, len(runs))
    n = len(PLOT_CLASSES)
    for i, (r, rs) in enumerate(zip(runs, rates)):
        x0 = int(left + i * slot + slot * 0.08)
        bw = max(2, int(slot * 0.84 / n))
        for j, ((_, value, lo, hi), (_, _, colour)) in enumerate(zip(rs, PLOT_CLASSES)):
            x = x0 + j * bw
            cv2.rectangle(img, (x, int(bottom - value * scale)), (x + bw - 2, bottom), colour, -1)
            xc = x + bw // 2
            cv2.line(img, (xc, int(bottom - lo * scale)), (xc, int(bottom - hi * scale)), (0, 0, 0), 1)
        cv2.putText(img, r["perception"], (x0, bottom + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, r["shield"], (x0, bottom + 32), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (80, 80, 80), 1, cv2.LINE_AA)
    for v in np.linspace(0, top_val, 5):
        y = int(bottom - v * scale)
        cv2.line(img, (left - 4, y), (width - 10, y), (225, 225, 225), 1)
        cv2.putText(img, f"{v:.0f}%", (4, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(
        img,
        "episodes with a collision, by class (95% Wilson):",
        (left, 18),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    x = left + 390
    for label, _, colour in PLOT_CLASSES:
        cv2.rectangle(img, (x, 8), (x + 12, 20), colour, -1)
        cv2.putText(img, label, (x + 16, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        x += 30 + 9 * len(label)
    img = img[..., ::-1].copy()  # colours above are RGB; OpenCV writes BGR
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), img)
    return Path(out)


def write_report(report: dict, out: str | Path) -> dict:
    """safety.md, safety.json and safety.png in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "safety.md").write_text(markdown(report) + "\n")
    (out / "safety.json").write_text(json.dumps(report, indent=2) + "\n")
    bar_plot(report, out / "safety.png")
    return {"markdown": str(out / "safety.md"), "json": str(out / "safety.json"), "plot": str(out / "safety.png")}
