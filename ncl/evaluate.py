"""The few-shot evaluation protocol on novel buildings.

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

A third setting (also off by default) is how the support frames are *labelled*, ``labels``
(:class:`envs.annotation.LabelModelConfig`): ``exact`` (the paper, and the default: the exact
freespace masks), ``polygon`` (what an annotator draws: simplified polygons at a lower
resolution, thin legs sometimes missed, an ignore band along outlines;
:func:`envs.annotation.annotate`) or ``pseudo`` (a teacher adapted on one exactly labelled extra
frame of the building labels the support, its unsure pixels ignored; :mod:`ncl.labels`). Every
method of an episode adapts on the same labelled support: polygon annotations are drawn from a
random stream of the episode (:func:`support_masks`), the teacher is adapted once per episode.
Queries are always scored against the exact labels. The report's ``support_labels`` holds the
support masks' figures against the exact labels per shot count (ignored share apart from the
error share, :func:`envs.annotation.label_stats`).

The reports' Markdown tables and the paper's numbers beside them are :mod:`ncl.tables`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from envs.annotation import LabelModelConfig, annotate, fractions, label_stats
from envs.config import ConfigError, check_bounds, to_dict
from ncl.adapt import AdaptConfig, adapt
from ncl.data import FrameArrays
from ncl.labels import pseudo_labels
from ncl.metrics import SegMetrics
from ncl.models import FewShotSegmenter, canonical_name, variant_name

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
    seed: int = field(default=0, metadata={"min": 0})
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
    # How the support frames are labelled (module docstring); queries are always scored on exact labels.
    labels: LabelModelConfig = field(default_factory=LabelModelConfig)

    def __post_init__(self):
        check_bounds(self)
        if not isinstance(self.labels, LabelModelConfig):
            raise ConfigError(f"labels = {self.labels!r} must be a LabelModelConfig")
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


# Random streams of one seed's episodes, beside sample_episodes' [config.seed, seed] and [.., 1]:
# polygon annotation of support frame j of episode i, and the pseudo-label teacher's frame of episode i.
ANNOTATION_STREAM, TEACHER_STREAM = 2, 3


def teacher_frame(data: FrameArrays, episode: Episode, config: EvalConfig, seed: int, index: int) -> int:
    """The extra frame a person labels exactly for the ``pseudo`` label model of episode ``index`` of
    seed ``seed``: a frame of the support's building that is neither a support frame nor a query,
    more than ``min_gap`` frames from every query where the drive has such a frame (else any of
    them), drawn from the episode's own random stream (so it does not depend on the methods)."""
    building = episode.support_building if episode.support_building is not None else episode.building
    drive = data.buildings[int(building)]
    taken = np.concatenate([episode.support, episode.queries])
    free = drive[~np.isin(drive, taken)]
    if not len(free):
        raise ConfigError(
            f"labels.kind = 'pseudo' needs one frame of building {building} outside the support and the "
            f"queries; lower queries or use longer drives"
        )
    pos = np.searchsorted(drive, free)
    q = np.searchsorted(drive, episode.queries[np.isin(episode.queries, drive)])
    far = np.abs(pos[:, None] - q[None, :]).min(1) > config.min_gap if len(q) else np.ones(len(free), bool)
    pool = free[far] if far.any() else free
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, seed, TEACHER_STREAM, index]))
    return int(rng.choice(pool))


