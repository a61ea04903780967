"""Re-tabulation: a stored safety report rebuilt from its own episodes with today's statistics.

Its own module because it needs both the benchmark (:func:`~ncl_nav.experiments.safety.add_breakdowns`)
and the report writer (:mod:`ncl_nav.experiments.reports`), which the benchmark itself imports.
"""

from __future__ import annotations

import json
from pathlib import Path

from ncl_nav.experiments.jsonfiles import strict_json
from ncl_nav.experiments.provenance import run_record
from ncl_nav.experiments.reports import write_report
from ncl_nav.experiments.safety import add_breakdowns
from ncl_nav.experiments.stats import summarise


def retabulate_safety(path: str | Path) -> dict:
    """Rebuild the safety report at ``path`` from the episodes it stores, with the current
    statistics: every run's summary, its per-domain and per-tier figures, the paired tests and the
    goal checks; nothing runs. ``path`` is a ``safety.json`` (its tables and plots are written
    again beside it) or a copy of one under another name (only that file is rewritten). The
    provenance becomes this re-tabulation's (``retabulated``), with the run that made the
    episodes kept as ``episodes_from`` and its results version kept."""
    path = Path(path)
    report = json.loads(path.read_text())
    if not isinstance(report, dict) or not isinstance(report.get("runs"), list):
        raise ValueError(f"{path} is not a safety report (no 'runs' list)")
    for r in report["runs"]:
        if not r.get("episodes"):
            raise ValueError(f"{path}: run {r.get('perception')} + {r.get('shield')} stores no episodes")
        r["summary"] = summarise(r["episodes"])
    add_breakdowns(report)
    old = report.get("provenance") if isinstance(report.get("provenance"), dict) else {}
    source = old.get("episodes_from") or ({**old, "seconds": report.get("seconds")} if old else None)
    record = run_record()
    report["provenance"] = {
        **record,
        "command": record["command"] or f"python: retabulate_safety({str(path)!r})",
        "results_version": old.get("results_version"),
        "retabulated": True,
        "configurations_run": 0,
        "configurations_reused": len(report["runs"]),
        "episodes_from": source,
    }
    report["seconds"] = 0.0
    if path.name == "safety.json":
        report["paths"] = write_report({k: v for k, v in report.items() if k != "paths"}, path.parent)
    else:
        path.write_text(strict_json({k: v for k, v in report.items() if k != "paths"}) + "\n")
    return report
