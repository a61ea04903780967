"""``ncl-nav fss``: pretrain and evaluate the few-shot segmenters.

``fss pretrain --method ncl`` meta-trains one method on the base domains and writes
safetensors weights + provenance; ``fss eval`` runs the few-shot protocol on novel
buildings and prints the paper-layout table. Without ``--data`` both use a standard
dataset under ``runs/fss/`` and generate it first if it is missing (deterministic: the
same seed gives the same frames on any machine), so the bare commands work from a clean
checkout on the shipped weights.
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
    from tqdm import tqdm

    from envs.dataset import DatasetConfig, generate

    print(f"generating the standard {kind} dataset in {out} (once; --data DIR uses another)", file=sys.stderr)
    config = DatasetConfig(domains=spec["domains"], samples=spec["samples"], seed=spec["seed"],
                           samples_per_shard=spec["samples_per_shard"])
    with tqdm(total=config.samples, unit="sample", desc=f"{kind} data", disable=quiet, file=sys.stderr) as bar:
        generate(config, out, workers=2, progress=bar.update)
    return out


def data_record(root: Path) -> dict:
    """What a provenance record says about a dataset: its generation config and size."""
    manifest = json.loads((Path(root) / "manifest.json").read_text())
    cfg = manifest["config"]
    return {"path": str(root), "domains": cfg.get("domains"), "samples": manifest["total_samples"],
            "seed": cfg.get("seed"), "samples_per_shard": cfg.get("samples_per_shard"),
            "resolution": cfg.get("resolution"), "shards": len(manifest["shards"])}


def cmd_pretrain(args: argparse.Namespace) -> None:
    import torch

    from envs.config import to_dict
    from ncl.data import FrameArrays
    from ncl.models import get_method
    from ncl.train import PretrainConfig, pretrain
    from ncl.weights import save, shipped_path

    get_method(args.method)
    torch.set_num_threads(args.threads)
    root = Path(args.data) if args.data else standard_data("base", args.quiet)
    data = FrameArrays(root, domains=args.domains, labels=False)
    config = PretrainConfig(method=args.method, steps=args.steps, batch=args.batch, shots=args.shots, lr=args.lr,
                            seed=args.seed)
    log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    model, figures = pretrain(data, config, log=log)
    out = Path(args.out) if args.out else shipped_path(args.method)
    if out.suffix != ".safetensors":
        out = out / f"{args.method}.safetensors"
    trainable, total = model.parameter_counts()
    record = {
        "method": args.method,
        "command": "ncl-nav " + " ".join(sys.argv[1:]) if sys.argv and "ncl-nav" in sys.argv[0] else None,
        "pretrain": to_dict(config), "model": model.config.to_dict(), "data": data_record(root),
        "data_domains": args.domains, "frames": len(data),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": f"{platform.machine()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}",
        "params": {"trainable": trainable, "total": total}, "figures": figures,
    }
    save(model, out, record)
    lines = [f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) and {out.with_suffix('.json').name}: "
             f"{figures['seconds']:.0f} s, final loss {figures['final_loss']:.4f}, "
             f"train mIoU {100 * figures['final_train_miou']:.2f}, params {trainable}/{total}"]
    from ncl_nav.cli import _emit

    _emit(args, {"command": "fss pretrain", "out": str(out), "method": args.method, "seconds": figures["seconds"],
                 "final_loss": figures["final_loss"], "final_train_miou": figures["final_train_miou"],
                 "trainable": trainable, "total": total}, lines)


def eval_data(domains: str, quiet: bool = False) -> tuple[Path, list[str]]:
    """The dataset for ``--domains`` (names, groups, domain files) and the domain names in it:
    the standard novel set when it covers them, else one generated for exactly these domains."""
    import hashlib

    from envs.domains import resolve_domains

    names = [d.name for d in resolve_domains(domains)]
    novel = [d.name for d in resolve_domains("novel")]
    if set(names) <= set(novel):
        return standard_data("novel", quiet), names
    from tqdm import tqdm

    from envs.dataset import DatasetConfig, generate

    key = hashlib.sha1(domains.encode()).hexdigest()[:8]
    out = Path(f"runs/fss/eval-{key}")
    if not (out / "manifest.json").is_file():
        spec = STANDARD_DATA["novel"]
        config = DatasetConfig(domains=domains, samples=1000 * len(names), seed=spec["seed"],
                               samples_per_shard=spec["samples_per_shard"])
        print(f"generating evaluation data for {', '.join(names)} in {out}", file=sys.stderr)
        with tqdm(total=config.samples, unit="sample", desc="eval data", disable=quiet, file=sys.stderr) as bar:
            generate(config, out, workers=2, progress=bar.update)
    return out, names


def _split(text: str, kind: type = str) -> list:
    try:
        return [kind(x.strip()) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"could not parse {text!r} as a comma-separated list of {kind.__name__}") from None


def cmd_eval(args: argparse.Namespace) -> None:
    import torch

    from ncl.adapt import AdaptConfig
    from ncl.data import FrameArrays
    from ncl.evaluate import EvalConfig, evaluate, markdown
    from ncl.models import get_method
    from ncl.weights import load

    methods = _split(args.methods)
    for m in methods:
        get_method(m)
    shots = _split(args.shots, int)
    if not shots or min(shots) < 1:
        raise ValueError(f"--shots {args.shots!r} must list positive integers, e.g. 1,5")
    torch.set_num_threads(args.threads)
    if args.data:
        root, names = Path(args.data), None
    else:
        root, names = eval_data(args.domains, args.quiet)
    models = {}
    for m in methods:
        src = Path(args.weights) / f"{m}.safetensors" if args.weights else m
        models[m] = load(src)
    data = FrameArrays(root, domains=names)
    config = EvalConfig(shots=tuple(shots), seeds=args.seeds, episodes_per_domain=args.episodes,
                        queries=args.queries, seed=args.seed,
                        adapt=AdaptConfig(epochs=args.epochs, lr=args.lr))
    log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    report = evaluate(models, data, config, log=log)
    report["data"] = data_record(root)
    report["adapt"] = {"epochs": args.epochs, "lr": args.lr}
    table = markdown(report)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fss_eval.md").write_text(table + "\n")
    (out / "fss_eval.json").write_text(json.dumps(report, indent=2) + "\n")
    from ncl_nav.cli import _emit

    _emit(args, {"command": "fss eval", **report}, [table, f"\nwrote {out / 'fss_eval.md'} and fss_eval.json"])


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
    pt.add_argument("--out", default=None, help="weights file or directory (default: the shipped ncl/weights/)")
    pt.add_argument("--quiet", action="store_true", help="no progress log")
    _add_common(pt)
    pt.set_defaults(func=cmd_pretrain)

    ev = fss_sub.add_parser("eval", help="few-shot protocol on novel buildings → paper-layout table + JSON")
    ev.add_argument("--methods", default="ncl,vision,panet", help="comma-separated methods")
    ev.add_argument("--shots", default="1,5", help="comma-separated support sizes")
    ev.add_argument("--seeds", type=int, default=5, help="independent episode samplings")
    ev.add_argument("--domains", default="novel", help="query domains: names, groups or domain files")
    ev.add_argument("--data", default=None, help="dataset directory (default: the standard novel set, "
                    "generated if missing)")
    ev.add_argument("--weights", default=None, help="directory of <method>.safetensors (default: shipped)")
    ev.add_argument("--episodes", type=int, default=2, help="episodes (buildings) per domain and seed")
    ev.add_argument("--queries", type=int, default=40, help="query frames per episode")
    ev.add_argument("--epochs", type=int, default=120, help="adaptation epochs (paper: 120)")
    ev.add_argument("--lr", type=float, default=6e-5, help="adaptation AdamW lr (paper: 6e-5)")
    ev.add_argument("--seed", type=int, default=0, help="episode-sampling base seed")
    ev.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ev.add_argument("--out", default="runs/fss", help="directory for fss_eval.md and fss_eval.json")
    ev.add_argument("--quiet", action="store_true", help="no progress log")
    _add_common(ev)
    ev.set_defaults(func=cmd_eval)