def support_masks(
    data: FrameArrays,
    episode: Episode,
    config: EvalConfig,
    seed: int,
    index: int,
    teacher: FewShotSegmenter | None = None,
) -> tuple[np.ndarray, float]:
    """(masks, teacher seconds) of all drawn support frames of episode ``index`` of seed ``seed`` under
    ``config.labels``: uint8 [K_max, H, W] with 1 / 0 / 255 (ignore); the k-shot support uses the
    first k. ``exact`` gives ``data.mask`` as is. ``polygon`` annotates frame j with a generator
    seeded from ``[config.seed, seed, ANNOTATION_STREAM, index, j]`` (SeedSequence), so every method
    and every shot count sees the same annotation. ``pseudo`` adapts ``teacher`` on the exact label
    of :func:`teacher_frame` (scans turned as the support's) and labels the frames with
    :func:`ncl.labels.pseudo_labels`; the seconds are the teacher's adaptation time (0 otherwise).
    """
    lm, s = config.labels, episode.support
    if lm.kind == "exact":
        return data.mask[s], 0.0
    if data.labels is None:
        raise ValueError(f"labels.kind = {lm.kind!r} needs class-id labels (FrameArrays(..., labels=True))")
    if lm.kind == "polygon":
        masks = [
            annotate(
                data.labels[f],
                lm,
                np.random.default_rng(np.random.SeedSequence([config.seed, seed, ANNOTATION_STREAM, index, j])),
            )
            for j, f in enumerate(s)
        ]
        return np.stack(masks), 0.0
    if teacher is None:
        raise ValueError("labels.kind = 'pseudo' needs a teacher model")
    yaw = config.yaw_offset_deg if config.yaw_frames == "all" else 0.0
    t = teacher_frame(data, episode, config, seed, index)
    taught = adapt(teacher, data.rgb[[t]], rotate_scan(data.scan[[t]], yaw), data.mask[[t]], config.adapt)
    masks = pseudo_labels(taught, data.rgb[s], rotate_scan(data.scan[s], yaw), lm.confidence, config.batch)
    return masks, taught.seconds


def resolve_teacher(
    models: Mapping[str, FewShotSegmenter], data: FrameArrays, config: EvalConfig, teacher: FewShotSegmenter | None
) -> FewShotSegmenter | None:
    """The ``pseudo`` label model's teacher: ``teacher`` if given, else the evaluated model named
    ``config.labels.teacher`` (by its name or its canonical name), else the weights
    :func:`ncl.weights.load` finds under that name (shipped weights of a method, or a
    .safetensors path). None unless ``labels.kind`` is ``pseudo``."""
    if config.labels.kind != "pseudo":
        return None
    name = config.labels.teacher
    if teacher is None:
        teacher = models.get(name)
    if teacher is None:
        try:
            teacher = models.get(canonical_name(name))
        except KeyError:
            pass
    if teacher is None:
        from ncl.weights import load

        try:
            teacher = load(name)
        except FileNotFoundError as exc:
            raise ConfigError(f"labels.teacher = {name!r}: {exc}") from None
    if (teacher.config.width, teacher.config.height) != data.resolution:
        raise ConfigError(
            f"teacher {name} expects {teacher.config.width}x{teacher.config.height} images, the data has "
            f"{data.resolution[0]}x{data.resolution[1]}"
        )
    return teacher


def check_models(models: Mapping[str, FewShotSegmenter], data: FrameArrays, config: EvalConfig) -> None:
    """Every model fits the data (method/fusion named right, beam bearings, resolution) and the
    evaluation's settings fit the data; a one-line ConfigError otherwise."""
    if not models:
        raise ConfigError("no model to evaluate: give at least one method")
    for name, m in models.items():
        try:
            expected = canonical_name(name)  # "ncl", "ncl@dformer", ...: method and fusion must match
        except KeyError:  # a free-form label "<method>@<tag>": only the method part is checked
            expected = variant_name(m.config) if name.split("@")[0] == m.config.method else name
        if variant_name(m.config) != expected:
            raise ConfigError(f"the weights given for {name!r} hold a {variant_name(m.config)!r} model")
        bearings = getattr(data, "beam_bearings", None)
        if m.config.beam_bearings != bearings:
            raise ConfigError(
                f"model {name} reads scans with beam bearings {m.config.beam_bearings or 'full circle'}, the data "
                f"has {bearings or 'full circle'} (start, step in degrees); pretrain on data of this lidar"
            )
        if (m.config.width, m.config.height) != data.resolution:
            raise ConfigError(
                f"model {name} expects {m.config.width}x{m.config.height} images, the data has "
                f"{data.resolution[0]}x{data.resolution[1]}; generate data at the model's resolution"
            )
    if data.labels is None:
        raise ValueError("evaluation needs labels (FrameArrays(..., labels=True))")
    if config.yaw_offset_deg and getattr(data, "beam_bearings", None) is not None:
        raise ConfigError("yaw_offset_deg turns full-circle scans only; this data has another beam convention")


