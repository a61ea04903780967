"""The few-shot evaluation protocol on novel buildings, and its paper-layout table.

An *episode* is one building of a novel domain: K support frames (K = 1 or 5; the 1-shot
support is the first frame of the 5-shot one) and ``queries`` other frames of the same
building. Each method is adapted once per episode (:func:`ncl.adapt.adapt`, the paper's
120 epochs) and then predicts all the episode's queries, so adaptation cost is amortised as
on a robot. Every method sees the same episodes. IoU comes from one confusion matrix per
seed over all queries; the table reports the mean and standard deviation over ``seeds``
independent episode samplings.

Two settings beyond the paper's protocol (both off by default):

* ``support`` — where the support frames come from. ``"same"`` (the paper): the query's own
  building. ``"cross"``: another building of the same domain (a new instance of a familiar
  kind of place). ``"cross-domain"``: a building of another domain. The query buildings and
  query frames are the same in all three settings (the support is drawn from its own random
  stream), so the settings differ only in the support.
* ``yaw_offset_deg`` — a lidar mount turned by this many degrees (counter-clockwise, as
  ``envs.sensors.Lidar``'s yaw offset) on top of whatever the data holds: every scan is
  rotated by the offset in beams (:func:`rotate_scan`), which is what a misregistered mount
  records, so no model change is needed. ``yaw_frames="all"`` turns the support scans too (the
  robot arrived with the mount turned); ``"query"`` only the queries (knocked after adaptation).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from envs.config import ConfigError, check_bounds
from ncl.adapt import AdaptConfig, adapt
from ncl.data import FrameArrays
from ncl.metrics import SegMetrics
from ncl.models import FewShotSegmenter, canonical_name, get_method, variant_name

METRICS = ("freespace_iou", "obstacle_iou", "miou", "chair_leg_recall", "small_component_recall", "boundary_iou")
SUPPORTS = ("same", "cross", "cross-domain")
FUSION_LABELS = {"cmx": "CMX", "dformer": "DFormer"}
YAW_FRAMES = ("all", "query")


@dataclass(frozen=True)
class EvalConfig:
    """Episode sampling and metric settings."""

    shots: tuple[int, ...] = (1, 5)
    seeds: int = field(default=5, metadata={"min": 1})
    episodes_per_domain: int = field(default=2, metadata={"min": 1})
    queries: int = field(default=40, metadata={"min": 1})
    seed: int = 0
    batch: int = field(default=64, metadata={"min": 1})
    small_area: int = field(default=60, metadata={"min": 1})
    band: int = field(default=2, metadata={"min": 1})
    min_gap: int = field(default=10, metadata={"min": 0})  # frames (1 s) between any support frame and a query
    adapt: AdaptConfig = AdaptConfig()
    support: str = field(default="same", metadata={"choices": SUPPORTS})  # module docstring
    yaw_offset_deg: float = field(default=0.0, metadata={"min": -180.0, "max": 180.0})  # test-time lidar yaw error
    yaw_frames: str = field(default="all", metadata={"choices": YAW_FRAMES})  # which scans the yaw error turns
    # Support frames drawn per episode (0: max(shots)). The k-shot support is the first k of them
    # and queries keep min_gap from all of them, so evaluations with the same support_draw see
    # the same episodes whatever their shots (``fss tables`` shares rows between tables so).
    support_draw: int = field(default=0, metadata={"min": 0})

    def __post_init__(self):
        check_bounds(self)
        if not self.shots or min(self.shots) < 1:
            raise ConfigError(f"shots {self.shots} must be positive integers, e.g. (1, 5)")
        if self.support not in SUPPORTS:
            raise ConfigError(f"support = {self.support!r}; valid: {', '.join(SUPPORTS)}")
        if self.yaw_frames not in YAW_FRAMES:
            raise ConfigError(f"yaw_frames = {self.yaw_frames!r}; valid: {', '.join(YAW_FRAMES)}")
        if self.support_draw and self.support_draw < max(self.shots):
            raise ConfigError(f"support_draw = {self.support_draw} is below the largest shot count {max(self.shots)}")

    @property
    def draw(self) -> int:
        """Support frames drawn per episode."""
        return max(self.support_draw, max(self.shots))


def yaw_shift(num_beams: int, yaw_offset_deg: float) -> int:
    """Beams a ``yaw_offset_deg`` mount rotation moves the scan by (nearest beam)."""
    return int(round(yaw_offset_deg * num_beams / 360.0))


def rotate_scan(scan: np.ndarray, yaw_offset_deg: float) -> np.ndarray:
    """The scans ``[..., beams]`` a lidar turned ``yaw_offset_deg`` counter-clockwise would record.

    Beam ``i`` of the turned lidar points where beam ``i + n`` of the true mount pointed
    (``n`` = the offset in beams, rounded to the nearest beam), so it reads that beam's range:
    ``out[..., i] = scan[..., (i + n) mod beams]``. This is the convention of
    ``envs.sensors.Lidar`` (a mount turned 10° left sees an obstacle straight ahead at beam
    −10) and of :func:`ncl.encoders.column_weights`' ``yaw_offset_deg``.
    """
    n = yaw_shift(scan.shape[-1], yaw_offset_deg)
    return np.roll(scan, -n, axis=-1) if n else scan


@dataclass(frozen=True)
class Episode:
    """One building's support frames (K_max of them) and query frames (dataset indices)."""

    domain: str
    building: int
    support: np.ndarray
    queries: np.ndarray
    support_building: int | None = None  # where the support frames come from (``building`` for "same")
    support_domain: str | None = None


