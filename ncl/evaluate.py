"""The few-shot evaluation protocol on novel buildings, and its paper-layout table.

An *episode* is one building of a novel domain: K support frames (K = 1 or 5; the 1-shot
support is the first frame of the 5-shot one) and ``queries`` other frames of the same
building. Each method is adapted once per episode (:func:`ncl.adapt.adapt`, the paper's
120 epochs) and then predicts all the episode's queries, so adaptation cost is amortised as
on a robot. Every method sees the same episodes. IoU comes from one confusion matrix per
seed over all queries; the table reports the mean and standard deviation over ``seeds``
independent episode samplings.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from envs.config import check_bounds
from ncl.adapt import AdaptConfig, adapt
from ncl.data import FrameArrays
from ncl.metrics import SegMetrics
from ncl.models import FewShotSegmenter, get_method

METRICS = ("freespace_iou", "obstacle_iou", "miou", "chair_leg_recall", "small_component_recall", "boundary_iou")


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

    def __post_init__(self):
        check_bounds(self)
        if not self.shots or min(self.shots) < 1:
            raise ValueError(f"shots {self.shots} must be positive integers, e.g. (1, 5)")


@dataclass(frozen=True)
class Episode:
    """One building's support frames (K_max of them) and query frames (dataset indices)."""

    domain: str
    building: int
    support: np.ndarray
    queries: np.ndarray


def sample_episodes(data: FrameArrays, config: EvalConfig, seed: int) -> list[Episode]:
    """The episodes of one seed: ``episodes_per_domain`` buildings per domain."""
    rng = np.random.default_rng([config.seed, seed])
    k = max(config.shots)
    episodes = []
    for domain in sorted(set(data.domain.tolist())):
        buildings = sorted({int(b) for b in data.building[data.domain == domain]
                            if len(data.buildings[int(b)]) > k})
        if not buildings:
            raise ValueError(f"no {domain} building has more than {k} frames; cannot form a {k}-shot episode")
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
                raise ValueError(f"{domain} building {b} has no frame more than {config.min_gap} frames from its "
                                 f"support; lower min_gap or use longer drives")
            episodes.append(Episode(domain, int(b), drive[support], drive[np.asarray(rest[:config.queries])]))
    return episodes


def evaluate(models: Mapping[str, FewShotSegmenter], data: FrameArrays, config: EvalConfig = EvalConfig(),
             log: Callable[[str], None] = lambda s: None) -> dict:
    """Run the protocol for every model and shot count. Returns ``{"results": {method: {shot: row}}, ...}``
    where a row has mean/std of every metric over seeds, adaptation seconds and inference ms."""
    for name, m in models.items():
        if m.config.method != name.split("@")[0]:
            raise ValueError(f"the weights given for {name!r} hold a {m.config.method!r} model")
        if (m.config.width, m.config.height) != data.resolution:
            raise ValueError(f"model {name} expects {m.config.width}x{m.config.height} images, the data has "
                             f"{data.resolution[0]}x{data.resolution[1]}; generate data at the model's resolution")
    if data.labels is None:
        raise ValueError("evaluation needs labels (FrameArrays(..., labels=True))")
    per_seed = {name: {k: [] for k in config.shots} for name in models}
    timing = {name: {k: {"adapt": [], "infer": []} for k in config.shots} for name in models}
    for seed in range(config.seeds):
        episodes = sample_episodes(data, config, seed)
        for name, model in models.items():
            for k in config.shots:
                acc = SegMetrics(config.small_area, config.band)
                for ep in episodes:
                    s = ep.support[:k]
                    adapted = adapt(model, data.rgb[s], data.scan[s], data.mask[s], config.adapt)
                    t0 = time.perf_counter()
                    pred = adapted.predict(data.rgb[ep.queries], data.scan[ep.queries], config.batch)
                    timing[name][k]["infer"].append((time.perf_counter() - t0) * 1000 / len(ep.queries))
                    timing[name][k]["adapt"].append(adapted.seconds)
                    acc.update(pred, data.mask[ep.queries], data.labels[ep.queries])
                res = acc.result()
                per_seed[name][k].append(res)
                log(f"seed {seed} {name} {k}-shot: mIoU {res['miou']:.2f} free {res['freespace_iou']:.2f} "
                    f"obst {res['obstacle_iou']:.2f} chair-leg recall {res['chair_leg_recall']:.1f}")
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
            row["fusion"] = model.config.fusion.upper() if model.config.lidar else "none (RGB only)"
            row["queries"] = int(sum(r["frames"] for r in rows))
            row["per_seed_miou"] = [r["miou"] for r in rows]
            results[name][k] = row
    return {"results": results, "episodes_per_seed": len(sample_episodes(data, config, 0)),
            "queries_per_episode": config.queries, "seeds": config.seeds, "shots": list(config.shots)}


def _fusion_label(method: str) -> str:
    try:
        cfg = get_method(method).config()
    except KeyError:
        return "?"
    return cfg.fusion.upper() if cfg.lidar else "none (RGB only)"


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
    head = "| Fusion | Method | " + " | ".join(f"{k}-shot Freespace | {k}-shot Obstacles | {k}-shot mIoU"
                                              for k in shots) + " | Trainable / Total Params |"
    lines = [head, "|" + "---|" * (3 + 3 * len(shots))]
    for name, per in res.items():
        any_row = per[shots[0]]
        cells = [f"{_pm(per[k], 'freespace_iou')} | {_pm(per[k], 'obstacle_iou')} | **{_pm(per[k], 'miou')}**"
                 for k in shots]
        fus = any_row.get("fusion") or _fusion_label(name)
        lines.append(f"| {fus} | {name} | " + " | ".join(cells) +
                     f" | {_params(any_row['trainable_params'])} / {_params(any_row['total_params'])} |")
    lines += ["", "| Method | Shots | Chair-leg recall | Small-component recall | Boundary IoU | "
              "Adaptation (s) | Inference (ms/frame) |", "|---|---|---|---|---|---|---|"]
    for name, per in res.items():
        for k in shots:
            r = per[k]
            lines.append(f"| {name} | {k} | {_pm(r, 'chair_leg_recall')} | {_pm(r, 'small_component_recall')} | "
                         f"{_pm(r, 'boundary_iou')} | {r['adapt_seconds']:.2f} | {r['infer_ms']:.2f} |")
    return "\n".join(lines)