def evaluate_seed(
    name: str,
    model: FewShotSegmenter,
    data: FrameArrays,
    config: EvalConfig,
    seed: int,
    teacher: FewShotSegmenter | None = None,
    log: Callable[[str], None] = lambda s: None,
) -> dict:
    """One *cell* of the protocol: model ``name`` on every shot count of seed ``seed``'s episodes.

    Cells are independent (the episodes, support labels and adaptation depend only on the data,
    ``config`` and ``seed``), so a sweep can run them anywhere and :func:`assemble` the report.
    The result is plain JSON (string shot keys): per shot, the pooled figures, the figures per
    query domain and the adaptation/inference times; the support labels' pixel counts and the
    teacher's adaptation seconds (the same for every method of a seed: the report takes them from
    its first method)."""
    yaw = config.yaw_offset_deg
    episodes = sample_episodes(data, config, seed)
    masks, label_counts, teacher_seconds = [], {str(k): {} for k in config.shots}, []
    for i, ep in enumerate(episodes):
        m, secs = support_masks(data, ep, config, seed, i, teacher)
        masks.append(m)
        if config.labels.kind == "pseudo":
            teacher_seconds.append(secs)
        for k in config.shots:
            for key, v in label_stats(m[:k], data.labels[ep.support[:k]]).items():
                if isinstance(v, int):
                    label_counts[str(k)][key] = label_counts[str(k)].get(key, 0) + v
    shots = {}
    for k in config.shots:
        acc = SegMetrics(config.small_area, config.band)
        by_domain: dict[str, SegMetrics] = {}
        adapt_s, infer_ms = [], []
        for ep, mask in zip(episodes, masks):
            s = ep.support[:k]
            s_scan = data.scan[s] if config.yaw_frames == "query" else rotate_scan(data.scan[s], yaw)
            adapted = adapt(model, data.rgb[s], s_scan, mask[:k], config.adapt)
            t0 = time.perf_counter()
            pred = adapted.predict(data.rgb[ep.queries], rotate_scan(data.scan[ep.queries], yaw), config.batch)
            infer_ms.append((time.perf_counter() - t0) * 1000 / len(ep.queries))
            adapt_s.append(adapted.seconds)
            acc.update(pred, data.mask[ep.queries], data.labels[ep.queries])
            dom = by_domain.setdefault(ep.domain, SegMetrics(config.small_area, config.band))
            dom.update(pred, data.mask[ep.queries], data.labels[ep.queries])
        res = acc.result()
        shots[str(k)] = {
            "result": res,
            "per_domain": {d: dom.result() for d, dom in by_domain.items()},
            "adapt_seconds": adapt_s,
            "infer_ms": infer_ms,
        }
        log(
            f"seed {seed} {name} {k}-shot: mIoU {res['miou']:.2f} free {res['freespace_iou']:.2f} "
            f"obst {res['obstacle_iou']:.2f} chair-leg recall {res['chair_leg_recall']:.1f}"
        )
    return {"shots": shots, "label_counts": label_counts, "teacher_seconds": teacher_seconds}


def evaluate(
    models: Mapping[str, FewShotSegmenter],
    data: FrameArrays,
    config: EvalConfig = EvalConfig(),
    log: Callable[[str], None] = lambda s: None,
    teacher: FewShotSegmenter | None = None,
    run_cells: Callable[[list[tuple[str, int]]], list[dict]] | None = None,
) -> dict:
    """Run the protocol for every model and shot count. Returns ``{"results": {method: {shot: row}}, ...}``
    where a row has mean/std of every metric over seeds, adaptation seconds and inference ms, and
    ``support_labels`` describes the support's label model with its figures per shot count.
    ``teacher`` overrides the model the ``pseudo`` label model adapts (:func:`resolve_teacher`).
    ``run_cells`` maps the (method, seed) cells to their :func:`evaluate_seed` results — a
    process pool or a cluster (``ncl_nav.experiments.fss``); by default they run here, in turn."""
    if teacher is not None and run_cells is not None:
        raise ValueError(
            "a teacher model given in memory cannot travel to run_cells' workers; name it in labels.teacher"
        )
    check_models(models, data, config)
    teacher = resolve_teacher(models, data, config, teacher)
    cells = [(name, seed) for seed in range(config.seeds) for name in models]
    if run_cells is None:
        outs = [evaluate_seed(n, models[n], data, config, s, teacher, log) for n, s in cells]
    else:
        outs = run_cells(cells)
    return assemble(models, data, config, dict(zip(cells, outs)))