def _cross_support(
    data: FrameArrays, config: EvalConfig, rng: np.random.Generator, domain: str, building: int, k: int
) -> tuple[int, str, np.ndarray]:
    """(building, domain, frames) of a ``cross``/``cross-domain`` support for a query building."""
    same_domain = config.support == "cross"
    pool = sorted(
        int(b)
        for b in data.buildings
        if int(b) != building
        and len(data.buildings[int(b)]) >= k
        and (data.domain[data.buildings[int(b)][0]] == domain) == same_domain
    )
    if not pool:
        where = f"another {domain} building" if same_domain else f"a building outside {domain}"
        raise ConfigError(
            f"support={config.support!r} needs {where} with at least {k} frames; the data has none"
            + (" (use more buildings per domain)" if same_domain else " (evaluate on several domains)")
        )
    b = int(rng.choice(pool))
    drive = data.buildings[b]
    return b, str(data.domain[drive[0]]), drive[rng.permutation(len(drive))[:k]]


def sample_episodes(data: FrameArrays, config: EvalConfig, seed: int) -> list[Episode]:
    """The episodes of one seed: ``episodes_per_domain`` buildings per domain.

    Query buildings and query frames do not depend on ``config.support``; a cross support
    comes from a second random stream (``[config.seed, seed, 1]``)."""
    rng = np.random.default_rng([config.seed, seed])
    support_rng = np.random.default_rng([config.seed, seed, 1])
    k = config.draw
    episodes = []
    for domain in sorted(set(data.domain.tolist())):
        buildings = sorted({int(b) for b in data.building[data.domain == domain] if len(data.buildings[int(b)]) > k})
        if not buildings:
            raise ConfigError(f"no {domain} building has more than {k} frames; cannot form a {k}-shot episode")
        chosen = rng.choice(buildings, size=min(config.episodes_per_domain, len(buildings)), replace=False)
        for b in chosen:
            drive = data.buildings[int(b)]  # one continuous 10 Hz drive, in order
            pos = rng.permutation(len(drive))
            support = pos[:k]
            # Frames a fraction of a second from a support frame are near-copies of it; the
            # paper's queries come from a separate pool, so keep them ``min_gap`` frames away.
            far = np.abs(np.arange(len(drive))[:, None] - support[None, :]).min(1) > config.min_gap
            rest = [p for p in pos[k:] if far[p]]
            if not rest:
                raise ConfigError(
                    f"{domain} building {b} has no frame more than {config.min_gap} frames from its "
                    f"support; lower min_gap or use longer drives"
                )
            queries = drive[np.asarray(rest[: config.queries])]
            if config.support == "same":
                episodes.append(Episode(domain, int(b), drive[support], queries, int(b), domain))
            else:
                sb, sd, frames = _cross_support(data, config, support_rng, domain, int(b), k)
                episodes.append(Episode(domain, int(b), frames, queries, sb, sd))
    return episodes


