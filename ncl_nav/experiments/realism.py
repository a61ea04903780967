"""Which real-world effect costs which method what (``ncl-nav fss realism``).

Each *effect* is the ideal sensors with one realistic effect switched on (or the support's label
model changed), and ``realistic`` is all of them together: the default sensors with hand-drawn
polygon support labels. For every effect the novel domains are recorded anew (same seeds,
15 buildings per domain) and the same weights are evaluated on them with the few-shot protocol,
so a row differs from the ``ideal`` row by that effect alone: the recordings drive the same
routes (the sensors draw from a generator of their own) through the same buildings.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import re
import time
from dataclasses import dataclass, field
from datetime import date
from pathlib import Path

from envs.annotation import LabelModelConfig
from envs.domains import resolve_domains
from envs.sensor_presets import LIDAR_PRESETS, imaging_preset, lidar_preset
from envs.specs import CameraConfig
from ncl.evaluate import EvalConfig
from ncl_nav.experiments.fss import _EVAL_FIELDS, EVAL_FRAMES_PER_DOMAIN, STANDARD_DATA, load_models
from ncl_nav.experiments.provenance import file_sha256, git_commit


@dataclass(frozen=True)
class Effect:
    """One row of the realism table: changes to the ideal camera imaging, lidar and support labels."""

    name: str
    imaging: dict = field(default_factory=dict)
    lidar: dict = field(default_factory=dict)
    labels: str = "exact"
    sensors: str = "ideal"  # the preset the changes apply to

    def configs(self):
        """(ImagingConfig, LidarConfig, LabelModelConfig) of this effect. A camera effect on the
        ideal camera keeps its 2-level sensor noise as read noise (the imaging pipeline replaces
        ``CameraConfig.noise_std``), so the row changes that effect alone."""
        base_imaging = imaging_preset("realistic" if self.sensors == "realistic" else "ideal")
        imaging = dict(self.imaging)
        if self.sensors == "ideal" and imaging and "read_noise" not in imaging:
            imaging["read_noise"] = CameraConfig().noise_std
        base_lidar = lidar_preset("rplidar-a1" if self.sensors == "realistic" else "ideal")
        return (
            dataclasses.replace(base_imaging, **imaging),
            dataclasses.replace(base_lidar, **self.lidar),
            LabelModelConfig(kind=self.labels),
        )

    @property
    def data_key(self) -> str:
        """Effects that differ only in their labels share a dataset."""
        return "ideal" if (not self.imaging and not self.lidar and self.sensors == "ideal") else _slug(self.name)


_A1 = LIDAR_PRESETS["rplidar-a1"]
_REAL = imaging_preset("realistic")

#: The effects, each alone on the ideal sensors, then all together.
EFFECTS: tuple[Effect, ...] = (
    Effect("ideal"),
    Effect("camera: column supersampling", imaging={"supersample": 2, "supersample_vertical": False}),
    Effect("camera: motion blur", imaging={"exposure_s": _REAL.exposure_s}),
    Effect("camera: auto exposure", imaging={"auto_exposure": True}),
    Effect("camera: vignetting", imaging={"vignetting": _REAL.vignetting}),
    Effect("camera: shot + read noise", imaging={"full_well": _REAL.full_well, "read_noise": _REAL.read_noise}),
    Effect("camera: JPEG q80", imaging={"jpeg_quality": _REAL.jpeg_quality}),
    Effect("lidar: random phase", lidar={"phase_jitter": True}),
    Effect(
        "lidar: footprint + mixed pixels",
        lidar={"sub_rays": _A1.sub_rays, "divergence_mrad": _A1.divergence_mrad, "mixed_pixels": _A1.mixed_pixels},
    ),
    Effect("lidar: surface returns", lidar={"surface_returns": True}),
    Effect("lidar: range-proportional noise", lidar={"noise_std": 0.0, "noise_rel": _A1.noise_rel}),
    Effect("lidar: scan skew + 5.5 Hz", lidar={"rate_hz": _A1.rate_hz}),
    Effect("labels: polygon", labels="polygon"),
    Effect("labels: pseudo", labels="pseudo"),
    Effect("realistic (all, polygon labels)", sensors="realistic", labels="polygon"),
)
EFFECT_NAMES = tuple(e.name for e in EFFECTS)
METRICS = ("miou", "obstacle_iou", "chair_leg_recall", "small_component_recall")


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


@dataclass(frozen=True, kw_only=True)
class RealismRun:
    """``ncl-nav fss realism``: every realism effect alone and all together → realism.md + JSON."""

    methods: tuple[str, ...] = field(default=("ncl", "bam", "panet", "vision"), metadata={"help": "methods"})
    effects: tuple[str, ...] = field(
        default=EFFECT_NAMES, metadata={"choices": EFFECT_NAMES, "help": "effects (default: all)", "cli": False}
    )
    weights: str | None = field(default=None, metadata={"help": "directory of <method>.safetensors (default: shipped)"})
    frames_per_domain: int = field(default=EVAL_FRAMES_PER_DOMAIN, metadata={"min": 20, "help": "frames per domain"})
    eval: EvalConfig = field(
        default_factory=lambda: EvalConfig(shots=(1,)),
        metadata={"nested": {**_EVAL_FIELDS, "only": ("shots", "seeds", "episodes_per_domain", "queries", "seed")}},
    )
    workers: int = field(default=2, metadata={"min": 1, "help": "processes recording the datasets"})
    threads: int = field(default=2, metadata={"min": 1, "help": "torch CPU threads"})
    data_dir: str = field(default="runs/fss/realism", metadata={"help": "where each effect's dataset is recorded"})
    out: str = field(default="runs/fss/realism", metadata={"help": "directory for realism.md and realism.json"})
    quiet: bool = field(default=False, metadata={"help": "no progress output"})

    def __post_init__(self):
        from envs.config import check_bounds

        check_bounds(self)


def effect_data(effect: Effect, run: RealismRun) -> Path:
    """Record (or reuse) the novel domains under this effect's sensors."""
    from envs.dataset import DatasetConfig
    from ncl_nav.experiments.datasets import GenerateRun, generate_dataset
    from ncl_nav.experiments.execution import ExecutionConfig

    imaging, lidar, _ = effect.configs()
    spec = STANDARD_DATA["novel"]
    out = Path(run.data_dir) / effect.data_key
    dataset = DatasetConfig(
        domains=spec["domains"],
        samples=len(resolve_domains(spec["domains"])) * run.frames_per_domain,
        seed=spec["seed"],
        samples_per_shard=min(spec["samples_per_shard"], run.frames_per_domain),
        sensors="ideal",
        lidar=lidar,
        imaging=imaging,
        sensor_stream="own",  # every effect's recording drives the same routes
    )
    # Resumes an interrupted recording, refuses one made with other settings, returns a complete one.
    generate_dataset(
        GenerateRun(
            dataset=dataset,
            out=str(out),
            quiet=run.quiet,
            desc=effect.name,
            execution=ExecutionConfig(workers=run.workers),
        )
    )
    return out


