"""The paper's tables on simulated buildings (``ncl-nav fss tables``).

:func:`run_tables` builds the paper's tables (:data:`ncl.tables.TABLES`): it lists each
table's methods (``<method>@<fusion>`` for a fusion other than the method's own,
:mod:`ncl.models`), takes their weights from ``weights_dir`` or the shipped ones (when their
pretraining matches the requested one) and pretrains the missing ones into ``weights_dir``
(:class:`WeightStore`), evaluates every row once (rows shared by several tables are
evaluated once and reused) and writes ``<table>.md`` and ``<table>.json`` with our numbers
beside the paper's (:data:`ncl.tables.PAPER`). :func:`plan_tables` only says what would be
used and trained.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

from envs.config import ConfigError, to_dict
from ncl.evaluate import EvalConfig
from ncl.train import PretrainConfig
from ncl_nav.experiments.execution import ExecutionConfig, run_items
from ncl_nav.experiments.fss import (
    DEFAULT_WEIGHTS_DIR,
    FIG5_METHODS,
    STANDARD_DATA,
    cell_items,
    eval_data,
    logger,
    pretrain_items,
    release_worker_caches,
    standard_data,
)
from ncl_nav.experiments.provenance import data_record, file_sha256

#: PretrainConfig fields that must agree for weights to be reused in a table (not method / log_every).
_PRETRAIN_KEYS = ("steps", "batch", "shots", "lr", "weight_decay", "warmup", "flip", "jitter", "seed")
_DATA_KEYS = ("domains", "samples", "seed", "resolution")
FUSION_MODES = ("paper", "cmx", "dformer")


def table_choices() -> tuple[str, ...]:
    """``all`` and every table of :data:`ncl.tables.TABLES`."""
    from ncl.tables import TABLES

    return ("all", *TABLES)


@dataclass(frozen=True, kw_only=True)
class TablesRun:
    """``ncl-nav fss tables``: pretrain what is missing, evaluate, Markdown + JSON beside the paper's numbers."""

    table: tuple[str, ...] = field(
        default=("all",),
        metadata={"help": "comma-separated: all, main, depth, contrastive, pooling, misregistration, cross"},
    )
    fusion: str = field(
        default="paper",
        metadata={
            "choices": FUSION_MODES,
            "help": (
                "paper: main table on CMX and DFormer, all others on DFormer (as the paper's ablations); cmx/dformer: "
                "every "
                "table on that fusion (cmx reuses the shipped ncl/vision/panet/cwt/bam weights)"
            ),
        },
    )
    weights_dir: str = field(
        default=DEFAULT_WEIGHTS_DIR, metadata={"help": "where weights are read and pretrained into"}
    )
    shipped: bool = field(default=True, metadata={"help": "never use the shipped ncl/weights"})
    plan: bool = field(
        default=False,
        metadata={
            "help": "print each table's methods and where their weights come from (weights-dir, shipped, pretrain), "
            "then stop"
        },
    )
    data: str | None = field(default=None, metadata={"help": "evaluation dataset (default: the standard novel set)"})
    domains: str | None = field(default=None, metadata={"help": "evaluation domains (as fss eval)"})
    base_data: str | None = field(
        default=None,
        metadata={"help": "pretraining dataset (default: the standard base set, generated if a pretraining is needed)"},
    )
    base_domains: str | None = field(default=None, metadata={"help": "only these domains of the pretraining data"})
    pretrain: PretrainConfig = field(
        default_factory=PretrainConfig,
        metadata={
            "nested": {
                "only": ("steps", "batch", "shots", "lr", "seed"),
                "flags": {
                    "steps": "--steps",
                    "batch": "--batch",
                    "shots": "--pretrain-shots",
                    "lr": "--pretrain-lr",
                    "seed": "--pretrain-seed",
                },
                "help": {
                    "steps": "pretraining steps (the shipped weights: 4000)",
                    "batch": "pretraining episodes per step",
                    "shots": "support frames per pretraining episode",
                    "lr": "pretraining AdamW learning rate",
                },
            }
        },
    )
    shots: tuple[int, ...] = field(
        default=(),
        metadata={
            "help": "support sizes of the plain tables (default: each table's, main 1,5, ablations 1); misregistration "
            "and cross are 1-shot"
        },
    )
    eval: EvalConfig = field(
        default_factory=EvalConfig,
        metadata={
            "nested": {
                "only": ("seeds", "episodes_per_domain", "queries", "min_gap", "seed", "yaw_frames", "adapt"),
                "flags": {"episodes_per_domain": "--episodes"},
                "help": {
                    "seeds": "independent episode samplings",
                    "episodes_per_domain": "episodes (buildings) per domain and seed",
                    "queries": "query frames per episode",
                    "min_gap": "frames between a support frame and any query",
                    "seed": "episode-sampling base seed",
                    "yaw_frames": "which scans a yaw offset turns: all (support and queries) or only the queries",
                },
                "sub": {
                    "adapt": {
                        "only": ("epochs", "lr"),
                        "help": {"epochs": "adaptation epochs (paper: 120)", "lr": "adaptation AdamW lr (paper: 6e-5)"},
                    }
                },
            }
        },
    )
    yaw_offsets: tuple[float, ...] = field(
        default=(0.0, 5.0, 10.0, 20.0),
        metadata={"help": "misregistration table: lidar yaw offsets (degrees, counter-clockwise) applied at test time"},
    )
    figure: str | None = field(
        default=None,
        metadata={"help": "also write the Fig. 5 layout (vision_p2p, ncl_p2p, ncl on the ablation fusion) to this PNG"},
    )
    figure_rows: int = field(default=4, metadata={"min": 1, "help": "rows of --figure"})
    methods: tuple[str, ...] = field(
        default=(),
        metadata={
            "help": "evaluate only these methods' rows (e.g. bam,ncl; default: all), so that processes can share "
            "a table; a table is written once every row is evaluated or stored in <out>/.rows"
        },
    )
    threads: int = field(default=2, metadata={"min": 1, "help": "torch CPU threads (in this process)"})
    execution: ExecutionConfig = field(
        default_factory=ExecutionConfig,
        metadata={
            "nested": {
                "help": {
                    "workers": "pretraining runs and (method, seed) evaluation cells at a time (local: processes of "
                    "one torch thread; ray: CPUs of a local cluster)"
                }
            }
        },
    )
    out: str = field(default="runs/fss/tables", metadata={"help": "directory for <table>.md and <table>.json"})
    quiet: bool = field(default=False, metadata={"help": "no progress output"})

    def __post_init__(self):
        from envs.config import check_bounds

        check_bounds(self)
        valid = table_choices()
        unknown = [n for n in self.table if n not in valid]
        if unknown or not self.table:
            raise ConfigError(f"unknown --table {', '.join(unknown) or '(none)'}; valid: {', '.join(valid)}")
        if self.shots and min(self.shots) < 1:
            raise ConfigError(f"--shots {','.join(map(str, self.shots))} must list positive integers, e.g. 1,5")
        if not self.yaw_offsets:
            raise ConfigError("--yaw-offsets must list at least one offset, e.g. 0,5,10,20")
        for y in self.yaw_offsets:  # bad values fail here, before any data or training
            dataclasses.replace(self.eval, yaw_offset_deg=y)

    @property
    def tables(self) -> list[str]:
        """The table names, ``all`` expanded."""
        from ncl.tables import TABLES

        return list(TABLES) if "all" in self.table else list(dict.fromkeys(self.table))

    @property
    def want(self) -> dict:
        """The pretraining a reused weights file must match."""
        return {k: v for k, v in to_dict(self.pretrain).items() if k in _PRETRAIN_KEYS}


