"""``ncl-nav fss``: pretrain and evaluate the few-shot segmenters.

``fss pretrain --method ncl`` meta-trains one method on the base domains and writes
safetensors weights + provenance; ``fss eval`` runs the few-shot protocol on novel
buildings and prints the paper-layout table. Without ``--data`` both use a standard
dataset under ``runs/fss/`` and generate it first if it is missing (deterministic: the
same seed gives the same frames on any machine), so the bare commands work from a clean
checkout on the shipped weights.

``fss tables --table all|main|depth|contrastive|pooling|misregistration|cross`` builds the
paper's tables (:data:`ncl.evaluate.TABLES`): it lists each table's methods (``<method>@<fusion>``
for a fusion other than the method's own, :mod:`ncl.models`), takes their weights from
``--weights-dir`` or the shipped ones (when their pretraining matches the requested one) and
pretrains the missing ones into ``--weights-dir``, evaluates every row once (rows shared by
several tables are evaluated once and reused) and writes ``<table>.md`` and ``<table>.json``
with our numbers beside the paper's (:data:`ncl.evaluate.PAPER`). ``--plan`` only prints what
would be used and trained.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
from pathlib import Path

#: The standard datasets (the ``dataset generate`` arguments that make them).
STANDARD_DATA = {
    "base": {"domains": "base", "samples": 12000, "seed": 10, "samples_per_shard": 200, "out": "runs/fss/base"},
    "novel": {"domains": "novel", "samples": 3000, "seed": 20, "samples_per_shard": 200, "out": "runs/fss/novel"},
}


def standard_data(kind: str, quiet: bool = False) -> Path:
    """The standard ``base``/``novel`` dataset directory, generated first if missing."""
    spec = STANDARD_DATA[kind]
    out = Path(spec["out"])
    if (out / "manifest.json").is_file():
        return out
    print(f"generating the standard {kind} dataset in {out} (once; --data DIR uses another)", file=sys.stderr)
    _generate(spec["domains"], spec["samples"], spec["seed"], spec["samples_per_shard"], out, f"{kind} data", quiet)
    return out


def _generate(domains: str, samples: int, seed: int, per_shard: int, out: Path, desc: str, quiet: bool) -> None:
    """Generate a dataset with a progress bar (both on-demand datasets go through here)."""
    from tqdm import tqdm

    from envs.dataset import DatasetConfig, generate

    config = DatasetConfig(domains=domains, samples=samples, seed=seed, samples_per_shard=per_shard)
    with tqdm(total=config.samples, unit="sample", desc=desc, disable=quiet, file=sys.stderr) as bar:
        generate(config, out, workers=2, progress=bar.update)


def data_record(root: Path) -> dict:
    """What a provenance record says about a dataset: its generation config and size."""
    manifest = json.loads((Path(root) / "manifest.json").read_text())
    cfg = manifest["config"]
    w, h = cfg.get("resolution", (160, 120))
    regenerate = (f"ncl-nav dataset generate --domains {','.join(cfg['domains'])} --samples {manifest['total_samples']} "
                  f"--samples-per-shard {cfg['samples_per_shard']} --seed {cfg['seed']} --resolution {w}x{h} "
                  f"--out {root}")
    return {"path": str(root), "domains": cfg.get("domains"), "samples": manifest["total_samples"],
            "seed": cfg.get("seed"), "samples_per_shard": cfg.get("samples_per_shard"),
            "resolution": cfg.get("resolution"), "shards": len(manifest["shards"]), "regenerate": regenerate}


def _pretrain_record(method: str, config, model, data, root: Path, domains, figures: dict, note: str | None = None) -> dict:
    """The provenance JSON written beside pretrained weights."""
    import torch

    from envs.config import to_dict

    trainable, total = model.parameter_counts()
    record = {
        "method": method,
        "command": "ncl-nav " + " ".join(sys.argv[1:]) if sys.argv and "ncl-nav" in sys.argv[0] else None,
        "pretrain": to_dict(config), "model": model.config.to_dict(), "data": data_record(root),
        "data_domains": domains, "frames": len(data),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": f"{platform.machine()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}",
        "params": {"trainable": trainable, "total": total}, "figures": figures,
    }
    if note:
        record["note"] = note
    return record


def cmd_pretrain(args: argparse.Namespace) -> None:
    import torch

    from ncl.data import FrameArrays
    from ncl.models import canonical_name
    from ncl.train import PretrainConfig, pretrain
    from ncl.weights import save

    args.method = canonical_name(args.method)  # ncl@cmx → ncl; unknown names fail here
    config = PretrainConfig(method=args.method, steps=args.steps, batch=args.batch, shots=args.shots, lr=args.lr,
                            seed=args.seed)  # bad values fail here, before any data is generated
    torch.set_num_threads(args.threads)
    root = Path(args.data) if args.data else standard_data("base", args.quiet)
    data = FrameArrays(root, domains=args.domains, labels=False)
    log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    model, figures = pretrain(data, config, log=log)
    out = Path(args.out) if args.out else Path("runs/fss/weights") / f"{args.method}.safetensors"
    if out.suffix != ".safetensors":
        out = out / f"{args.method}.safetensors"
    trainable, total = model.parameter_counts()
    save(model, out, _pretrain_record(args.method, config, model, data, root, args.domains, figures))
    lines = [f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) and {out.with_suffix('.json').name}: "
             f"{figures['seconds']:.0f} s, final loss {figures['final_loss']:.4f}, "
             f"train mIoU {100 * figures['final_train_miou']:.2f}, params {trainable}/{total}"]
    from ncl_nav.cli import _emit

    _emit(args, {"command": "fss pretrain", "out": str(out), "method": args.method, "seconds": figures["seconds"],
                 "final_loss": figures["final_loss"], "final_train_miou": figures["final_train_miou"],
                 "trainable": trainable, "total": total}, lines)


def eval_data(domains: str | None, data: str | None = None, quiet: bool = False) -> tuple[Path, list[str] | None]:
    """The dataset and domain names for ``--data``/``--domains``.

    With ``--data``: that directory, restricted to ``--domains`` if given (else all it holds).
    Without: the standard novel set when the domains *are* the built-in novel ones, else a set
    generated for exactly these domains, cached under a key of their full definitions (an
    edited domain file gets fresh frames).
    """
    import hashlib

    from envs.config import to_dict
    from envs.domains import resolve_domains

    if data:
        return Path(data), (None if domains is None else [d.name for d in resolve_domains(domains)])
    resolved = resolve_domains(domains or "novel")
    names = [d.name for d in resolved]
    builtin = {d.name: to_dict(d) for d in resolve_domains("novel")}
    if all(builtin.get(d.name) == to_dict(d) for d in resolved):
        return standard_data("novel", quiet), names
    key = hashlib.sha1(json.dumps([to_dict(d) for d in resolved], sort_keys=True).encode()).hexdigest()[:10]
    out = Path(f"runs/fss/eval-{key}")
    if not (out / "manifest.json").is_file():
        spec = STANDARD_DATA["novel"]
        print(f"generating evaluation data for {', '.join(names)} in {out}", file=sys.stderr)
        _generate(domains, 1000 * len(names), spec["seed"], spec["samples_per_shard"], out, "eval data", quiet)
    return out, names


def load_models(methods: list[str], weights: str | None) -> dict:
    """Each method's model: shipped weights, or ``<weights>/<method>.safetensors`` (a fusion variant
    ``ncl@dformer`` is the file ``ncl@dformer.safetensors``)."""
    from ncl.models import canonical_name, variant_name
    from ncl.weights import load

    models = {}
    for m in methods:
        m = canonical_name(m)
        model = load(Path(weights) / f"{m}.safetensors" if weights else m)
        if variant_name(model.config) != m:
            raise ValueError(f"the weights given for {m!r} hold a {variant_name(model.config)!r} model")
        models[m] = model
    return models


def _split(text: str, kind: type = str) -> list:
    try:
        return [kind(x.strip()) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"could not parse {text!r} as a comma-separated list of {kind.__name__}") from None


def cmd_eval(args: argparse.Namespace) -> None:
    import torch

    from envs.config import to_dict
    from ncl.adapt import AdaptConfig
    from ncl.data import FrameArrays
    from ncl.evaluate import EvalConfig, evaluate, markdown

    shots = _split(args.shots, int)
    if not shots or min(shots) < 1:
        raise ValueError(f"--shots {args.shots!r} must list positive integers, e.g. 1,5")
    adapt_config = AdaptConfig(epochs=args.epochs, lr=args.lr, weight_decay=args.weight_decay,
                               warmup_epochs=args.warmup_epochs, power=args.power)
    config = EvalConfig(shots=tuple(shots), seeds=args.seeds, episodes_per_domain=args.episodes,
                        queries=args.queries, seed=args.seed, min_gap=args.min_gap, adapt=adapt_config,
                        support=args.support, yaw_offset_deg=args.yaw_offset, yaw_frames=args.yaw_frames)
    torch.set_num_threads(args.threads)
    models = load_models(_split(args.methods), args.weights)
    root, names = eval_data(args.domains, args.data, args.quiet)
    data = FrameArrays(root, domains=names)
    log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    report = evaluate(models, data, config, log=log)
    report["data"] = data_record(root)
    report["adapt"] = to_dict(config.adapt)
    table = markdown(report)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fss_eval.md").write_text(table + "\n")
    (out / "fss_eval.json").write_text(json.dumps(report, indent=2) + "\n")
    from ncl_nav.cli import _emit

    _emit(args, {"command": "fss eval", **report}, [table, f"\nwrote {out / 'fss_eval.md'} and fss_eval.json"])


FIG5_METHODS = "vision_p2p,ncl_p2p,ncl"


def cmd_figure(args: argparse.Namespace) -> None:
    import torch

    from ncl.data import FrameArrays
    from ncl.qualitative import fig5_figure, qualitative_figure

    if args.rows < 1:
        raise ValueError(f"--rows {args.rows} must be at least 1")
    methods = _split(args.methods or (FIG5_METHODS if args.layout == "fig5" else "vision,ncl"))
    if args.layout == "fig5" and len(methods) != 3:
        raise ValueError(f"--layout fig5 needs three --methods (no depth & no NCL, depth only, full), "
                         f"got {len(methods)}: default {FIG5_METHODS}")
    torch.set_num_threads(args.threads)
    models = load_models(methods, args.weights)
    root, names = eval_data(args.domains, args.data, args.quiet)
    data = FrameArrays(root, domains=names)
    if args.layout == "fig5":
        result = fig5_figure(*models.values(), data, args.out, rows=args.rows, seed=args.seed)
    else:
        result = qualitative_figure(models, data, args.out, rows=args.rows, seed=args.seed)
    from ncl_nav.cli import _emit

    _emit(args, {"command": "fss figure", **result}, [f"wrote {args.out} ({len(result['frames'])} frames)"])


def cmd_table(args: argparse.Namespace) -> None:
    from ncl.evaluate import markdown

    path = Path(args.report)
    try:
        report = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read the eval report {path}: {exc}") from None
    if not isinstance(report, dict) or not isinstance(report.get("results"), dict) \
            or not isinstance(report.get("shots"), list):
        raise ValueError(f"{path} is not an `ncl-nav fss eval` report (no results/shots)")
    print(markdown(report))


# -- fss tables ---------------------------------------------------------------------------------

#: PretrainConfig fields that must agree for weights to be reused in a table (not method / log_every).
_PRETRAIN_KEYS = ("steps", "batch", "shots", "lr", "weight_decay", "warmup", "flip", "jitter", "seed")
_DATA_KEYS = ("domains", "samples", "seed", "resolution")


def table_rows(spec, fusion_mode: str) -> list[tuple[str, str]]:
    """(canonical method, label) rows of a table. ``fusion_mode`` "paper": the main table on CMX
    and DFormer, the others on DFormer (as the paper's ablations); "cmx"/"dformer": all on that one.
    A method without lidar (vision) appears once."""
    from ncl.models import with_fusion

    fusions = (("cmx", "dformer") if spec.name == "main" else ("dformer",)) if fusion_mode == "paper" \
        else (fusion_mode,)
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
        out += [f"base data {k} {have.get(k)!r} (want {base[k]!r})" for k in _DATA_KEYS
                if have.get(k) is not None and base.get(k) is not None and _as_list(have[k]) != _as_list(base[k])]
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

    def __init__(self, weights_dir: Path, want: dict, base_root: Path | None, base_domains, shipped: bool,
                 resolution: tuple[int, int] | None, beams: int | None, log, quiet: bool):
        self.dir, self.want, self.base_root, self.base_domains = Path(weights_dir), want, base_root, base_domains
        self.shipped, self.resolution, self.beams, self.log, self.quiet = shipped, resolution, beams, log, quiet
        manifest = _manifest(base_root) if base_root else None
        self.base_record = data_record(base_root) if manifest else None
        self._base_data = None
        self.used: dict[str, dict] = {}

    def plan(self, name: str) -> dict:
        """Where ``name``'s weights would come from: {"source", "path", "why"} (loads no data)."""
        from ncl.weights import load, provenance, shipped_path

        path = self.dir / f"{name}.safetensors"
        if path.is_file():
            bad = _mismatches(provenance(path), self.want, self.base_record)
            return {"source": "weights-dir", "path": str(path),
                    "why": f"pretrained differently from this run: {', '.join(bad)}" if bad else ""}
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

        where = self.plan(name)
        if where["source"] == "pretrain":
            model = self._pretrain(name, Path(where["path"]))
        else:
            model = load(where["path"])
            if variant_name(model.config) != name:
                raise ValueError(f"{where['path']} holds a {variant_name(model.config)!r} model, not {name!r}")
            if where["source"] == "weights-dir" and where["why"]:
                raise ValueError(f"{where['path']} was {where['why']}; pass matching --steps/--batch/..., "
                                 "another --weights-dir, or delete it")
        cfg = model.config
        if self.resolution and ((cfg.width, cfg.height) != tuple(self.resolution) or cfg.num_beams != self.beams):
            raise ValueError(f"{where['path']} is a {cfg.width}x{cfg.height}, {cfg.num_beams}-beam model; the evaluation "
                             f"data is {self.resolution[0]}x{self.resolution[1]} with {self.beams} beams")
        prov = provenance(where["path"])
        fig = prov.get("figures") or {}
        self.used[name] = {"source": where["source"], "path": where["path"],
                           "pretrain_steps": (prov.get("pretrain") or {}).get("steps"),
                           "pretrain_seconds": fig.get("seconds")}
        return model

    def _pretrain(self, name: str, out: Path):
        from ncl.data import FrameArrays
        from ncl.train import PretrainConfig, pretrain
        from ncl.weights import save

        if self._base_data is None:
            root = self.base_root = self.base_root or standard_data("base", self.quiet)
            self._base_data = FrameArrays(root, domains=self.base_domains, labels=False)
            self.base_record = data_record(root)
            if self.resolution and self._base_data.resolution != tuple(self.resolution):
                raise ValueError(f"the base data {root} is {self._base_data.resolution[0]}x"
                                 f"{self._base_data.resolution[1]} but the evaluation data "
                                 f"{self.resolution[0]}x{self.resolution[1]}; generate both at one resolution")
        config = PretrainConfig(method=name, **self.want)
        self.log(f"pretraining {name} ({config.steps} steps × {config.batch} episodes) → {out}")
        model, figures = pretrain(self._base_data, config, log=self.log)
        save(model, out, _pretrain_record(name, config, model, self._base_data, self.base_root, self.base_domains,
                                          figures, note="pretrained on demand by `ncl-nav fss tables`"))
        return model


def _table_names(text: str) -> list[str]:
    from ncl.evaluate import TABLES

    names = _split(text)
    if "all" in names:
        return list(TABLES)
    unknown = [n for n in names if n not in TABLES]
    if unknown or not names:
        raise ValueError(f"unknown --table {', '.join(unknown) or text!r}; valid: all, {', '.join(TABLES)}")
    return list(dict.fromkeys(names))


def cmd_tables(args: argparse.Namespace) -> None:
    import dataclasses

    import torch

    from envs.config import to_dict
    from ncl.adapt import AdaptConfig
    from ncl.data import FrameArrays
    from ncl.evaluate import SUPPORTS, TABLES, EvalConfig, evaluate, paper_row, sample_episodes, table_markdown
    from ncl.models import with_fusion
    from ncl.train import PretrainConfig

    tables = _table_names(args.table)
    shots_override = tuple(_split(args.shots, int)) if args.shots else None
    if shots_override is not None and (not shots_override or min(shots_override) < 1):
        raise ValueError(f"--shots {args.shots!r} must list positive integers, e.g. 1,5")
    yaw_offsets = _split(args.yaw_offsets, float)
    if not yaw_offsets:
        raise ValueError("--yaw-offsets must list at least one offset, e.g. 0,5,10,20")
    shots_of = {t: shots_override or TABLES[t].shots for t in tables}
    for t in tables:  # yaw and support tables are 1-shot columns
        if TABLES[t].kind != "plain":
            shots_of[t] = (1,)
    draw = max(max(v) for v in shots_of.values())
    adapt_config = AdaptConfig(epochs=args.epochs, lr=args.lr)
    base_eval = EvalConfig(shots=(1,), seeds=args.seeds, episodes_per_domain=args.episodes, queries=args.queries,
                           seed=args.seed, min_gap=args.min_gap, adapt=adapt_config, support_draw=draw,
                           yaw_frames=args.yaw_frames)
    for y in yaw_offsets:  # bad values fail here, before any data or training
        dataclasses.replace(base_eval, yaw_offset_deg=y)
    want = {k: v for k, v in to_dict(PretrainConfig(steps=args.steps, batch=args.batch, shots=args.pretrain_shots,
                                                    lr=args.pretrain_lr, seed=args.pretrain_seed)).items()
            if k in _PRETRAIN_KEYS}
    abl_fusion = "dformer" if args.fusion == "paper" else args.fusion
    rows_of = {t: table_rows(TABLES[t], args.fusion) for t in tables}
    fig_methods = [with_fusion(m, abl_fusion) for m in _split(FIG5_METHODS)] if args.figure else []
    methods = list(dict.fromkeys([m for t in tables for m, _ in rows_of[t]] + fig_methods))
    log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    torch.set_num_threads(args.threads)

    if args.figure_rows < 1:
        raise ValueError(f"--figure-rows {args.figure_rows} must be at least 1")
    standard_base = Path(STANDARD_DATA["base"]["out"])
    base_root = Path(args.base_data) if args.base_data else standard_base if _manifest(standard_base) else None
    if args.plan:
        eval_root = Path(args.data) if args.data else Path(STANDARD_DATA["novel"]["out"])
        man = _manifest(eval_root)
        res = tuple(man["config"].get("resolution", (160, 120))) if man else None
        store = WeightStore(Path(args.weights_dir), want, base_root, args.base_domains, not args.no_shipped, res,
                            None, log, args.quiet)
        plans = {m: store.plan(m) for m in methods}
        lines = []
        for t in tables:
            lines.append(f"{t}: {TABLES[t].title} — shots {','.join(map(str, shots_of[t]))}")
            for m, label in rows_of[t]:
                p = plans[m]
                lines.append(f"  {m:<20} {label:<32} {p['source']:<11} {p['path']}" + (f"  ({p['why']})" if p["why"] else ""))
        todo = [m for m in methods if plans[m]["source"] == "pretrain"]
        lines.append(f"to pretrain ({args.steps} steps × {args.batch} episodes each): {', '.join(todo) or 'nothing'}")
        _emit_fss(args, {"command": "fss tables --plan", "tables": {t: [m for m, _ in rows_of[t]] for t in tables},
                         "weights": plans, "to_pretrain": todo}, lines)
        return

    root, names = eval_data(args.domains, args.data, args.quiet)
    data = FrameArrays(root, domains=names)
    store = WeightStore(Path(args.weights_dir), want, base_root, args.base_domains, not args.no_shipped,
                        data.resolution, int(data.scan.shape[1]), log, args.quiet)
    models = {m: store.get(m) for m in methods}

    cache: dict[tuple, dict] = {}  # (method, support, yaw, yaw_frames) → {shot: row}
    episodes_per_seed = len(sample_episodes(data, base_eval, 0))

    def rows_for(name: str, shots, support: str = "same", yaw: float = 0.0) -> dict:
        key = (name, support, yaw, args.yaw_frames if yaw else "all")
        have = cache.setdefault(key, {})
        missing = tuple(k for k in shots if k not in have)
        if missing:
            config = dataclasses.replace(base_eval, shots=missing, support=support, yaw_offset_deg=yaw)
            log(f"evaluating {name}: {','.join(map(str, missing))}-shot, support {support}, yaw {yaw:g}°")
            rep = evaluate({name: models[name]}, data, config, log=log)
            have.update(rep["results"][name])
        return {str(k): have[k] for k in shots}

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written, texts = {}, []
    for t in tables:
        spec = TABLES[t]
        settings = ["same"] if spec.kind == "plain" else yaw_offsets if spec.kind == "yaw" else list(SUPPORTS)
        rows = []
        for name, label in rows_of[t]:
            if spec.kind == "plain":
                results = {"same": rows_for(name, shots_of[t])}
            elif spec.kind == "yaw":
                results = {str(y): rows_for(name, (1,), yaw=y) for y in yaw_offsets}
            else:
                results = {sup: rows_for(name, (1,), support=sup) for sup in SUPPORTS}
            rows.append({"method": name, "label": label, "results": results,
                         "paper": paper_row(name, t) if spec.kind == "plain" else None, "weights": store.used[name]})
        report = {
            "table": t, "spec": {**dataclasses.asdict(spec), "shots": list(shots_of[t])}, "fusion_mode": args.fusion,
            "settings": settings, "rows": rows,
            "protocol": {"data": f"{data_record(root)['path']} ({', '.join(sorted(set(data.domain.tolist())))}, "
                                 f"{len(data)} frames)",
                         "seeds": args.seeds, "episodes_per_seed": episodes_per_seed,
                         "queries_per_episode": args.queries, "epochs": args.epochs, "adapt": to_dict(adapt_config),
                         "support_draw": draw, "min_gap": args.min_gap, "seed": args.seed, "yaw_frames": args.yaw_frames,
                         "pretrain_steps": args.steps, "pretrain_batch": args.batch, "pretrain": want},
            "data": data_record(root), "base_data": store.base_record,
        }
        text = table_markdown(report)
        (out / f"{t}.md").write_text(text + "\n")
        (out / f"{t}.json").write_text(json.dumps(report, indent=2) + "\n")
        written[t] = {"md": str(out / f"{t}.md"), "json": str(out / f"{t}.json")}
        texts.append(text)
    summary = {"command": "fss tables", "tables": written, "weights": store.used, "out": str(out)}
    lines = texts + [f"\nwrote {', '.join(f'{t}.md/.json' for t in written)} to {out}"]
    if args.figure:
        from ncl.qualitative import fig5_figure

        fig = fig5_figure(*(models[m] for m in fig_methods), data, args.figure, rows=args.figure_rows,
                          seed=args.seed, adapt_config=adapt_config)
        summary["figure"] = fig
        lines.append(f"wrote {args.figure} (Fig. 5 layout: {', '.join(fig_methods)})")
    _emit_fss(args, summary, lines)


def _emit_fss(args, summary: dict, lines) -> None:
    from ncl_nav.cli import _emit

    _emit(args, summary, lines)


def _add_tables_parser(fss_sub) -> None:
    from ncl_nav.cli import _add_common

    tb = fss_sub.add_parser("tables", help="the paper's tables (main, depth, contrastive, pooling, misregistration, "
                            "cross): pretrain what is missing, evaluate, Markdown + JSON beside the paper's numbers")
    tb.add_argument("--table", default="all", help="comma-separated: all, main, depth, contrastive, pooling, "
                    "misregistration, cross")
    tb.add_argument("--fusion", choices=("paper", "cmx", "dformer"), default="paper",
                    help="paper: main table on CMX and DFormer, all others on DFormer (as the paper's ablations); "
                    "cmx/dformer: every table on that fusion (cmx reuses the shipped ncl/vision/panet weights)")
    tb.add_argument("--weights-dir", default="runs/fss/weights", help="where weights are read and pretrained into")
    tb.add_argument("--no-shipped", action="store_true", help="never use the shipped ncl/weights")
    tb.add_argument("--plan", action="store_true", help="print each table's methods and where their weights come "
                    "from (weights-dir, shipped, pretrain), then stop")
    tb.add_argument("--data", default=None, help="evaluation dataset (default: the standard novel set)")
    tb.add_argument("--domains", default=None, help="evaluation domains (as fss eval)")
    tb.add_argument("--base-data", default=None, help="pretraining dataset (default: the standard base set, generated "
                    "if a pretraining is needed)")
    tb.add_argument("--base-domains", default=None, help="only these domains of the pretraining data")
    tb.add_argument("--steps", type=int, default=4000, help="pretraining steps (the shipped weights: 4000)")
    tb.add_argument("--batch", type=int, default=8, help="pretraining episodes per step")
    tb.add_argument("--pretrain-shots", type=int, default=1, help="support frames per pretraining episode")
    tb.add_argument("--pretrain-lr", type=float, default=1e-3, help="pretraining AdamW learning rate")
    tb.add_argument("--pretrain-seed", type=int, default=0)
    tb.add_argument("--shots", default=None, help="support sizes of the plain tables (default: each table's, "
                    "main 1,5, ablations 1); misregistration and cross are 1-shot")
    tb.add_argument("--seeds", type=int, default=5, help="independent episode samplings")
    tb.add_argument("--episodes", type=int, default=2, help="episodes (buildings) per domain and seed")
    tb.add_argument("--queries", type=int, default=40, help="query frames per episode")
    tb.add_argument("--min-gap", type=int, default=10, help="frames between a support frame and any query")
    tb.add_argument("--epochs", type=int, default=120, help="adaptation epochs (paper: 120)")
    tb.add_argument("--lr", type=float, default=6e-5, help="adaptation AdamW lr (paper: 6e-5)")
    tb.add_argument("--seed", type=int, default=0, help="episode-sampling base seed")
    tb.add_argument("--yaw-offsets", default="0,5,10,20", help="misregistration table: lidar yaw offsets (degrees, "
                    "counter-clockwise) applied at test time")
    tb.add_argument("--yaw-frames", choices=("all", "query"), default="all",
                    help="which scans a yaw offset turns: all (support and queries) or only the queries")
    tb.add_argument("--figure", default=None, help="also write the Fig. 5 layout (vision_p2p, ncl_p2p, ncl on the "
                    "ablation fusion) to this PNG")
    tb.add_argument("--figure-rows", type=int, default=4, help="rows of --figure")
    tb.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    tb.add_argument("--out", default="runs/fss/tables", help="directory for <table>.md and <table>.json")
    tb.add_argument("--quiet", action="store_true", help="no progress output")
    _add_common(tb)
    tb.set_defaults(func=cmd_tables)


def _add_eval_inputs(p: argparse.ArgumentParser, methods: str) -> None:
    """The options ``fss eval`` and ``fss figure`` share: which models, which data."""
    from ncl_nav.cli import _add_common

    p.add_argument("--methods", default=methods, help="comma-separated methods (<method>@<fusion> for a "
                   "fusion variant, e.g. ncl@dformer)")
    p.add_argument("--domains", default=None, help="query domains: names, groups or domain files "
                   "(default: novel; with --data, all the data holds)")
    p.add_argument("--data", default=None, help="dataset directory (default: the standard novel set, "
                   "generated if missing)")
    p.add_argument("--weights", default=None, help="directory of <method>.safetensors (default: shipped)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    _add_common(p)


def add_parser(sub) -> None:
    """Add ``fss pretrain`` and ``fss eval`` to the top-level subparsers."""
    from ncl_nav.cli import _add_common

    fss = sub.add_parser("fss", help="pretrain and evaluate the few-shot segmenters (NCL, vision, PANet, ...)")
    fss_sub = fss.add_subparsers(dest="action", required=True, metavar="ACTION")
    pt = fss_sub.add_parser("pretrain", help="episodic meta-training on the base domains → safetensors weights")
    pt.add_argument("--method", default="ncl", help="registered method (ncl, vision, panet, ...)")
    pt.add_argument("--data", default=None, help=f"dataset directory (default: {STANDARD_DATA['base']['out']}, "
                    "generated if missing)")
    pt.add_argument("--domains", default=None, help="only these domains of the dataset (default: all it holds)")
    pt.add_argument("--steps", type=int, default=2500, help="training steps")
    pt.add_argument("--batch", type=int, default=8, help="episodes per step")
    pt.add_argument("--shots", type=int, default=1, help="support frames per training episode")
    pt.add_argument("--lr", type=float, default=1e-3, help="AdamW learning rate")
    pt.add_argument("--seed", type=int, default=0)
    pt.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    pt.add_argument("--out", default=None, help="weights file or directory (default: runs/fss/weights/; "
                    "`--out ncl/weights` replaces the shipped ones)")
    pt.add_argument("--quiet", action="store_true", help="no progress log")
    _add_common(pt)
    pt.set_defaults(func=cmd_pretrain)

    ev = fss_sub.add_parser("eval", help="few-shot protocol on novel buildings → paper-layout table + JSON")
    _add_eval_inputs(ev, "ncl,vision,panet")
    ev.add_argument("--shots", default="1,5", help="comma-separated support sizes")
    ev.add_argument("--seeds", type=int, default=5, help="independent episode samplings")
    ev.add_argument("--episodes", type=int, default=2, help="episodes (buildings) per domain and seed")
    ev.add_argument("--queries", type=int, default=40, help="query frames per episode")
    ev.add_argument("--min-gap", type=int, default=10, help="frames (at 10 Hz) between a support frame and any query")
    ev.add_argument("--epochs", type=int, default=120, help="adaptation epochs (paper: 120)")
    ev.add_argument("--lr", type=float, default=6e-5, help="adaptation AdamW lr (paper: 6e-5)")
    ev.add_argument("--weight-decay", type=float, default=0.01, help="adaptation AdamW weight decay (paper: 0.01)")
    ev.add_argument("--warmup-epochs", type=int, default=5, help="WarmUpPolyLR warm-up epochs (paper: 5)")
    ev.add_argument("--power", type=float, default=0.9, help="WarmUpPolyLR power (paper: 0.9)")
    ev.add_argument("--seed", type=int, default=0, help="episode-sampling base seed")
    ev.add_argument("--support", choices=("same", "cross", "cross-domain"), default="same",
                    help="support frames from the query's building (paper), another building of its domain, or a "
                    "building of another domain (same queries in all three)")
    ev.add_argument("--yaw-offset", type=float, default=0.0, help="lidar yaw misregistration (degrees, "
                    "counter-clockwise) applied at test time by rotating the scans")
    ev.add_argument("--yaw-frames", choices=("all", "query"), default="all",
                    help="which scans --yaw-offset turns: support and queries, or only the queries")
    ev.add_argument("--out", default="runs/fss", help="directory for fss_eval.md and fss_eval.json")
    ev.set_defaults(func=cmd_eval)

    _add_tables_parser(fss_sub)

    tb = fss_sub.add_parser("table", help="print the Markdown tables of a saved fss_eval.json")
    tb.add_argument("report", help="fss_eval.json written by fss eval")
    tb.set_defaults(func=cmd_table)

    fg = fss_sub.add_parser("figure", help="qualitative PNG: RGB | scan | predictions | ground truth")
    _add_eval_inputs(fg, None)
    fg.add_argument("--layout", choices=("methods", "fig5"), default="methods",
                    help="methods: a column per --methods (default vision,ncl) beside a polar scan plot; "
                    f"fig5: the paper's Fig. 5, RGB | depth vector with the camera FOV | three models "
                    f"(default {FIG5_METHODS}) | ground truth")
    fg.add_argument("--rows", type=int, default=4, help="frames (rows)")
    fg.add_argument("--seed", type=int, default=0, help="support-frame choice")
    fg.add_argument("--out", default="docs/fss_qualitative.png", help="output PNG")
    fg.set_defaults(func=cmd_figure)

