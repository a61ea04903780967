"""Dataset experiments: generate (or resume) a labelled RGB + lidar dataset, summarise and verify one."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from envs.config import check_bounds
from envs.dataset import DatasetConfig
from envs.domains import resolve_domains
from ncl_nav.experiments.execution import ExecutionConfig, WorkItem, run_items


@dataclass(frozen=True, kw_only=True)
class GenerateRun:
    """``ncl-nav dataset generate``: drive robots through buildings and record shards.
    Same seed ⇒ byte-identical shards; an interrupted run resumes."""

    dataset: DatasetConfig = field(
        default_factory=DatasetConfig,
        metadata={
            "nested": {
                "only": (
                    "domains",
                    "samples",
                    "resolution",
                    "seed",
                    "samples_per_shard",
                    "frame_every",
                    "sensors",
                    "lidar",
                    "imaging",
                ),
            }
        },
    )
    execution: ExecutionConfig = field(
        default_factory=ExecutionConfig,
        metadata={"nested": {"help": {"workers": "shards generated at a time (local processes or Ray CPUs)"}}},
    )
    out: str = field(metadata={"help": "output directory"})
    quiet: bool = field(default=False, metadata={"help": "no progress bar"})
    desc: str = field(default="generating", metadata={"cli": False})  # the progress bar's label

    def __post_init__(self):
        check_bounds(self)
        resolve_domains(self.dataset.domains)  # fail on a bad domain before any progress bar appears


def shard_runner(execution: ExecutionConfig):
    """``envs.dataset.generate``'s ``run_shards`` on the execution layer: one work item per shard
    (the shard files are the sweep's store: generate skips the finished ones)."""

    def run_shards(jobs: list, finished) -> None:
        items = [WorkItem({"shard": job[2].index}, "envs.dataset:generate_shard", (job,)) for job in jobs]
        run_items(items, execution, progress=False, on_result=lambda _item, meta: finished(meta))

    return run_shards


def generate_dataset(run: GenerateRun) -> dict:
    """Generate ``run.dataset`` into ``run.out``; returns the summary (samples, shards, stats, speed)."""
    from tqdm import tqdm

    from envs.dataset import generate

    t0 = time.perf_counter()
    rebuilt = {}
    with tqdm(total=run.dataset.samples, unit="sample", desc=run.desc, disable=run.quiet, file=sys.stderr) as bar:

        def bad_shard(name: str, problem: str) -> None:
            rebuilt[name] = problem
            tqdm.write(f"{Path(run.out) / name}: {problem}; rebuilding it", file=sys.stderr)

        manifest = generate(
            # The absolute path: a Ray worker's working directory is not the driver's.
            run.dataset,
            str(Path(run.out).resolve()),
            progress=bar.update,
            on_bad_shard=bad_shard,
            run_shards=shard_runner(run.execution),
        )
    wall = time.perf_counter() - t0
    return {
        "command": "dataset generate",
        "out": run.out,
        "samples": manifest["total_samples"],
        "shards": len(manifest["shards"]),
        "rebuilt": rebuilt,
        "seconds": wall,
        "samples_per_second": manifest["total_samples"] / wall,
        "stats": manifest["stats"],
    }


def domain_lines(stats: dict, driven: bool = False) -> list[str]:
    """One line per domain of a dataset's statistics."""
    lines = []
    for name, d in stats["per_domain"].items():
        km = f"{d['distance_m'] / 1000:.2f} km driven  " if driven else ""
        lines.append(
            f"  {name:<10} {d['samples']:>7} samples  {d['buildings']:>3} buildings  "
            f"freespace {d['freespace_fraction']:.3f}  chair-leg px {100 * d['chair_leg_pixel_fraction']:.3f}%  "
            f"{km}contacts {d['contacts']}"
        )
    return lines


def dataset_info(root: str) -> dict:
    """A dataset's manifest summarised: size, config, per-domain statistics and text lines, and
    every shard checked (:func:`envs.shards.check_dataset`): ``bad_shards`` names the damaged ones."""
    from envs.shards import check_dataset, load_manifest, validate_manifest

    raw = load_manifest(root)
    m = validate_manifest(raw)
    bad = check_dataset(root, m)
    cfg = m.config
    lines = [
        f"{root}: {m.total_samples} samples, {len(m.shards)} shards, domains {', '.join(cfg.domains)}, "
        f"{cfg.resolution[0]}x{cfg.resolution[1]}, seed {cfg.seed}, generator {cfg.generator_version}"
    ]
    lines += domain_lines(raw["stats"], driven=True)
    widths = m.stats.chair_leg_widths
    total = max(sum(widths), 1)
    shares = "  ".join(
        f"{i + 1}{'+' if i == len(widths) - 1 else ''}px {100 * w / total:.1f}%" for i, w in enumerate(widths) if w
    )
    lines.append(f"  chair-leg run widths over {sum(widths)} runs: {shares}")
    if bad:
        lines.append(f"  {len(bad)} of {len(m.shards)} shards are damaged (`ncl-nav dataset verify {root}`):")
        lines += [f"    {name}: {why}" for name, why in bad.items()]
    else:
        lines.append(f"  all {len(m.shards)} shards read back intact")
    return {
        "command": "dataset info",
        "dir": root,
        "samples": m.total_samples,
        "stats": raw["stats"],
        "bad_shards": bad,
        "lines": lines,
    }


def dataset_verify(root: str) -> dict:
    """Every shard of the dataset in ``root`` read and checked against the manifest: opens, holds
    every array at the manifest's image size, beam count and frame count. ``ok`` is False when any
    is damaged (``bad_shards``: file → what is wrong); a rerun of the same ``dataset generate``
    rebuilds them. A manifest that does not hold together (:func:`envs.shards.validate_manifest`)
    is an error, not a verdict on the shards."""
    from envs.shards import check_dataset, load_manifest, validate_manifest

    m = validate_manifest(load_manifest(root))
    shards = len(m.shards)
    bad = check_dataset(root, m)
    lines = [f"{root}: {shards - len(bad)} of {shards} shards intact"] + [f"  {n}: {why}" for n, why in bad.items()]
    return {
        "command": "dataset verify",
        "dir": root,
        "shards": shards,
        "bad_shards": bad,
        "ok": not bad,
        "lines": lines,
    }


def generate_lines(summary: dict) -> list[str]:
    """What ``dataset generate`` prints: the total, one line per domain, the chair-leg widths."""
    stats = summary["stats"]
    lines = [
        f"wrote {summary['samples']} samples in {summary['shards']} shards to {summary['out']} "
        f"({summary['seconds']:.1f} s, {summary['samples_per_second']:.1f} samples/s incl. resumed shards)"
    ]
    lines += domain_lines(stats)
    lines.append(
        f"  chair-leg run widths (px 1..{len(stats['chair_leg_widths'])}+): {stats['chair_leg_widths']} "
        f"median {stats['chair_leg_width_median_px']}"
    )
    if summary.get("rebuilt"):
        lines.append(f"  rebuilt {len(summary['rebuilt'])} damaged shards: {', '.join(summary['rebuilt'])}")
    return lines
