"""The few-shot experiments as a library: standard datasets, provenance, pretraining, the
few-shot protocol, figures and the orderings check.

Each experiment is a config dataclass and one function (``ncl-nav fss ...`` generates its
flags from the dataclass). Without ``data`` the experiments use a standard dataset under
``runs/fss/`` and generate it first if it is missing (deterministic: the same seed gives the
same frames on any machine), so the bare commands work from a clean checkout on the shipped
weights. The paper's full tables are :mod:`ncl_nav.experiments.fss_tables`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from envs.config import ConfigError, to_dict
from envs.sensor_presets import DEFAULT_SENSORS
from ncl.evaluate import EvalConfig
from ncl.train import PretrainConfig
from ncl_nav.experiments.execution import ExecutionConfig, WorkItem, run_items
from ncl_nav.experiments.provenance import command_line, data_record, pretrain_record

#: The standard datasets (the ``dataset generate`` arguments that make them), on the default
#: sensors. Each domain holds 15 buildings (one per shard), so evaluation seeds draw different
#: buildings and the spread over seeds includes building-to-building variance.
STANDARD_DATA = {
    "base": {
        "domains": "base",
        "samples": 12000,
        "seed": 10,
        "samples_per_shard": 200,
        "sensors": DEFAULT_SENSORS,
        "out": f"runs/fss/{DEFAULT_SENSORS}/base",
    },
    "novel": {
        "domains": "novel",
        "samples": 4500,
        "seed": 20,
        "samples_per_shard": 100,
        "sensors": DEFAULT_SENSORS,
        "out": f"runs/fss/{DEFAULT_SENSORS}/novel",
    },
}
#: Frames per domain of an evaluation set generated on demand (15 buildings of 100 frames).
EVAL_FRAMES_PER_DOMAIN = 1500

#: The three models of the paper's Fig. 5 (no depth & no NCL, depth only, full).
FIG5_METHODS = ("vision_p2p", "ncl_p2p", "ncl")

#: Where ``fss pretrain`` writes by default (``--out ncl/weights`` replaces the shipped files).
DEFAULT_WEIGHTS_DIR = "runs/fss/weights"


def logger(quiet: bool) -> Callable[[str], None]:
    """Progress lines on stderr, or nothing."""
    return (lambda s: None) if quiet else (lambda s: print(s, file=sys.stderr, flush=True))


def generate_data(
    domains: str,
    samples: int,
    seed: int,
    per_shard: int,
    out: Path,
    desc: str,
    quiet: bool,
    sensors: str,
    workers: int = 2,
) -> dict:
    """Generate (or resume) an on-demand dataset with a progress bar; returns the summary."""
    from envs.dataset import DatasetConfig
    from ncl_nav.experiments.datasets import GenerateRun, generate_dataset
    from ncl_nav.experiments.execution import ExecutionConfig

    dataset = DatasetConfig(domains=domains, samples=samples, seed=seed, samples_per_shard=per_shard, sensors=sensors)
    return generate_dataset(
        GenerateRun(dataset=dataset, out=str(out), quiet=quiet, desc=desc, execution=ExecutionConfig(workers=workers))
    )


def standard_data(kind: str, quiet: bool = False, workers: int = 2) -> Path:
    """The standard ``base``/``novel`` dataset directory, generated first if missing."""
    spec = STANDARD_DATA[kind]
    out = Path(spec["out"])
    if (out / "manifest.json").is_file():
        from envs.dataset import GENERATOR_VERSION

        version = json.loads((out / "manifest.json").read_text()).get("config", {}).get("generator_version")
        if version != GENERATOR_VERSION and not quiet:
            # Still usable (labelled frames of the same buildings), but not what a fresh clone would
            # generate: say so rather than mix generators silently.
            print(
                f"note: {out} was written by dataset generator {version}, this is {GENERATOR_VERSION} "
                "(its robot drove another base controller); delete it to regenerate",
                file=sys.stderr,
            )
        return out
    print(f"generating the standard {kind} dataset in {out} (once; --data DIR uses another)", file=sys.stderr)
    generate_data(
        spec["domains"],
        spec["samples"],
        spec["seed"],
        spec["samples_per_shard"],
        out,
        f"{kind} data",
        quiet,
        spec["sensors"],
        workers,
    )
    return out


def eval_data(
    domains: str | None, data: str | None = None, quiet: bool = False, workers: int = 2
) -> tuple[Path, list[str] | None]:
    """The dataset and domain names of an evaluation.

    With ``data``: that directory, restricted to ``domains`` if given (else all it holds).
    Without: the standard novel set when the domains *are* built-in novel ones, else a cached
    set that holds every one of these domains with the same full definition (an edited domain
    file gets fresh frames), else a set generated for exactly these domains with ``workers``
    processes, cached under a key of their definitions.
    """
    from envs.domains import resolve_domains

    if data:
        return Path(data), (None if domains is None else [d.name for d in resolve_domains(domains)])
    resolved = resolve_domains(domains or "novel")
    names = [d.name for d in resolved]
    builtin = {d.name: to_dict(d) for d in resolve_domains("novel")}
    if all(builtin.get(d.name) == to_dict(d) for d in resolved):
        return standard_data("novel", quiet, workers), names
    spec = STANDARD_DATA["novel"]
    cached = _cached_set(resolved, Path(f"runs/fss/{spec['sensors']}"))
    if cached is not None:
        return cached, names
    key = hashlib.sha1(json.dumps([to_dict(d) for d in resolved], sort_keys=True).encode()).hexdigest()[:10]
    out = Path(f"runs/fss/{spec['sensors']}/eval-{key}")
    print(f"generating evaluation data for {', '.join(names)} in {out}", file=sys.stderr)
    samples = EVAL_FRAMES_PER_DOMAIN * len(names)
    generate_data(
        domains, samples, spec["seed"], spec["samples_per_shard"], out, "eval data", quiet, spec["sensors"], workers
    )
    return out, names


def _cached_set(domains, root: Path) -> Path | None:
    """A complete on-demand evaluation set under ``root`` holding all ``domains`` as defined now."""
    want = [{k: v for k, v in to_dict(d).items() if k != "source"} for d in domains]
    for manifest in sorted(root.glob("eval-*/manifest.json")):
        try:
            m = json.loads(manifest.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        cfg = m.get("config", {})
        same_recording = (
            cfg.get("sensors") == STANDARD_DATA["novel"]["sensors"]
            and cfg.get("samples_per_shard") == STANDARD_DATA["novel"]["samples_per_shard"]
            and cfg.get("samples") == EVAL_FRAMES_PER_DOMAIN * len(cfg.get("domains", ()))
        )
        # (a domain's buildings are seeded by its place in the set, so a superset's differ from a
        # dedicated set's; the report's data record names the set used)
        if m.get("status") == "complete" and same_recording and all(d in cfg.get("domain_specs", []) for d in want):
            return manifest.parent
    return None


def load_models(methods, weights: str | None) -> dict:
    """Each method's model: shipped weights, or ``<weights>/<method>.safetensors`` (a fusion variant
    ``ncl@dformer`` is the file ``ncl@dformer.safetensors``)."""
    from ncl.models import canonical_name, variant_name
    from ncl.weights import load

    models = {}
    for m in methods:
        m = canonical_name(m)
        model = load(Path(weights) / f"{m}.safetensors" if weights else m)
        if variant_name(model.config) != m:
            raise ConfigError(f"the weights given for {m!r} hold a {variant_name(model.config)!r} model")
        models[m] = model
    return models


def _methods() -> list[str]:
    from ncl.models import METHODS

    return list(METHODS)


# -- fss pretrain --------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class PretrainRun:
    """``ncl-nav fss pretrain``: episodic meta-training of one method, or of several (``--method
    ncl,vision``: one work item each on ``execution``'s backend), on the base domains."""

    pretrain: PretrainConfig = field(
        default_factory=PretrainConfig,
        metadata={
            "nested": {
                "only": ("method", "steps", "batch", "shots", "lr", "seed"),
                "help": {
                    "method": lambda: (
                        f"registered method, or several comma-separated: {', '.join(_methods())} "
                        "(<method>@<fusion> for a fusion variant)"
                    ),
                    "steps": "training steps (the shipped weights: 4000)",
                    "batch": "episodes per step",
                    "shots": "support frames per training episode",
                    "lr": "AdamW learning rate",
                },
            }
        },
    )
    data: str | None = field(
        default=None,
        metadata={"help": f"dataset directory (default: {STANDARD_DATA['base']['out']}, generated if missing)"},
    )
    domains: str | None = field(default=None, metadata={"help": "only these domains of the dataset (default: all)"})
    threads: int = field(
        default=2, metadata={"min": 1, "help": "torch CPU threads of one method in this process (several: one each)"}
    )
    execution: ExecutionConfig = field(
        default_factory=ExecutionConfig,
        metadata={"nested": {"help": {"workers": "methods pretrained at a time (processes of one torch thread)"}}},
    )
    out: str | None = field(
        default=None,
        metadata={
            "help": f"weights file or directory (default: {DEFAULT_WEIGHTS_DIR}/; `--out ncl/weights` replaces the "
            "shipped ones)"
        },
    )
    quiet: bool = field(default=False, metadata={"help": "no progress log"})

    def __post_init__(self):
        from envs.config import check_bounds

        check_bounds(self)
        if len(self.methods) > 1 and self.out and Path(self.out).suffix == ".safetensors":
            raise ConfigError(f"--out {self.out} is one file but --method names {len(self.methods)}; give a directory")
        _ = self.paths  # an unknown method fails here, before any data is generated

    @property
    def methods(self) -> list[str]:
        """The canonical methods named by ``pretrain.method`` (comma-separated, duplicates once)."""
        from ncl.models import canonical_name

        names = [m.strip() for m in self.pretrain.method.split(",") if m.strip()]
        if not names:
            raise ConfigError(f"--method {self.pretrain.method!r} names no method; valid: {', '.join(_methods())}")
        return list(dict.fromkeys(canonical_name(m) for m in names))

    @property
    def paths(self) -> dict[str, Path]:
        """The weights file each method's run writes."""
        out = {}
        for name in self.methods:
            path = Path(self.out) if self.out else Path(DEFAULT_WEIGHTS_DIR) / f"{name}.safetensors"
            out[name] = path if path.suffix == ".safetensors" else path / f"{name}.safetensors"
        return out

    @property
    def path(self) -> Path:
        """The weights file this run writes (its first method's)."""
        return next(iter(self.paths.values()))


def pretrain_weights(
    method: str,
    config: PretrainConfig,
    root: str,
    domains,
    out: str,
    quiet: bool = True,
    note: str | None = None,
    threads: int | None = None,
    command: str | None = None,
) -> dict:
    """Pretrain ``method`` on the dataset at ``root`` and write ``out`` + its provenance; the work
    item of ``fss pretrain`` and ``fss tables``, on ``threads`` torch threads (default one, as a
    work item anywhere). Resumable: an interrupted run continues from its checkpoint beside
    ``out``. Returns the summary."""
    import dataclasses

    import torch

    from ncl.data import FrameArrays
    from ncl.train import pretrain
    from ncl.weights import save

    before = torch.get_num_threads()
    torch.set_num_threads(threads or 1)  # a work item: one thread wherever it runs (see one_thread)
    config = dataclasses.replace(config, method=method)
    out = Path(out)
    data = FrameArrays(root, domains=domains, labels=False)
    checkpoint = out.with_name(f".{out.stem}.checkpoint.pt")
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        model, figures = pretrain(data, config, log=logger(quiet), checkpoint=checkpoint)
    finally:
        torch.set_num_threads(before)
    trainable, total = model.parameter_counts()
    record = pretrain_record(method, config, model, data, Path(root), domains, figures, note=note, command=command)
    save(model, out, record)
    return {
        "command": "fss pretrain",
        "out": str(out),
        "method": method,
        "seconds": figures["seconds"],
        "bytes": out.stat().st_size,
        "final_loss": figures["final_loss"],
        "final_train_miou": figures["final_train_miou"],
        "trainable": trainable,
        "total": total,
    }


def pretrain_items(
    methods: dict[str, Path], config: PretrainConfig, root: Path, domains, note: str | None = None
) -> list[WorkItem]:
    """One work item per method (key: method, settings, data, output)."""
    data = data_record(root)
    return [
        WorkItem(
            json.loads(
                json.dumps({"method": m, "pretrain": to_dict(config), "data": data, "out": str(p)}, default=str)
            ),
            "ncl_nav.experiments.fss:pretrain_weights",
            # The driver's command goes with the item: a worker's own argv is not the command.
            (m, config, str(Path(root).resolve()), domains, str(Path(p).resolve()), True, note, None, command_line()),
        )
        for m, p in methods.items()
    ]


def pretrain_method(run: PretrainRun) -> dict:
    """Pretrain ``run``'s method(s) and write weights + provenance. One method: in this process
    (progress log, ``threads``), its summary. Several: one work item each on ``run.execution``,
    ``{"command", "runs": [summary, ...]}``."""
    root = Path(run.data) if run.data else standard_data("base", run.quiet, run.execution.workers)
    paths = run.paths
    if len(paths) == 1:
        ((method, out),) = paths.items()
        return pretrain_weights(method, run.pretrain, str(root), run.domains, str(out), run.quiet, threads=run.threads)
    items = pretrain_items(paths, run.pretrain, root, run.domains)
    # No store: each weights file is the record, and a method's checkpoint resumes it.
    runs = run_items(items, run.execution, desc="pretraining", progress=not run.quiet)
    return {"command": "fss pretrain", "runs": runs}


# -- fss eval ------------------------------------------------------------------------------
_EVAL_FIELDS = {
    "only": (
        "shots",
        "seeds",
        "episodes_per_domain",
        "queries",
        "min_gap",
        "seed",
        "support",
        "yaw_offset_deg",
        "yaw_frames",
        "adapt",
        "labels",
    ),
    "flags": {"episodes_per_domain": "--episodes", "yaw_offset_deg": "--yaw-offset"},
    "help": {
        "shots": "comma-separated support sizes",
        "seeds": "independent episode samplings",
        "episodes_per_domain": "episodes (buildings) per domain and seed",
        "queries": "query frames per episode",
        "min_gap": "frames (at 10 Hz) between a support frame and any query",
        "seed": "episode-sampling base seed",
        "support": "support frames from the query's building (paper), another building of its domain, or a "
        "building of another domain (same queries in all three)",
        "yaw_offset_deg": "lidar yaw misregistration (degrees, counter-clockwise) applied at test time",
        "yaw_frames": "which scans the yaw offset turns: support and queries, or only the queries",
    },
    "sub": {
        "labels": {
            "prefix": "labels-",
            "help": {
                "kind": "how the support frames are labelled: exact masks (paper), hand-drawn polygons, "
                "or teacher pseudo labels",
                "scale": "polygon: annotation resolution relative to the image (0.5 = a half-size view)",
                "epsilon_px": "polygon: simplification tolerance in annotation pixels (Douglas-Peucker)",
                "ignore_px": "polygon: width of the ignored (255) band each side of floor/obstacle outlines",
                "brush_px": "polygon: obstacle parts thinner than this (pixels) are brushed in or missed",
                "miss_prob": "polygon: probability that such a thin part (a chair/table leg) is missed",
                "teacher": "pseudo: teacher method (an evaluated model of that name, or its shipped weights)",
                "confidence": "pseudo: pixels where the teacher is less sure than this are ignored",
            },
        },
        "adapt": {
            "help": {
                "epochs": "adaptation epochs (paper: 120)",
                "lr": "adaptation AdamW lr (paper: 6e-5)",
                "weight_decay": "adaptation AdamW weight decay (paper: 0.01)",
                "warmup_epochs": "WarmUpPolyLR warm-up epochs (paper: 5)",
                "power": "WarmUpPolyLR power (paper: 0.9)",
            }
        },
    },
}


@dataclass(frozen=True, kw_only=True)
class EvalInputs:
    """Which models and which data an evaluation or a figure uses."""

    methods: tuple[str, ...] = field(
        default=("ncl", "vision", "panet"),
        metadata={"help": "comma-separated methods (<method>@<fusion> for a fusion variant, e.g. ncl@dformer)"},
    )
    domains: str | None = field(
        default=None,
        metadata={
            "help": "query domains: names, groups or domain files (default: novel; with --data, all the data holds)"
        },
    )
    data: str | None = field(
        default=None, metadata={"help": "dataset directory (default: the standard novel set, generated if missing)"}
    )
    weights: str | None = field(default=None, metadata={"help": "directory of <method>.safetensors (default: shipped)"})
    threads: int = field(
        default=2,
        metadata={"min": 1, "help": "torch CPU threads of this process (a few-shot cell always runs on one)"},
    )
    quiet: bool = field(default=False, metadata={"help": "no progress output"})

    def __post_init__(self):
        from envs.config import check_bounds
        from ncl.models import canonical_name

        check_bounds(self)
        if not self.methods:
            raise ConfigError("methods must name at least one method, e.g. ncl,vision")
        for m in self.methods:  # unknown names fail here, before any data is generated
            canonical_name(m)

    def load(self, workers: int):
        """(models, FrameArrays, dataset root, domain names) of these inputs; missing evaluation
        data is generated with ``workers`` processes."""
        import torch

        from ncl.data import FrameArrays

        torch.set_num_threads(self.threads)
        models = load_models(self.methods, self.weights)
        root, names = eval_data(self.domains, self.data, self.quiet, workers)
        return models, FrameArrays(root, domains=names), root, names


@dataclass(frozen=True, kw_only=True)
class FssEval(EvalInputs):
    """``ncl-nav fss eval``: the few-shot protocol on novel buildings → paper-layout table + JSON.

    Each (method, seed) is one work item of ``execution`` (a local process pool or Ray), stored
    in ``<out>/cells`` as it finishes, so an interrupted evaluation resumes."""

    eval: EvalConfig = field(default_factory=EvalConfig, metadata={"nested": _EVAL_FIELDS})
    execution: ExecutionConfig = field(
        default_factory=ExecutionConfig,
        metadata={
            "nested": {
                "help": {
                    "workers": "(method, seed) cells at a time and processes generating missing data (local: "
                    "processes of one torch thread; ray: CPUs of a local cluster)"
                }
            }
        },
    )
    out: str = field(default="runs/fss", metadata={"help": "directory for fss_eval.md, fss_eval.json and cells/"})


# -- the few-shot protocol's cells on the execution layer ------------------------------------
#: Bumped when a cell's figures change for the same inputs, so stored cells are not reused.
EVAL_CELL_VERSION = 1

# A worker's last dataset and its models: consecutive cells of one sweep share them (a dataset
# is loaded whole, so only one is kept).
_DATA: dict = {}
_MODELS: dict = {}


def _worker_data(root: str, domains):
    from ncl.data import FrameArrays

    key = (root, None if domains is None else tuple(domains))
    if key not in _DATA:
        _DATA.clear()
        _DATA[key] = FrameArrays(root, domains=None if domains is None else list(domains))
    return _DATA[key]


def _worker_model(path: str):
    from ncl.weights import load

    stat = Path(path).stat()
    key = (path, stat.st_mtime_ns, stat.st_size)  # a file rewritten in place is loaded afresh
    if key not in _MODELS:
        _MODELS[key] = load(path)
    return _MODELS[key]


def release_worker_caches() -> None:
    """Drop the datasets and models cells keep (in process, after a sweep: the driver holds its own)."""
    _DATA.clear()
    _MODELS.clear()


@contextlib.contextmanager
def one_thread():
    """A cell or a pretraining item computes with one torch thread wherever it runs (a pool or Ray
    worker has one; in process the driver's setting is restored after), so a stored result does
    not depend on where it was made: float reductions differ between thread counts."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def eval_cell(name: str, weights: str, root: str, domains, config: EvalConfig, seed: int, teacher: str | None) -> dict:
    """Work item: :func:`ncl.evaluate.evaluate_seed` of the model in ``weights`` (labelled
    ``name``) on seed ``seed``, the data and weights read from paths every worker sees."""
    from ncl.evaluate import evaluate_seed

    data = _worker_data(root, domains)
    with one_thread():
        return evaluate_seed(
            name, _worker_model(weights), data, config, seed, _worker_model(teacher) if teacher else None
        )


def weights_paths(methods, weights: str | None) -> dict[str, str]:
    """The weights file (absolute) of each method as :func:`load_models` reads it."""
    from ncl.models import canonical_name
    from ncl.weights import shipped_path

    out = {}
    for m in methods:
        m = canonical_name(m)
        out[m] = str((Path(weights) / f"{m}.safetensors" if weights else shipped_path(m)).resolve())
    return out


def teacher_path(config: EvalConfig, paths: dict[str, str]) -> str | None:
    """The ``pseudo`` label model's teacher as a weights file: an evaluated model's, else the
    shipped weights or the file of that name (as :func:`ncl.evaluate.resolve_teacher` finds it)."""
    from ncl.models import canonical_name
    from ncl.weights import shipped_path

    if config.labels.kind != "pseudo":
        return None
    name = config.labels.teacher
    if name in paths:
        return paths[name]
    try:
        canon = canonical_name(name)
    except KeyError:
        canon = None
    if canon in paths:
        return paths[canon]
    path = shipped_path(name) if canon else Path(name)
    if not path.is_file():
        raise ConfigError(f"labels.teacher = {name!r}: no weights file {path}")
    return str(path.resolve())


def cell_items(
    paths: dict[str, str], root: Path, names, config: EvalConfig, cells: list[tuple[str, int]]
) -> list[WorkItem]:
    """One work item per (method, seed) cell of ``config``, keyed by the weights' and teacher's
    sha256, the data and the evaluation settings (so a store reuses a cell only for the same
    inputs)."""
    from ncl_nav.experiments.provenance import file_sha256

    teacher = teacher_path(config, paths)
    common = {
        "version": EVAL_CELL_VERSION,
        "data": {"record": data_record(root), "domains": names},
        "eval": to_dict(config),
        "teacher": file_sha256(teacher) if teacher else None,
    }
    shas = {n: file_sha256(paths[n]) for n in dict.fromkeys(n for n, _ in cells)}
    return [
        WorkItem(
            json.loads(json.dumps({**common, "method": n, "weights": shas[n], "seed": s}, default=str)),
            "ncl_nav.experiments.fss:eval_cell",
            (n, paths[n], str(Path(root).resolve()), names, config, s, teacher),
        )
        for n, s in cells
    ]


def cell_runner(
    paths: dict[str, str],
    root: Path,
    names,
    config: EvalConfig,
    execution: ExecutionConfig | None,
    store: Path | None,
    progress: bool = True,
) -> Callable[[list[tuple[str, int]]], list[dict]]:
    """The ``run_cells`` of :func:`ncl.evaluate.evaluate`: its cells as one sweep of
    :func:`cell_items` on ``execution``'s backend, kept in ``store``."""

    def run(cells: list[tuple[str, int]]) -> list[dict]:
        items = cell_items(paths, root, names, config, cells)
        try:
            return run_items(items, execution, store=store, desc="cells", progress=progress)
        finally:
            release_worker_caches()

    return run


def fss_eval(run: FssEval) -> dict:
    """Run the few-shot protocol; writes ``fss_eval.md`` and ``fss_eval.json``; returns the report."""
    from ncl.evaluate import evaluate
    from ncl.tables import markdown

    models, data, root, names = run.load(run.execution.workers)
    paths = weights_paths(run.methods, run.weights)
    runner = cell_runner(paths, root, names, run.eval, run.execution, Path(run.out) / "cells", not run.quiet)
    report = evaluate(models, data, run.eval, log=logger(run.quiet), run_cells=runner)
    report["data"] = data_record(root)
    # Where the cells ran: adaptation and inference times are per cell, on one torch thread each.
    report["execution"] = {
        "backend": run.execution.backend,
        "workers": run.execution.workers,
        "threads_per_cell": 1,
    }
    report["adapt"] = to_dict(run.eval.adapt)
    out = Path(run.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fss_eval.md").write_text(markdown(report) + "\n")
    (out / "fss_eval.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


# -- fss figure ----------------------------------------------------------------------------
LAYOUTS = ("methods", "fig5")


@dataclass(frozen=True, kw_only=True)
class FssFigure(EvalInputs):
    """``ncl-nav fss figure``: a qualitative PNG (RGB | scan | predictions | ground truth)."""

    methods: tuple[str, ...] = field(
        default=(), metadata={"help": f"models (default: vision,ncl for methods; {','.join(FIG5_METHODS)} for fig5)"}
    )
    layout: str = field(
        default="methods",
        metadata={
            "choices": LAYOUTS,
            "help": (
                "methods: a column per method beside a polar scan plot; fig5: the paper's Fig. 5, RGB | depth vector "
                "with "
                "the camera FOV | three models (no depth & no NCL, depth only, full) | ground truth"
            ),
        },
    )
    rows: int = field(default=4, metadata={"min": 1, "help": "frames (rows)"})
    seed: int = field(default=0, metadata={"min": 0, "help": "support-frame choice"})
    workers: int = field(default=2, metadata={"min": 1, "help": "processes generating evaluation data on demand"})
    out: str = field(default="runs/fss/qualitative.png", metadata={"help": "output PNG"})

    def __post_init__(self):
        if not self.methods:
            object.__setattr__(self, "methods", FIG5_METHODS if self.layout == "fig5" else ("vision", "ncl"))
        super().__post_init__()
        if self.layout == "fig5" and len(self.methods) != 3:
            raise ConfigError(
                f"--layout fig5 needs three methods (no depth & no NCL, depth only, full), got "
                f"{len(self.methods)}: default {','.join(FIG5_METHODS)}"
            )


def fss_figure(run: FssFigure) -> dict:
    """Write the figure; returns its summary (frames, out)."""
    from ncl.qualitative import fig5_figure, qualitative_figure

    models, data, _, _ = run.load(run.workers)
    if run.layout == "fig5":
        return fig5_figure(*models.values(), data, run.out, rows=run.rows, seed=run.seed)
    return qualitative_figure(models, data, run.out, rows=run.rows, seed=run.seed)


# -- fss table / orderings -----------------------------------------------------------------
def load_eval_report(path: str | Path) -> dict:
    """A saved ``fss_eval.json`` (a bad file is a one-line error)."""
    path = Path(path)
    try:
        report = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"cannot read the eval report {path}: {exc}") from None
    if (
        not isinstance(report, dict)
        or not isinstance(report.get("results"), dict)
        or not isinstance(report.get("shots"), list)
    ):
        raise ConfigError(f"{path} is not an `ncl-nav fss eval` report (no results/shots)")
    return report


@dataclass(frozen=True, kw_only=True)
class Orderings:
    """``ncl-nav fss orderings``: the paper's orderings checked on ``fss tables`` reports."""

    reports: tuple[str, ...] = field(
        metadata={"positional": True, "nargs": "+", "help": "fss tables output directories or <table>.json files"}
    )
    out: str | None = field(default=None, metadata={"help": "also write the Markdown table here"})

    def __post_init__(self):
        from envs.config import check_bounds

        check_bounds(self)


def check_paper_orderings(run: Orderings) -> dict:
    """Each claim of the paper, checked with paired per-seed differences; writes ``out`` if set."""
    from ncl.orderings import check_orderings, load_reports, orderings_markdown

    claims = check_orderings(load_reports(run.reports))
    if not claims:
        raise ConfigError(f"no main, depth, contrastive or pooling table in {', '.join(run.reports)}")
    text = orderings_markdown(claims)
    if run.out:
        Path(run.out).parent.mkdir(parents=True, exist_ok=True)
        Path(run.out).write_text(text + "\n")
    return {
        "command": "fss orderings",
        "claims": claims,
        "held": sum(c["held"] for c in claims),
        "total": len(claims),
        "markdown": text,
        "out": run.out,
    }