def assemble(
    models: Mapping[str, FewShotSegmenter], data: FrameArrays, config: EvalConfig, cells: Mapping[tuple[str, int], dict]
) -> dict:
    """The report of :func:`evaluate` from its cells' :func:`evaluate_seed` results, keyed
    (method, seed): seeds in order, so the report does not depend on where the cells ran."""
    first = next(iter(models))
    results: dict = {}
    for name, model in models.items():
        trainable, total = model.parameter_counts()
        results[name] = {}
        for k in config.shots:
            got = [cells[(name, seed)]["shots"][str(k)] for seed in range(config.seeds)]
            rows = [g["result"] for g in got]
            per_domain: dict[str, list] = {}
            for g in got:
                for d, r in g["per_domain"].items():
                    per_domain.setdefault(d, []).append(r)
            row = _seed_stats(rows)
            row["per_domain"] = {
                d: {**_seed_stats(r), "queries": int(sum(x["frames"] for x in r))}
                for d, r in sorted(per_domain.items())
            }
            row["adapt_seconds"] = float(np.mean([t for g in got for t in g["adapt_seconds"]]))
            row["infer_ms"] = float(np.median([t for g in got for t in g["infer_ms"]]))
            row["trainable_params"], row["total_params"] = trainable, total
            row["fusion"] = fusion_text(model.config)
            row["queries"] = int(sum(r["frames"] for r in rows))
            row["per_seed_miou"] = [r["miou"] for r in rows]
            results[name][k] = row
    # Support-label figures and teacher times are the same for every method: the first method's.
    label_counts: dict = {k: {} for k in config.shots}
    teacher_seconds = []
    for seed in range(config.seeds):
        c = cells[(first, seed)]
        teacher_seconds += c["teacher_seconds"]
        for k in config.shots:
            for key, v in c["label_counts"][str(k)].items():
                label_counts[k][key] = label_counts[k].get(key, 0) + v
    yaw = config.yaw_offset_deg
    first_eps = sample_episodes(data, config, 0)
    return {
        "results": results,
        "episodes_per_seed": len(first_eps),
        "queries_per_episode": config.queries,
        "seeds": config.seeds,
        "shots": list(config.shots),
        "support": config.support,
        "yaw_offset_deg": yaw,
        "yaw_shift_beams": yaw_shift(data.scan.shape[1], yaw),
        "yaw_frames": config.yaw_frames,
        "support_labels": {
            **to_dict(config.labels),
            # per shot count, pooled over every seed's episodes: the k-shot supports' pixels against
            # the exact labels (fractions, NaN → None, and the pixel counts behind them)
            "stats": {k: _finite({**fractions(c), **c}) for k, c in label_counts.items() if c},
            "teacher_adapt_seconds": float(np.mean(teacher_seconds)) if teacher_seconds else None,
        },
        "episodes_seed0": [
            {
                "domain": e.domain,
                "building": e.building,
                "support_domain": e.support_domain,
                "support_building": e.support_building,
            }
            for e in first_eps
        ],
    }


def _seed_stats(rows: list[dict]) -> dict:
    """Mean and sample std over seeds of every metric (None where no seed has a value)."""
    row = {}
    for metric in METRICS:
        vals = np.array([r[metric] for r in rows], float)
        row[metric] = float(np.nanmean(vals)) if not np.all(np.isnan(vals)) else None
        ok = vals[~np.isnan(vals)]
        row[metric + "_std"] = float(ok.std(ddof=1)) if len(ok) > 1 else None  # sample std over seeds
    return row


def _finite(d: dict) -> dict:
    """NaN figures as None (JSON has no NaN)."""
    return {k: None if isinstance(v, float) and np.isnan(v) else v for k, v in d.items()}


def fusion_text(cfg) -> str:
    """How tables name a model's fusion: CMX, DFormer, or none (RGB only)."""
    return FUSION_LABELS.get(cfg.fusion, cfg.fusion.upper()) if cfg.lidar else "none (RGB only)"