def evaluate(
    models: Mapping[str, FewShotSegmenter],
    data: FrameArrays,
    config: EvalConfig = EvalConfig(),
    log: Callable[[str], None] = lambda s: None,
) -> dict:
    """Run the protocol for every model and shot count. Returns ``{"results": {method: {shot: row}}, ...}``
    where a row has mean/std of every metric over seeds, adaptation seconds and inference ms."""
    for name, m in models.items():
        try:
            expected = canonical_name(name)  # "ncl", "ncl@dformer", ...: method and fusion must match
        except KeyError:  # a free-form label "<method>@<tag>": only the method part is checked
            expected = variant_name(m.config) if name.split("@")[0] == m.config.method else name
        if variant_name(m.config) != expected:
            raise ConfigError(f"the weights given for {name!r} hold a {variant_name(m.config)!r} model")
        if (m.config.width, m.config.height) != data.resolution:
            raise ConfigError(
                f"model {name} expects {m.config.width}x{m.config.height} images, the data has "
                f"{data.resolution[0]}x{data.resolution[1]}; generate data at the model's resolution"
            )
    if data.labels is None:
        raise ValueError("evaluation needs labels (FrameArrays(..., labels=True))")
    yaw = config.yaw_offset_deg
    per_seed = {name: {k: [] for k in config.shots} for name in models}
    timing = {name: {k: {"adapt": [], "infer": []} for k in config.shots} for name in models}
    for seed in range(config.seeds):
        episodes = sample_episodes(data, config, seed)
        for name, model in models.items():
            for k in config.shots:
                acc = SegMetrics(config.small_area, config.band)
                for ep in episodes:
                    s = ep.support[:k]
                    s_scan = data.scan[s] if config.yaw_frames == "query" else rotate_scan(data.scan[s], yaw)
                    adapted = adapt(model, data.rgb[s], s_scan, data.mask[s], config.adapt)
                    t0 = time.perf_counter()
                    pred = adapted.predict(data.rgb[ep.queries], rotate_scan(data.scan[ep.queries], yaw), config.batch)
                    timing[name][k]["infer"].append((time.perf_counter() - t0) * 1000 / len(ep.queries))
                    timing[name][k]["adapt"].append(adapted.seconds)
                    acc.update(pred, data.mask[ep.queries], data.labels[ep.queries])
                res = acc.result()
                per_seed[name][k].append(res)
                log(
                    f"seed {seed} {name} {k}-shot: mIoU {res['miou']:.2f} free {res['freespace_iou']:.2f} "
                    f"obst {res['obstacle_iou']:.2f} chair-leg recall {res['chair_leg_recall']:.1f}"
                )
    results: dict = {}
    for name, model in models.items():
        trainable, total = model.parameter_counts()
        results[name] = {}
        for k in config.shots:
            rows = per_seed[name][k]
            row = {}
            for metric in METRICS:
                vals = np.array([r[metric] for r in rows], float)
                row[metric] = float(np.nanmean(vals)) if not np.all(np.isnan(vals)) else None
                ok = vals[~np.isnan(vals)]
                row[metric + "_std"] = float(ok.std(ddof=1)) if len(ok) > 1 else None  # sample std over seeds
            row["adapt_seconds"] = float(np.mean(timing[name][k]["adapt"]))
            row["infer_ms"] = float(np.median(timing[name][k]["infer"]))
            row["trainable_params"], row["total_params"] = trainable, total
            row["fusion"] = _fusion_text(model.config)
            row["queries"] = int(sum(r["frames"] for r in rows))
            row["per_seed_miou"] = [r["miou"] for r in rows]
            results[name][k] = row
    first = sample_episodes(data, config, 0)
    return {
        "results": results,
        "episodes_per_seed": len(first),
        "queries_per_episode": config.queries,
        "seeds": config.seeds,
        "shots": list(config.shots),
        "support": config.support,
        "yaw_offset_deg": yaw,
        "yaw_shift_beams": yaw_shift(data.scan.shape[1], yaw),
        "yaw_frames": config.yaw_frames,
        "episodes_seed0": [
            {
                "domain": e.domain,
                "building": e.building,
                "support_domain": e.support_domain,
                "support_building": e.support_building,
            }
            for e in first
        ],
    }


def _fusion_text(cfg) -> str:
    return FUSION_LABELS.get(cfg.fusion, cfg.fusion.upper()) if cfg.lidar else "none (RGB only)"


def _fusion_label(method: str) -> str:
    try:
        return _fusion_text(get_method(method).config())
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
    if setting:
        lines += ["", "Setting: " + "; ".join(setting) + "."]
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
    return "\n".join(lines)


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
            f"Evaluation wall time {p['eval_seconds']:.0f} s on {p.get('threads', '?')} torch thread(s) "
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
