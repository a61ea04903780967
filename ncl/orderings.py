"""The paper's claims about its tables, checked on ``fss tables`` reports.

The paper's conclusions are orderings, not values: NCL > BAM > CWT > PANet on both fusion
backbones at 1- and 5-shot (Table II), the full two-stage depth module best among its
ablations (Table III), and the n2p branch lifting obstacle IoU more than freespace IoU
(Table IV). :func:`check_orderings` reads the JSON reports that ``ncl-nav fss tables``
writes and says, for every claim, whether it held in our measurement and how firmly.

"Held" means the mean mIoU over seeds is higher. Every method of a table sees the same
episodes in each seed, so the per-seed differences are paired: ``wins`` counts the seeds in
which the claim holds, and ``diff_std`` is the sample std of the per-seed difference. A
claim that holds on the mean but not in every seed is within the seed-to-seed noise.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from envs.config import ConfigError

#: Table II's chain, best first (base method names; the fusion suffix is added per backbone).
MAIN_CHAIN = ("ncl", "bam", "cwt", "panet")
LABELS = {"ncl": "NCL", "bam": "BAM", "cwt": "CWT", "panet": "PANet"}
#: Table III's rows in the paper's order of mIoU, worst first.
DEPTH_ORDER = ("ncl_-h-w", "ncl_-h+w", "ncl_+h-w", "ncl")


def load_reports(paths) -> dict[tuple[str, str], dict]:
    """``(table, fusion label) → report`` from ``fss tables`` JSON files or directories of them."""
    out: dict[tuple[str, str], dict] = {}
    for path in map(Path, paths):
        files = sorted(path.glob("*.json")) if path.is_dir() else [path]
        if not files:
            raise FileNotFoundError(f"no fss tables report (*.json) in {path}")
        for f in files:
            try:
                rep = json.loads(f.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise ConfigError(f"cannot read {f}: {exc}") from None
            if not isinstance(rep, dict) or "table" not in rep or "rows" not in rep:
                raise ConfigError(f"{f} is not an `ncl-nav fss tables` report (no table/rows)")
            for fusion in {_fusion(r) for r in rep["rows"]} - {"none (RGB only)"}:
                out[(rep["table"], fusion)] = rep
    return out


def _fusion(row: dict) -> str:
    first = next(iter(row["results"].values()))
    return next(iter(first.values()))["fusion"]


def _base(method: str) -> str:
    return method.split("@")[0]


def _cell(rep: dict, base: str, fusion: str, shot: int) -> dict | None:
    for r in rep["rows"]:
        if _base(r["method"]) == base and _fusion(r) == fusion:
            return r["results"]["same"].get(str(shot))
    return None


def compare(better: dict, worse: dict) -> dict:
    """Paired comparison of two result cells (same seeds, same episodes)."""
    a, b = better["per_seed_miou"], worse["per_seed_miou"]
    if len(a) != len(b):
        raise ValueError(f"cells have {len(a)} and {len(b)} seeds; they were not evaluated together")
    d = [x - y for x, y in zip(a, b)]
    return {
        "diff": better["miou"] - worse["miou"],
        "diff_std": statistics.stdev(d) if len(d) > 1 else 0.0,
        "wins": sum(x > 0 for x in d),
        "seeds": len(d),
        "held": better["miou"] > worse["miou"],
    }


def check_orderings(reports: dict[tuple[str, str], dict]) -> list[dict]:
    """One record per claim found in ``reports`` (claims whose table is missing are skipped)."""
    claims: list[dict] = []
    order = {"main": 0, "depth": 1, "contrastive": 2, "pooling": 3}
    for (table, fusion), rep in sorted(reports.items(), key=lambda kv: (order.get(kv[0][0], 9), kv[0][1])):
        shots = rep["spec"]["shots"]
        if table == "main":
            for k in shots:
                for hi, lo in zip(MAIN_CHAIN, MAIN_CHAIN[1:]):
                    a, b = _cell(rep, hi, fusion, k), _cell(rep, lo, fusion, k)
                    if a and b:
                        claims.append(
                            {
                                "table": table,
                                "fusion": fusion,
                                "shots": k,
                                "claim": f"{LABELS[hi]} > {LABELS[lo]}",
                                **compare(a, b),
                            }
                        )
        elif table == "depth":
            full = _cell(rep, "ncl", fusion, 1)
            for other in DEPTH_ORDER[:-1]:
                b = _cell(rep, other, fusion, 1)
                if full and b:
                    claims.append(
                        {
                            "table": table,
                            "fusion": fusion,
                            "shots": 1,
                            "claim": f"+H +W > {_label(other)}",
                            **compare(full, b),
                        }
                    )
            for lo, hi in zip(DEPTH_ORDER[:-2], DEPTH_ORDER[1:-1]):
                a, b = _cell(rep, hi, fusion, 1), _cell(rep, lo, fusion, 1)
                if a and b:
                    claims.append(
                        {
                            "table": table,
                            "fusion": fusion,
                            "shots": 1,
                            "claim": f"{_label(hi)} > {_label(lo)}",
                            **compare(a, b),
                        }
                    )
        elif table == "contrastive":
            full, p2p = _cell(rep, "ncl", fusion, 1), _cell(rep, "ncl_p2p", fusion, 1)
            if full and p2p:
                d_obst = full["obstacle_iou"] - p2p["obstacle_iou"]
                d_free = full["freespace_iou"] - p2p["freespace_iou"]
                claims.append(
                    {"table": table, "fusion": fusion, "shots": 1, "claim": "+n2p > p2p only", **compare(full, p2p)}
                )
                claims.append(
                    {
                        "table": table,
                        "fusion": fusion,
                        "shots": 1,
                        "claim": "n2p lifts obstacle IoU more than freespace IoU",
                        "diff": d_obst - d_free,
                        "obstacle_gain": d_obst,
                        "freespace_gain": d_free,
                        "held": d_obst > d_free,
                    }
                )
        elif table == "pooling":
            full, gap = _cell(rep, "ncl", fusion, 1), _cell(rep, "ncl_gap", fusion, 1)
            if full and gap:
                claims.append(
                    {
                        "table": table,
                        "fusion": fusion,
                        "shots": 1,
                        "claim": "local prototypes > GAP",
                        **compare(full, gap),
                    }
                )
    return claims


def _label(base: str) -> str:
    """A depth ablation's row label, as ``ncl.tables.TABLES`` gives it ("-H +W", ...)."""
    from ncl.tables import TABLES

    return dict(TABLES["depth"].rows)[base]


def orderings_markdown(claims: list[dict]) -> str:
    """A Markdown table of :func:`check_orderings`' claims."""
    lines = [
        "| Table | Fusion | Shots | Paper's claim | Held? | Δ mIoU (ours) | seeds where it holds | "
        "std of the per-seed Δ |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in claims:
        if "wins" in c:
            extra = f"{c['diff']:+.2f} | {c['wins']}/{c['seeds']} | {c['diff_std']:.2f}"
        else:
            extra = f"obstacle {c['obstacle_gain']:+.2f} vs freespace {c['freespace_gain']:+.2f} | – | –"
        verdict = ("yes" if c.get("wins") == c.get("seeds") else "on the mean only") if c["held"] else "**no**"
        lines.append(f"| {c['table']} | {c['fusion']} | {c['shots']} | {c['claim']} | {verdict} | {extra} |")
    return "\n".join(lines)