def _weights_key(run: RealismRun) -> dict:
    """The sha256 of every method's weights file: a stored effect is reused only for the same weights."""
    from ncl.models import canonical_name
    from ncl.weights import shipped_path

    out = {}
    for m in map(canonical_name, run.methods):
        path = Path(run.weights) / f"{m}.safetensors" if run.weights else shipped_path(m)
        out[m] = file_sha256(path) if path.is_file() else None
    return out


def realism(run: RealismRun) -> dict:
    """Evaluate every effect; writes ``realism.md`` and ``realism.json``; returns the report."""
    import torch

    from ncl.data import FrameArrays
    from ncl.evaluate import evaluate

    torch.set_num_threads(run.threads)
    models = load_models(run.methods, run.weights)
    rows, t0, commit = [], time.perf_counter(), git_commit()  # the code that starts the run
    for effect in (e for e in EFFECTS if e.name in run.effects):
        _, _, labels = effect.configs()
        eval_config = dataclasses.replace(run.eval, labels=labels)
        # Each finished effect is stored beside its dataset, so an interrupted run resumes there.
        done = Path(run.out) / "effects" / f"{_slug(effect.name)}.json"
        key = {"methods": list(run.methods), "weights": _weights_key(run), "eval": dataclasses.asdict(eval_config)}
        key = json.loads(json.dumps(key))  # tuples → lists, as read back
        cached = json.loads(done.read_text()) if done.is_file() else None
        if cached is not None and cached.get("key") == key:
            rows += cached["rows"]
            if not run.quiet:
                print(f"{effect.name}: reused {done}", flush=True)
            continue
        data = FrameArrays(effect_data(effect, run))
        report = evaluate(models, data, eval_config)
        effect_rows = [
            {
                "effect": effect.name,
                "method": method,
                "shots": k,
                **{m: r[m] for m in METRICS},
                **{m + "_std": r[m + "_std"] for m in METRICS},
            }
            for method, per in report["results"].items()
            for k, r in per.items()
        ]
        rows += effect_rows
        done.parent.mkdir(parents=True, exist_ok=True)
        tmp = done.with_suffix(".tmp")
        tmp.write_text(json.dumps({"key": key, "rows": effect_rows}, indent=1) + "\n")
        tmp.replace(done)
        if not run.quiet:
            print(f"{effect.name}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    result = {
        "command": "ncl-nav fss realism",
        "methods": list(run.methods),
        "weights": run.weights or "shipped",
        "seeds": run.eval.seeds,
        "episodes_per_domain": run.eval.episodes_per_domain,
        "frames_per_domain": run.frames_per_domain,
        "rows": rows,
        "seconds": time.perf_counter() - t0,
        "commit": commit,
        "date": date.today().isoformat(),
        "machine": f"{platform.machine()}, {__import__('os').cpu_count()} CPU cores",
    }
    out = Path(run.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "realism.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "realism.md").write_text(realism_markdown(result) + "\n")
    return result


def realism_markdown(result: dict) -> str:
    """The realism table: one row per effect, each method's 1-shot figures (mean ± std over seeds)."""

    def pm(row, m):
        v, s = row[m], row[m + "_std"]
        return "–" if v is None else f"{v:.2f}" + (f" ± {s:.2f}" if s is not None else "")

    methods = result["methods"]
    lines = [
        f"`{result['command']}` at commit `{result['commit']}` on {result['machine']}, {result['date']} "
        f"({result['seconds'] / 60:.0f} min): weights {result['weights']}, {result['seeds']} seeds × "
        f"{result['episodes_per_domain']} buildings per domain, {result['frames_per_domain']} frames per domain. "
        "Each cell is the 1-shot mean ± std over seeds, scored against exact labels.",
        "",
    ]
    for metric, title in zip(METRICS, ("mIoU", "obstacle IoU", "chair-leg recall", "small-component recall")):
        lines += [f"**{title}**", "", "| effect | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
        by_effect: dict = {}
        for r in result["rows"]:
            by_effect.setdefault(r["effect"], {})[r["method"]] = r
        for effect, per in by_effect.items():
            lines.append(f"| {effect} | " + " | ".join(pm(per[m], metric) if m in per else "–" for m in methods) + " |")
        lines.append("")
    return "\n".join(lines)
