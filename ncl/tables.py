"""The few-shot reports as Markdown, and the paper's tables with its numbers beside ours.

:func:`markdown` prints an ``fss eval`` report in the layout of the paper's Table I;
:data:`TABLES` specifies the paper's Tables II–IV (and two of ours), :data:`PAPER` holds the
paper's numbers, and :func:`table_markdown` prints an ``fss tables`` report with them.
"""

from __future__ import annotations

from dataclasses import dataclass

from ncl.evaluate import fusion_text
from ncl.models import get_method


def _fusion_label(method: str) -> str:
    try:
        return fusion_text(get_method(method).config())
    except KeyError:
        return "?"


def _pm(row: dict, key: str) -> str:
    v, s = row.get(key), row.get(key + "_std")
    if v is None:
        return "–"
    return f"{v:.2f}" if s is None or len(row.get("per_seed_miou", [])) < 2 else f"{v:.2f} ± {s:.2f}"


def _params(n: int) -> str:
    return f"{n / 1e6:.2f}M" if n >= 1e5 else f"{n / 1e3:.1f}K"


def markdown(report: dict) -> str:
    """The paper's Table I layout (freespace / obstacle / mIoU per shot, params), then the
    thin-obstacle metrics and timings. Accepts a report read back from its JSON too."""
    shots = report["shots"]
    res = {name: {k: per[k] if k in per else per[str(k)] for k in shots} for name, per in report["results"].items()}
    head = (
        "| Fusion | Method | "
        + " | ".join(f"{k}-shot Freespace | {k}-shot Obstacles | {k}-shot mIoU" for k in shots)
        + " | Trainable / Total Params |"
    )
    lines = [head, "|" + "---|" * (3 + 3 * len(shots))]
    for name, per in res.items():
        any_row = per[shots[0]]
        cells = [
            f"{_pm(per[k], 'freespace_iou')} | {_pm(per[k], 'obstacle_iou')} | **{_pm(per[k], 'miou')}**" for k in shots
        ]
        fus = any_row.get("fusion") or _fusion_label(name)
        lines.append(
            f"| {fus} | {name} | "
            + " | ".join(cells)
            + f" | {_params(any_row['trainable_params'])} / {_params(any_row['total_params'])} |"
        )
    setting = []
    if report.get("support", "same") != "same":
        setting.append(f"support: {SUPPORT_LABELS[report['support']]}")
    if report.get("yaw_offset_deg"):
        setting.append(
            f"lidar yaw offset {report['yaw_offset_deg']:g}° on "
            f"{'support and query' if report.get('yaw_frames', 'all') == 'all' else 'query'} scans"
        )
    labels = report.get("support_labels") or {}
    if labels.get("kind", "exact") != "exact":  # reports of exact labels (and older ones) read as before
        setting.append(f"support labels: {label_model_text(labels)}")
    if setting:
        lines += ["", "Setting: " + "; ".join(setting) + "."]
    if labels.get("kind", "exact") != "exact" and labels.get("stats"):
        lines += ["", support_label_text(labels, shots)]
    lines += [
        "",
        "| Method | Shots | Chair-leg recall | Small-component recall | Boundary IoU | "
        "Adaptation (s) | Inference (ms/frame) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, per in res.items():
        for k in shots:
            r = per[k]
            lines.append(
                f"| {name} | {k} | {_pm(r, 'chair_leg_recall')} | {_pm(r, 'small_component_recall')} | "
                f"{_pm(r, 'boundary_iou')} | {r['adapt_seconds']:.2f} | {r['infer_ms']:.2f} |"
            )
    lines += per_domain_lines(res, shots)
    return "\n".join(lines)


def per_domain_lines(res: dict, shots) -> list[str]:
    """Each query domain's own rows (mIoU, obstacle IoU, chair-leg recall), when the report has them."""
    domains = sorted({d for per in res.values() for k in shots for d in (per[k].get("per_domain") or {})})
    if not domains:
        return []
    lines = [
        "",
        "Per query domain (mean ± std over seeds):",
        "",
        "| Method | Shots | Domain | mIoU | Obstacle IoU | Chair-leg recall | Queries |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, per in res.items():
        for k in shots:
            for d in domains:
                r = (per[k].get("per_domain") or {}).get(d)
                if r:
                    r = {**r, "per_seed_miou": per[k].get("per_seed_miou", [])}  # the std is over these seeds
                    lines.append(
                        f"| {name} | {k} | {d} | {_pm(r, 'miou')} | {_pm(r, 'obstacle_iou')} | "
                        f"{_pm(r, 'chair_leg_recall')} | {r['queries']} |"
                    )
    return lines


def label_model_text(labels: dict) -> str:
    """A report's support label model (``support_labels``) in words."""
    if labels["kind"] == "polygon":
        return (
            f"polygons at {labels['scale']:g}× resolution (ε {labels['epsilon_px']:g} px), "
            f"{labels['ignore_px']}-px ignore band, parts thinner than {labels['brush_px']:g} px brushed "
            f"or missed (p = {labels['miss_prob']:g})"
        )
    if labels["kind"] == "pseudo":
        return (
            f"pseudo labels of {labels['teacher']} adapted on one exactly labelled frame, "
            f"pixels below {labels['confidence']:g} confidence ignored"
        )
    return str(labels["kind"])


def support_label_text(labels: dict, shots: list) -> str:
    """The support masks against the exact labels, per shot count, the ignored share apart."""

    def pct(v) -> str:
        return "–" if v is None else f"{100 * v:.1f}%"

    stats = labels["stats"]
    parts = []
    for k in shots:
        st = stats.get(k) or stats.get(str(k))
        if st:
            parts.append(
                f"{k}-shot: {pct(st['ignore_fraction'])} of pixels ignored, {pct(st['error_fraction'])} of the "
                f"rest wrong, {pct(st['thin_missed_fraction'])} of thin-part pixels drawn as floor"
            )
    return "Support labels against the exact ones: " + "; ".join(parts) + "."


# -- the paper's tables ------------------------------------------------------------------------

#: The paper's numbers, from its LaTeX source (shared/paper/ncl-paper.tex): ``tab:mm_quan`` (Table II, the main
#: comparison on CMX and DFormer backbones, 1- and 5-shot), ``tab:ablation_depth`` (Table III, depth
#: module, DFormer, 1-shot; its +H +W row is NCL of Table II) and ``tab:ablation_n2p`` (Table IV,
#: negative branch, DFormer, 1-shot; its +p2p +n2p row is NCL of Table II). Keys are our method names
#: with the paper's backbone as the fusion suffix; per shot: [freespace IoU, obstacle IoU, mIoU].
#: Real buildings and ImageNet/NYUDepthv2-pretrained backbones: compare orderings and gaps, not values.
#: Copied as printed: BAM on CMX, 1-shot, has mIoU 78.91 although (86.03 + 73.39) / 2 = 79.71.
PAPER: dict[str, dict] = {
    "panet@cmx": {"table": "II", "1": [74.8, 52.01, 63.4], "5": [76.24, 54.81, 65.52], "params": "2.5M / 65.7M"},
    "cwt@cmx": {"table": "II", "1": [83.51, 64.82, 74.16], "5": [84.87, 64.38, 74.68], "params": "1.2M / 98M"},
    "bam@cmx": {"table": "II", "1": [86.03, 73.39, 78.91], "5": [85.67, 74.69, 80.19], "params": "2.8M / 102M"},
    "ncl@cmx": {"table": "II", "1": [91.5, 82.55, 87.03], "5": [91.84, 83.94, 87.91], "params": "4.6M / 59.7M"},
    "panet@dformer": {"table": "II", "1": [76.45, 53.16, 64.8], "5": [78.54, 56.46, 67.5], "params": "4.3M / 14.7M"},
    "cwt@dformer": {"table": "II", "1": [85.35, 66.25, 75.8], "5": [87.43, 66.8, 77.11], "params": "1.2M / 46.7M"},
    "bam@dformer": {"table": "II", "1": [87.93, 75.01, 81.47], "5": [88.26, 76.94, 82.61], "params": "4.9M / 51.6M"},
    "ncl@dformer": {"table": "II", "1": [93.52, 84.37, 88.95], "5": [94.61, 86.5, 90.56], "params": "4.4M / 29.6M"},
    "ncl_-h-w@dformer": {"table": "III", "1": [85.84, 69.1, 77.47]},
    "ncl_-h+w@dformer": {"table": "III", "1": [88.63, 71.44, 80.03]},
    "ncl_+h-w@dformer": {"table": "III", "1": [90.32, 76.74, 83.53]},
    "ncl_p2p@dformer": {"table": "IV", "1": [88.36, 72.96, 80.66]},
}


@dataclass(frozen=True)
class TableSpec:
    """One table of the paper (or of ours): its rows (method, label) and how they are evaluated.

    ``kind``: ``"plain"`` — one evaluation per row, Freespace / Obstacles / mIoU per shot;
    ``"yaw"`` — one 1-shot evaluation per lidar yaw offset (columns); ``"support"`` — one per
    support setting (columns)."""

    name: str
    title: str
    paper: str  # where it is in the paper ("" if it is ours)
    rows: tuple[tuple[str, str], ...]  # (base method, row label)
    shots: tuple[int, ...] = (1,)
    kind: str = "plain"
    note: str = ""


TABLES: dict[str, TableSpec] = {
    t.name: t
    for t in (
        TableSpec(
            "main",
            "Few-shot methods on two fusion backbones",
            "Table II, tab:mm_quan",
            (("panet", "PANet"), ("cwt", "CWT"), ("bam", "BAM"), ("ncl", "NCL (ours)")),
            (1, 5),
        ),
        TableSpec(
            "depth",
            "Two-stage attention depth module",
            "Table III, tab:ablation_depth",
            (("ncl_-h-w", "-H -W"), ("ncl_-h+w", "-H +W"), ("ncl_+h-w", "+H -W"), ("ncl", "+H +W")),
            note="H = horizontal (beams → image columns) and W = vertical (down each column) attention, as the "
            "paper's caption defines them; -H -W warps the scan to the columns by the camera FOV.",
        ),
        TableSpec(
            "contrastive",
            "Negative contrastive branch",
            "Table IV, tab:ablation_n2p",
            (("ncl_p2p", "+p2p -n2p"), ("ncl", "+p2p +n2p")),
        ),
        TableSpec(
            "pooling",
            "Prototype pooling",
            "",
            (("ncl_gap", "GAP (1 prototype per polarity)"), ("ncl", "local 3x3 grid + GAP")),
            note="The paper credits part of PANet's deficit to global average pooling (Sec. IV, Quantitative "
            "Results) but has no table on it; the paper numbers beside the NCL row are Table II's.",
        ),
        TableSpec(
            "misregistration",
            "Lidar yaw misregistration at test time",
            "",
            (
                ("ncl", "+H +W: NCL (learned registration)"),
                ("ncl_+h-w", "+H -W (learned registration)"),
                ("ncl_-h+w", "-H +W (calibrated FOV warp)"),
                ("ncl_-h-w", "-H -W (calibrated FOV warp)"),
                ("vision", "vision only (no lidar)"),
            ),
            kind="yaw",
            note="+H variants learn the beam → column registration; -H variants warp the scan by the calibrated "
            "mount (FOV, zero yaw); vision ignores the scan (a reference line).",
        ),
        TableSpec(
            "cross",
            "Support from another building",
            "",
            (("panet", "PANet"), ("cwt", "CWT"), ("bam", "BAM"), ("ncl", "NCL (ours)"), ("vision", "vision only")),
            kind="support",
            note="Query buildings and query frames are the same in every column; only the support differs.",
        ),
    )
}

SUPPORT_LABELS = {
    "same": "same building (paper)",
    "cross": "other building, same domain",
    "cross-domain": "other domain",
}


def paper_row(name: str, table: str) -> dict | None:
    """The paper's numbers to print beside our row ``name`` (canonical, e.g. ``ncl_p2p@dformer``): the
    same method on the same backbone; for the ablation tables, whose paper rows are all DFormer,
    the DFormer row whatever fusion ours used. ``{"key", "numbers", "backbone", "same_backbone"}``."""
    from ncl.models import get_method

    cfg = get_method(name).config()
    own = f"{cfg.method}@{cfg.fusion}"
    for key in [own] + ([f"{cfg.method}@dformer"] if table != "main" else []):
        if key in PAPER:
            backbone = {"cmx": "CMX", "dformer": "DFormer"}[key.split("@")[1]]
            return {"key": key, "numbers": PAPER[key], "backbone": backbone, "same_backbone": key == own}
    return None


def _paper_cell(paper: dict | None, k: int) -> str:
    if paper is None or str(k) not in paper["numbers"]:
        return "–"
    f, o, m = paper["numbers"][str(k)]
    return f"{f:g} / {o:g} / **{m:g}**" + ("" if paper["same_backbone"] else f" ({paper['backbone']})")


def table_markdown(report: dict) -> str:
    """Markdown of one ``fss tables`` report (also read back from its JSON): our numbers, then the
    paper's beside them in columns headed "paper"."""
    spec = report["spec"]
    shots = spec["shots"]
    ref = f"paper {spec['paper']}" if spec["paper"] else "ours, not in the paper"
    lines = [f"### {spec['title']} ({ref})", ""] + ([spec["note"], ""] if spec.get("note") else [])
    rows = report["rows"]
    if spec["kind"] == "plain":
        head = (
            "| Fusion | Method | Setting | "
            + " | ".join(f"ours {k}-shot Freespace | ours {k}-shot Obstacles | ours {k}-shot mIoU" for k in shots)
            + " | ours Trainable / Total | "
            + " | ".join(f"paper {k}-shot F / O / mIoU" for k in shots)
            + " | paper Trainable / Total |"
        )
        lines += [head, "|" + "---|" * (4 + 4 * len(shots) + 1)]
        for r in rows:
            res = r["results"]["same"]
            first = res[str(shots[0])]
            cells = [
                f"{_pm(res[str(k)], 'freespace_iou')} | {_pm(res[str(k)], 'obstacle_iou')} | "
                f"**{_pm(res[str(k)], 'miou')}**"
                for k in shots
            ]
            paper = r["paper"]
            pcells = [_paper_cell(paper, k) for k in shots]
            pparams = (paper["numbers"].get("params") if paper and paper["same_backbone"] else None) or "–"
            lines.append(
                f"| {first['fusion']} | {r['method']} | {r['label']} | "
                + " | ".join(cells)
                + f" | {_params(first['trainable_params'])} / {_params(first['total_params'])} | "
                + " | ".join(pcells)
                + f" | {pparams} |"
            )
    else:
        cols = list(report["settings"])
        label = (lambda c: f"{c:g}°") if spec["kind"] == "yaw" else (lambda c: SUPPORT_LABELS[c])
        lines += [
            "| Fusion | Method | Setting | "
            + " | ".join(f"ours 1-shot mIoU, {label(c)}" for c in cols)
            + " | ours Trainable / Total |",
            "|" + "---|" * (4 + len(cols)),
        ]
        for r in rows:
            first = r["results"][str(cols[0])]["1"]
            cells = [f"**{_pm(r['results'][str(c)]['1'], 'miou')}**" for c in cols]
            lines.append(
                f"| {first['fusion']} | {r['method']} | {r['label']} | "
                + " | ".join(cells)
                + f" | {_params(first['trainable_params'])} / {_params(first['total_params'])} |"
            )
    p = report["protocol"]
    lines += [
        "",
        f"Ours: {p['data']}; seeds {p['seeds']} × episodes {p['episodes_per_seed']} × queries "
        f"{p['queries_per_episode']}, adaptation {p['epochs']} epochs; pretraining "
        f"{p['pretrain_steps']} steps × {p['pretrain_batch']} episodes. ± is the sample std over seeds.",
    ]
    if p.get("eval_seconds") is not None:  # reports written before timings were recorded lack it
        lines.append(
            f"Evaluation wall time {p['eval_seconds']:.0f} s: the run's whole evaluation sweep (every "
            f"table's missing rows together), cells of one torch thread on {p['workers']} "
            f"(backend, workers) ({p.get('machine', 'machine not recorded')})."
            if p.get("workers")
            else f"Evaluation wall time {p['eval_seconds']:.0f} s on {p.get('threads', '?')} torch thread(s) "
            f"({p.get('machine', 'machine not recorded')}); rows shared with an earlier table reuse its "
            "results and cost nothing here."
        )
    if spec["kind"] == "yaw":
        lines.append(
            f"A yaw offset turns the {'support and query' if p['yaw_frames'] == 'all' else 'query'} scans "
            "(rotated by the offset in beams, as a misregistered mount records them)."
        )
    if spec["paper"]:
        lines.append(
            "Paper: real buildings, ImageNet/NYUDepthv2-pretrained backbones of millions of parameters; "
            "ours: simulated buildings, tiny CPU models. Compare orderings and gaps, not values."
        )
    return "\n".join(lines)