def table_rows(spec, fusion_mode: str) -> list[tuple[str, str]]:
    """(canonical method, label) rows of a table. ``fusion_mode`` "paper": the main table on CMX
    and DFormer, the others on DFormer (as the paper's ablations); "cmx"/"dformer": all on that one.
    A method without lidar (vision) appears once."""
    from ncl.models import with_fusion

    fusions = (
        (("cmx", "dformer") if spec.name == "main" else ("dformer",)) if fusion_mode == "paper" else (fusion_mode,)
    )
    rows: list[tuple[str, str]] = []
    for fusion in fusions:
        for base, label in spec.rows:
            name = with_fusion(base, fusion)
            if name not in [r[0] for r in rows]:
                rows.append((name, label))
    return rows


def _manifest(root: Path) -> dict | None:
    try:
        return json.loads((Path(root) / "manifest.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _mismatches(prov: dict, want: dict, base: dict | None) -> list[str]:
    """How a weights file's provenance differs from the requested pretraining (and base data)."""
    got = prov.get("pretrain") or {}
    out = [f"{k} {got.get(k)!r} (want {want[k]!r})" for k in _PRETRAIN_KEYS if got.get(k) != want[k]]
    if base is not None:
        have = prov.get("data") or {}
        out += [
            f"base data {k} {have.get(k)!r} (want {base[k]!r})"
            for k in _DATA_KEYS
            if have.get(k) is not None and base.get(k) is not None and _as_list(have[k]) != _as_list(base[k])
        ]
    return out


def _as_list(v) -> list:
    return list(v) if isinstance(v, (list, tuple)) else [v]


class WeightStore:
    """Finds or pretrains the weights of ``fss tables``' methods.

    Order: ``<weights_dir>/<name>.safetensors`` (must match the requested pretraining, else an
    error), then the shipped weights (only where their provenance matches the requested
    pretraining and base data, and the model the data's resolution), else pretrain on the base
    data now and save to ``weights_dir``. ``base_root`` None: the standard base set, generated
    when the first pretraining needs it."""

    def __init__(
        self,
        weights_dir: Path,
        want: dict,
        base_root: Path | None,
        base_domains,
        shipped: bool,
        resolution: tuple[int, int] | None,
        beams: int | None,
        log,
        quiet: bool,
    ):
        self.dir, self.want, self.base_root, self.base_domains = Path(weights_dir), want, base_root, base_domains
        self.shipped, self.resolution, self.beams, self.log, self.quiet = shipped, resolution, beams, log, quiet
        manifest = _manifest(base_root) if base_root else None
        self.base_record = data_record(base_root) if manifest else None
        self._base_data = None
        self.used: dict[str, dict] = {}
        self.pretrained: set[str] = set()  # methods this run pretrained

    def plan(self, name: str) -> dict:
        """Where ``name``'s weights would come from: {"source", "path", "why"} (loads no data)."""
        from ncl.weights import load, provenance, shipped_path

        path = self.dir / f"{name}.safetensors"
        if path.is_file():
            bad = _mismatches(provenance(path), self.want, self.base_record)
            return {
                "source": "weights-dir",
                "path": str(path),
                "why": f"pretrained differently from this run: {', '.join(bad)}" if bad else "",
            }
        ship = shipped_path(name)
        if self.shipped and ship.is_file():
            bad = _mismatches(provenance(name), self.want, self.base_record)
            cfg = load(name).config
            if self.resolution and (cfg.width, cfg.height) != tuple(self.resolution):
                bad.append(f"resolution {cfg.width}x{cfg.height} (data {self.resolution[0]}x{self.resolution[1]})")
            if not bad:
                return {"source": "shipped", "path": str(ship), "why": ""}
            return {"source": "pretrain", "path": str(path), "why": "shipped weights differ: " + ", ".join(bad)}
        return {"source": "pretrain", "path": str(path), "why": "no weights yet"}

    def get(self, name: str):
        """The model of ``name``, loaded or pretrained (and the record of where it came from)."""
        from ncl.models import variant_name
        from ncl.weights import load, provenance

        if self.plan(name)["source"] == "pretrain":
            self.pretrain_missing([name], ExecutionConfig(workers=1))
        where = self.plan(name)
        model = load(where["path"])
        if variant_name(model.config) != name:
            raise ConfigError(f"{where['path']} holds a {variant_name(model.config)!r} model, not {name!r}")
        if where["source"] == "weights-dir" and where["why"]:
            raise ConfigError(
                f"{where['path']} was {where['why']}; pass matching --steps/--batch/..., "
                "another --weights-dir, or delete it"
            )
        if name in self.pretrained:  # written by this run
            where = {**where, "source": "pretrain"}
        cfg = model.config
        if self.resolution and ((cfg.width, cfg.height) != tuple(self.resolution) or cfg.num_beams != self.beams):
            raise ConfigError(
                f"{where['path']} is a {cfg.width}x{cfg.height}, {cfg.num_beams}-beam model; the evaluation "
                f"data is {self.resolution[0]}x{self.resolution[1]} with {self.beams} beams"
            )
        prov = provenance(where["path"])
        fig = prov.get("figures") or {}
        self.used[name] = {
            "source": where["source"],
            "path": where["path"],
            "pretrain_steps": (prov.get("pretrain") or {}).get("steps"),
            "pretrain_seconds": fig.get("seconds"),
        }
        return model

    def base(self) -> Path:
        """The pretraining data (the standard base set generated if none was given), checked
        against the evaluation data's resolution."""
        from ncl.data import FrameArrays

        if self._base_data is None:
            root = self.base_root = self.base_root or standard_data("base", self.quiet)
            self._base_data = FrameArrays(root, domains=self.base_domains, labels=False)
            self.base_record = data_record(root)
            if self.resolution and self._base_data.resolution != tuple(self.resolution):
                raise ConfigError(
                    f"the base data {root} is {self._base_data.resolution[0]}x"
                    f"{self._base_data.resolution[1]} but the evaluation data "
                    f"{self.resolution[0]}x{self.resolution[1]}; generate both at one resolution"
                )
        return self.base_root

    def pretrain_missing(self, names, execution: ExecutionConfig | None) -> None:
        """Pretrain every one of ``names`` that has no usable weights, as one sweep of work items
        (one per method) on ``execution``'s backend, into ``weights_dir``."""
        todo = {n: Path(self.plan(n)["path"]) for n in names if self.plan(n)["source"] == "pretrain"}
        if not todo:
            return
        root = self.base()
        config = PretrainConfig(**self.want)
        self.log(f"pretraining {', '.join(todo)} ({config.steps} steps × {config.batch} episodes each)")
        items = pretrain_items(
            todo, config, root, self.base_domains, note="pretrained on demand by `ncl-nav fss tables`"
        )
        run_items(items, execution, desc="pretraining", progress=not self.quiet)
        self.pretrained.update(todo)


@dataclass
class _Setup:
    """What a tables run derives from its config: tables, their rows and shots, the methods."""

    tables: list[str]
    shots_of: dict
    draw: int
    base_eval: EvalConfig
    rows_of: dict
    fig_methods: list[str]
    methods: list[str]
    base_root: Path | None


def _setup(run: TablesRun) -> _Setup:
    from ncl.models import with_fusion
    from ncl.tables import TABLES

    tables = run.tables
    shots_of = {t: run.shots or TABLES[t].shots for t in tables}
    for t in tables:  # yaw and support tables are 1-shot columns
        if TABLES[t].kind != "plain":
            shots_of[t] = (1,)
    draw = max(max(v) for v in shots_of.values())
    base_eval = dataclasses.replace(run.eval, shots=(1,), support_draw=draw)
    abl_fusion = "dformer" if run.fusion == "paper" else run.fusion
    rows_of = {t: table_rows(TABLES[t], run.fusion) for t in tables}
    fig_methods = [with_fusion(m, abl_fusion) for m in FIG5_METHODS] if run.figure else []
    methods = list(dict.fromkeys([m for t in tables for m, _ in rows_of[t]] + fig_methods))
    standard_base = Path(STANDARD_DATA["base"]["out"])
    base_root = Path(run.base_data) if run.base_data else standard_base if _manifest(standard_base) else None
    return _Setup(tables, shots_of, draw, base_eval, rows_of, fig_methods, methods, base_root)


def plan_tables(run: TablesRun) -> dict:
    """Each table's methods and where their weights would come from; loads no data, trains nothing."""
    from ncl.tables import TABLES

    s = _setup(run)
    eval_root = Path(run.data) if run.data else Path(STANDARD_DATA["novel"]["out"])
    man = _manifest(eval_root)
    res = tuple(man["config"].get("resolution", (160, 120))) if man else None
    store = WeightStore(
        Path(run.weights_dir),
        run.want,
        s.base_root,
        run.base_domains,
        run.shipped,
        res,
        None,
        logger(run.quiet),
        run.quiet,
    )
    plans = {m: store.plan(m) for m in s.methods}
    lines = []
    for t in s.tables:
        lines.append(f"{t}: {TABLES[t].title} — shots {','.join(map(str, s.shots_of[t]))}")
        for m, label in s.rows_of[t]:
            p = plans[m]
            lines.append(
                f"  {m:<20} {label:<32} {p['source']:<11} {p['path']}" + (f"  ({p['why']})" if p["why"] else "")
            )
    todo = [m for m in s.methods if plans[m]["source"] == "pretrain"]
    lines.append(
        f"to pretrain ({run.pretrain.steps} steps × {run.pretrain.batch} episodes each): {', '.join(todo) or 'nothing'}"
    )
    return {
        "command": "fss tables --plan",
        "tables": {t: [m for m, _ in s.rows_of[t]] for t in s.tables},
        "weights": plans,
        "to_pretrain": todo,
        "lines": lines,
    }


def run_tables(run: TablesRun) -> dict:
    """Pretrain what is missing, evaluate every row once, write ``<table>.md``/``.json`` (and the
    Fig. 5 figure); returns the summary with each table's Markdown under ``markdown``."""
    import torch

    from ncl.data import FrameArrays
    from ncl.evaluate import SUPPORTS, assemble, check_models, sample_episodes
    from ncl.tables import TABLES, paper_row, table_markdown

    s = _setup(run)
    log = logger(run.quiet)
    torch.set_num_threads(run.threads)
    root, names = eval_data(run.domains, run.data, run.quiet, run.execution.workers)
    data = FrameArrays(root, domains=names)
    store = WeightStore(
        Path(run.weights_dir),
        run.want,
        s.base_root,
        run.base_domains,
        run.shipped,
        data.resolution,
        int(data.scan.shape[1]),
        log,
        run.quiet,
    )

    def chosen(name: str) -> bool:
        return not run.methods or name in run.methods or name.split("@")[0] in run.methods

    unknown = [m for m in run.methods if not any(m in (n, n.split("@")[0]) for n in s.methods)]
    if unknown:
        raise ConfigError(f"--methods {', '.join(unknown)} names no row of these tables; rows: {', '.join(s.methods)}")
    # Outside --methods a method is another process's: its weights must exist, never pretrained here
    # (two processes pretraining one file would give rows keyed to different weights).
    for m in s.methods:
        if not chosen(m) and store.plan(m)["source"] == "pretrain":
            raise ConfigError(
                f"{m} is outside --methods but has no weights in {run.weights_dir}; pretrain it first "
                "(a run without --methods, or with it among --methods)"
            )
    store.pretrain_missing([m for m in s.methods if chosen(m)], run.execution)
    models = {m: store.get(m) for m in s.methods}
    base_eval = s.base_eval
    cache: dict[tuple, dict] = {}  # (method, support, yaw, yaw_frames) → {shot: row}
    episodes_per_seed = len(sample_episodes(data, base_eval, 0))

    # Every evaluated row is also stored under <out>/.rows (keyed by the model's weights, the data
    # and the evaluation settings), so an interrupted run resumes and two runs can share the work;
    # the (method, seed) cells behind them are stored under <out>/.cells as they finish.
    row_dir = Path(run.out) / ".rows"
    shas = {m: file_sha256(store.used[m]["path"]) for m in s.methods}
    paths = {m: str(Path(store.used[m]["path"]).resolve()) for m in s.methods}
    data_key = json.loads(json.dumps({"root": str(root), "domains": names, "record": data_record(root)}))

    def stored(name: str, k: int, support: str, yaw: float) -> Path:
        key = [shas[name], data_key, dataclasses.asdict(base_eval), name, k, support, yaw, base_eval.yaw_frames]
        digest = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:24]
        return row_dir / f"{name.replace('/', '_')}-{digest}.json"

    pending: dict[tuple, set] = {}  # rows still to evaluate: (name, support, yaw) → shot counts

    def rows_for(name: str, shots, support: str = "same", yaw: float = 0.0) -> dict | None:
        """The stored or cached rows; None (and the row noted in ``pending``) while one is missing."""
        key = (name, support, yaw, base_eval.yaw_frames if yaw else "all")
        have = cache.setdefault(key, {})
        for k in shots:
            path = stored(name, k, support, yaw)
            if k not in have and path.is_file():
                have[k] = json.loads(path.read_text())
        missing = tuple(k for k in shots if k not in have)
        if missing:
            pending.setdefault((name, support, yaw), set()).update(missing)  # tables share rows: all shots
            return None
        return {str(k): have[k] for k in shots}

    def evaluate_pending() -> None:
        """Every pending row's cells as one sweep on ``run.execution``; rows assembled and stored."""
        groups = [
            (
                (name, support, yaw),
                dataclasses.replace(base_eval, shots=tuple(sorted(k)), support=support, yaw_offset_deg=yaw),
            )
            for (name, support, yaw), k in pending.items()
        ]
        items, spans = [], []
        for (name, support, yaw), config in groups:
            check_models({name: models[name]}, data, config)
            log(f"evaluating {name}: {','.join(map(str, config.shots))}-shot, support {support}, yaw {yaw:g}°")
            cells = [(name, seed) for seed in range(config.seeds)]
            spans.append((len(items), cells))
            items += cell_items(paths, root, names, config, cells)
        log(f"{len(groups)} rows: {len(items)} (method, seed) cells on {run.execution.backend}")
        try:
            outs = run_items(items, run.execution, store=Path(run.out) / ".cells", desc="cells", progress=not run.quiet)
        finally:
            release_worker_caches()
        row_dir.mkdir(parents=True, exist_ok=True)
        for ((name, support, yaw), config), (start, cells) in zip(groups, spans):
            rep = assemble({name: models[name]}, data, config, dict(zip(cells, outs[start : start + len(cells)])))
            key = (name, support, yaw, base_eval.yaw_frames if yaw else "all")
            cache.setdefault(key, {}).update(rep["results"][name])
            for k in config.shots:
                path = stored(name, k, support, yaw)
                tmp = path.with_suffix(".tmp")
                tmp.write_text(json.dumps(cache[key][k]) + "\n")
                tmp.replace(path)
        pending.clear()

    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}"
    out = Path(run.out)
    out.mkdir(parents=True, exist_ok=True)
    written, texts = {}, []
    yaw_offsets = list(run.yaw_offsets)

    def write_tables(final: bool) -> None:
        """Each table from its rows; the first pass (``final`` False) only notes the missing rows
        in ``pending``."""
        for t in s.tables:
            spec = TABLES[t]
            settings = ["same"] if spec.kind == "plain" else yaw_offsets if spec.kind == "yaw" else list(SUPPORTS)
            rows, left = [], []
            for name, label in s.rows_of[t]:
                if not chosen(name):
                    wanted = (
                        [(k, "same", 0.0) for k in s.shots_of[t]]
                        if spec.kind == "plain"
                        else [(1, "same", y) for y in yaw_offsets]
                        if spec.kind == "yaw"
                        else [(1, sup, 0.0) for sup in SUPPORTS]
                    )
                    if not all(stored(name, *w).is_file() for w in wanted):
                        left.append(name)  # another process's row, not stored yet
                        continue
                if spec.kind == "plain":
                    results = {"same": rows_for(name, s.shots_of[t])}
                elif spec.kind == "yaw":
                    results = {str(y): rows_for(name, (1,), yaw=y) for y in yaw_offsets}
                else:
                    results = {sup: rows_for(name, (1,), support=sup) for sup in SUPPORTS}
                rows.append(
                    {
                        "method": name,
                        "label": label,
                        "results": results,
                        "paper": paper_row(name, t) if spec.kind == "plain" else None,
                        "weights": store.used[name],
                    }
                )
            if not final:
                continue
            if left:
                log(f"{t}: not written; rows {', '.join(left)} are outside --methods and not stored yet")
                continue
            report = {
                "table": t,
                "spec": {**dataclasses.asdict(spec), "shots": list(s.shots_of[t])},
                "fusion_mode": run.fusion,
                "settings": settings,
                "rows": rows,
                "protocol": {
                    "data": f"{data_record(root)['path']} ({', '.join(sorted(set(data.domain.tolist())))}, "
                    f"{len(data)} frames)",
                    "seeds": base_eval.seeds,
                    "episodes_per_seed": episodes_per_seed,
                    "queries_per_episode": base_eval.queries,
                    "epochs": base_eval.adapt.epochs,
                    "adapt": to_dict(base_eval.adapt),
                    "support_draw": s.draw,
                    "min_gap": base_eval.min_gap,
                    "seed": base_eval.seed,
                    "yaw_frames": base_eval.yaw_frames,
                    "threads": 1,  # per (method, seed) cell, wherever it runs
                    "workers": f"{run.execution.backend}, {run.execution.workers}",
                    "machine": machine,
                    "eval_seconds": round(sweep_seconds, 1),
                    "pretrain_steps": run.pretrain.steps,
                    "pretrain_batch": run.pretrain.batch,
                    "pretrain": run.want,
                },
                "data": data_record(root),
                "base_data": store.base_record,
            }
            text = table_markdown(report)
            (out / f"{t}.md").write_text(text + "\n")
            (out / f"{t}.json").write_text(json.dumps(report, indent=2) + "\n")
            written[t] = {"md": str(out / f"{t}.md"), "json": str(out / f"{t}.json")}
            texts.append(text)

    write_tables(final=False)
    t0 = time.perf_counter()
    if pending:
        evaluate_pending()
    sweep_seconds = time.perf_counter() - t0
    write_tables(final=True)
    summary = {"command": "fss tables", "tables": written, "weights": store.used, "out": str(out), "markdown": texts}
    if run.figure:
        from ncl.qualitative import fig5_figure

        summary["figure"] = fig5_figure(
            *(models[m] for m in s.fig_methods),
            data,
            run.figure,
            rows=run.figure_rows,
            seed=base_eval.seed,
            adapt_config=base_eval.adapt,
        )
        summary["figure_methods"] = s.fig_methods
    return summary
