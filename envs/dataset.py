"""Generate a labelled RGB + lidar dataset by driving the robot through buildings.

Samples are split evenly over the requested domains; each shard is one freshly generated
building of one domain and one drive through it. Every shard's randomness derives from
(seed, the domain's position in the list, the building number) alone, so shards are
independent of the number of workers and of the order they finish in, and the same
command gives byte-identical shards. Generation
resumes: shards already on disk are kept, and the manifest is written last. A shard on disk that
is damaged (truncated, unreadable, the wrong shapes: :func:`envs.shards.check_shard`) or is not
the one this plan makes is reported and rebuilt, which gives the bytes it should have had.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from envs import semantics as sem
from envs.building import generate_building
from envs.camera_effects import ImagingConfig
from envs.config import ConfigError, check_bounds
from envs.domains import Domain, resolve_domains
from envs.recording import DriveConfig, DriveStats, drive
from envs.sensor_presets import (
    DEFAULT_SENSORS,
    IMAGING_PRESETS,
    LIDAR_PRESETS,
    SENSOR_PRESETS,
    imaging_preset,
    lidar_preset,
    preset_name,
    sensor_preset,
)
from envs.shards import (
    MANIFEST,
    check_shard,
    load_manifest,
    read_manifest_document,
    read_meta,
    shard_name,
    write_json_atomic,
    write_shard,
)
from envs.specs import CameraConfig, LidarConfig
from envs.world import World

# 1.1: the base controller's anti-windup (results version 8) moves the recording robot's path,
# so a dataset of 1.0 cannot be resumed by this generator (its shards would mix two paths).
GENERATOR_VERSION = "1.1"
LEG_WIDTH_BINS = 12  # histogram of chair-leg run widths: 1..11 px, then >= 12


@dataclass(frozen=True)
class DatasetConfig:
    """What to generate. ``domains`` is any domain spec (names, groups, files)."""

    domains: str = field(
        default="office,lab",
        metadata={
            "help": "built-in names, groups (base, novel, all), .toml/.json domain files or "
            "randomized[:N[:SEED]], comma-separated"
        },
    )
    samples: int = field(default=1000, metadata={"min": 1, "help": "total frames (split evenly over domains)"})
    resolution: tuple[int, int] = field(
        default=(160, 120), metadata={"help": "camera WIDTHxHEIGHT (160x120; 640x480 as the paper)"}
    )
    seed: int = field(default=0, metadata={"min": 0, "help": "dataset seed"})
    samples_per_shard: int = field(default=500, metadata={"min": 1, "help": "frames per shard (one building each)"})
    frame_every: int = field(default=1, metadata={"min": 1, "help": "record every n-th 10 Hz control step"})
    sensors: str = field(
        default=DEFAULT_SENSORS,
        metadata={"choices": tuple(SENSOR_PRESETS), "help": "sensor preset: realistic (the default) or ideal"},
    )
    # A lidar preset name (or a LidarConfig) / an imaging preset name (or an ImagingConfig) in place
    # of the sensor preset's; kept as given (so dataclasses.replace(config, sensors=...) follows
    # the new preset) and resolved by :attr:`lidar_config` / :attr:`imaging_config`.
    lidar: LidarConfig | str | None = field(
        default=None, metadata={"choices": lambda: tuple(LIDAR_PRESETS), "help": "lidar preset (default: the sensors')"}
    )
    imaging: ImagingConfig | str | None = field(
        default=None,
        metadata={"choices": lambda: tuple(IMAGING_PRESETS), "help": "camera imaging preset (default: the sensors')"},
    )
    # "own": the sensors draw their noise from a generator of their own, so the drive (its route and
    # frames) is the same whatever the sensor models — what comparisons across sensor models need.
    # "shared": one generator for both, as the first datasets were written (their seeds reproduce).
    sensor_stream: str = field(default="shared", metadata={"choices": ("shared", "own"), "cli": False})
    drive: DriveConfig = field(default_factory=DriveConfig)

    def __post_init__(self):
        check_bounds(self)
        w, h = self.resolution
        if not (isinstance(w, int) and isinstance(h, int)) or w < 8 or h < 8:
            raise ConfigError(f"resolution = {self.resolution!r} must be two integers of at least 8 (width, height)")
        _ = self.lidar_config, self.imaging_config  # unknown names fail here

    @property
    def lidar_config(self) -> LidarConfig:
        """The lidar: ``lidar`` if it is a config, else the preset it names, else the sensors'."""
        if isinstance(self.lidar, LidarConfig):
            return self.lidar
        return lidar_preset(self.lidar or sensor_preset(self.sensors).lidar)

    @property
    def imaging_config(self) -> ImagingConfig:
        """The camera's imaging pipeline, resolved as :attr:`lidar_config`."""
        if isinstance(self.imaging, ImagingConfig):
            return self.imaging
        return imaging_preset(self.imaging or sensor_preset(self.sensors).imaging)

    @property
    def camera(self) -> CameraConfig:
        return CameraConfig(width=self.resolution[0], height=self.resolution[1], imaging=self.imaging_config)


@dataclass(frozen=True)
class ShardPlan:
    """One unit of work: a building of ``domain`` (index into the resolved list) and a drive."""

    index: int
    domain: int
    building: int  # building number within the domain
    count: int


def parse_resolution(text: str) -> tuple[int, int]:
    """Parse ``WIDTHxHEIGHT`` (e.g. ``160x120``)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"resolution {text!r} must look like 160x120 (width x height)") from None
    return w, h


def plan_shards(config: DatasetConfig, n_domains: int) -> list[ShardPlan]:
    """Split ``samples`` evenly over domains (remainder to the first), then into shards."""
    base, extra = divmod(config.samples, n_domains)
    plans: list[ShardPlan] = []
    for d in range(n_domains):
        n = base + (d < extra)
        for b in range(math.ceil(n / config.samples_per_shard)):
            count = min(config.samples_per_shard, n - b * config.samples_per_shard)
            plans.append(ShardPlan(len(plans), d, b, count))
    return plans


def shard_seeds(seed: int, domain: int, building: int) -> tuple[int, int]:
    """(building seed, drive seed) for one shard, derived from the dataset seed only."""
    state = np.random.SeedSequence([seed, domain, building]).generate_state(2)
    return int(state[0]), int(state[1])


def chair_leg_widths(labels: np.ndarray) -> np.ndarray:
    """Histogram (LEG_WIDTH_BINS) of horizontal run lengths of chair-leg pixels, per image row."""
    legs = labels == sem.CHAIR_LEG
    if not legs.any():
        return np.zeros(LEG_WIDTH_BINS, dtype=np.int64)
    flat = legs.reshape(-1, legs.shape[-1])
    padded = np.pad(flat, ((0, 0), (1, 1))).astype(np.int8)
    d = np.diff(padded, axis=1)
    starts, ends = np.nonzero(d == 1), np.nonzero(d == -1)
    widths = ends[1] - starts[1]
    return np.bincount(np.minimum(widths, LEG_WIDTH_BINS) - 1, minlength=LEG_WIDTH_BINS)


def generate_shard(job: tuple[DatasetConfig, Domain, ShardPlan, str]) -> dict:
    """Build the shard's building, drive it and write the shard; returns its meta. The unit of work
    of :func:`generate` (a job of its ``run_shards``): seeded from the job alone."""
    config, domain, plan, out = job
    building_seed, drive_seed = shard_seeds(config.seed, plan.domain, plan.building)
    building = generate_building(domain, building_seed)
    stats = DriveStats()
    frames = {k: [] for k in ("rgb", "scan", "scan_class", "labels", "pose", "scan_age")}
    with World(building, camera=config.camera, lidar=config.lidar_config) as world:
        rng = np.random.default_rng(drive_seed)
        sensor_rng = np.random.default_rng([drive_seed, 1]) if config.sensor_stream == "own" else None
        for f in drive(world, rng, plan.count, config.frame_every, config.drive, stats, sensor_rng):
            for k in frames:
                frames[k].append(getattr(f, k))
    arrays = {k: np.stack(v) for k, v in frames.items()}
    arrays["scan_age"] = arrays["scan_age"].astype(np.float32)
    arrays["freespace"] = sem.freespace(arrays["labels"])
    meta = {
        "index": plan.index,
        "domain": domain.name,
        "building": plan.building,
        "building_seed": building_seed,
        "drive_seed": drive_seed,
        "count": plan.count,
        "rooms": len(building.plan.rooms),
        "objects": len(building.objects),
        "lidar_yaw_offset_deg": math.degrees(building.lidar_yaw_offset),
        "lidar_offset_xy": list(building.lidar_offset_xy),
        "distance_m": stats.distance,
        "contacts": stats.contacts,
        "control_steps": stats.steps,
        "freespace_fraction": float(arrays["freespace"].mean()),
        "chair_leg_pixel_fraction": float((arrays["labels"] == sem.CHAIR_LEG).mean()),
        "chair_leg_widths": chair_leg_widths(arrays["labels"]).tolist(),
        "class_pixels": np.bincount(arrays["labels"].ravel(), minlength=sem.NUM_CLASSES).tolist(),
    }
    write_shard(Path(out) / shard_name(plan.index), arrays, meta)
    return meta


def _config_record(config: DatasetConfig, domains: list[Domain]) -> dict:
    cam, lidar = config.camera, config.lidar_config
    return {
        "generator_version": GENERATOR_VERSION,
        "domains": [d.name for d in domains],
        # The spec without its file path: the same domain read via another path is the same data.
        "domain_specs": [{k: v for k, v in d.to_dict().items() if k != "source"} for d in domains],
        "samples": config.samples,
        "resolution": list(config.resolution),
        "seed": config.seed,
        **({"sensor_stream": "own"} if config.sensor_stream == "own" else {}),  # (shared: as ever)
        "samples_per_shard": config.samples_per_shard,
        "frame_every": config.frame_every,
        "camera": {
            **asdict(cam),
            "intrinsics": cam.intrinsics.tolist(),
            "extrinsics_base_from_camera": cam.extrinsics.tolist(),
            "vfov_deg": cam.vfov_deg,
        },
        "sensors": preset_name(cam, lidar) or "custom",
        "lidar": {
            **asdict(lidar),
            "beam_angle_convention": "beam i at angle_min + i * increment CCW from forward"
            if lidar.angle_min_deg or lidar.angle_increment_deg
            else "beam i at 2*pi*i/num_beams CCW from forward",
            "native_beams_per_revolution": lidar.native_beams,
        },
        "drive": asdict(config.drive),
        "classes": [{"id": c.id, "name": c.name} for c in sem.CLASSES],
    }


def _summarise(metas: list[dict], domains: list[Domain]) -> dict:
    per_domain = {}
    for d in domains:
        ms = [m for m in metas if m["domain"] == d.name]
        n = sum(m["count"] for m in ms)
        widths = np.sum([m["chair_leg_widths"] for m in ms], axis=0) if ms else np.zeros(LEG_WIDTH_BINS)
        per_domain[d.name] = {
            "samples": n,
            "buildings": len(ms),
            "freespace_fraction": sum(m["freespace_fraction"] * m["count"] for m in ms) / max(n, 1),
            "chair_leg_pixel_fraction": sum(m["chair_leg_pixel_fraction"] * m["count"] for m in ms) / max(n, 1),
            "chair_leg_widths": [int(v) for v in widths],
            "contacts": sum(m["contacts"] for m in ms),
            "distance_m": sum(m["distance_m"] for m in ms),
        }
    widths = np.sum([v["chair_leg_widths"] for v in per_domain.values()], axis=0)
    return {
        "per_domain": per_domain,
        "chair_leg_widths": [int(v) for v in widths],
        "chair_leg_width_median_px": _hist_median(widths),
        "contacts": sum(m["contacts"] for m in metas),
    }


def _hist_median(hist: np.ndarray) -> float | None:
    total = int(np.sum(hist))
    if total == 0:
        return None
    return float(np.searchsorted(np.cumsum(hist), total / 2) + 1)


def _shard_problem(config: DatasetConfig, plan: ShardPlan, path: Path) -> str | None:
    """Why the shard at ``path`` cannot stand for ``plan`` (damaged, or another plan's), or None."""
    problem = check_shard(path, plan.count, config.resolution, config.lidar_config.num_beams)
    if problem is not None:
        return problem
    meta = read_meta(path)
    seeds = shard_seeds(config.seed, plan.domain, plan.building)
    if (meta.get("index"), meta.get("building_seed"), meta.get("drive_seed")) != (plan.index, *seeds):
        return "belongs to another shard or dataset (its index or seeds differ)"
    return None


def generate(
    config: DatasetConfig,
    out: str | Path,
    workers: int = 1,
    progress: Callable[[int], None] | None = None,
    on_bad_shard: Callable[[str, str], None] | None = None,
    run_shards: Callable[[list, Callable[[dict], None]], None] | None = None,
) -> dict:
    """Generate (or resume) the dataset in ``out``; returns the manifest.

    ``progress`` is called with the number of samples of each shard as it completes. A shard
    found damaged on disk is rebuilt; ``on_bad_shard(file name, what is wrong)`` hears of it
    first (default: a warning). ``run_shards(jobs, finished)``, if given, runs the missing
    shards' jobs — each through :func:`generate_shard`, anywhere (a process pool, a cluster whose
    workers see ``out``) — and calls ``finished(meta)`` on this process as each completes;
    otherwise they run here (``workers`` 1) or on a local pool. A shard's bytes depend only on its
    job, so where it ran does not change the dataset.
    """
    if not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers = {workers!r} must be a positive integer")
    domains = resolve_domains(config.domains)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file; give a directory for the dataset")
    out.mkdir(parents=True, exist_ok=True)
    record = json.loads(json.dumps(_config_record(config, domains)))  # as it reads back from disk
    manifest_path = out / MANIFEST
    if manifest_path.exists():
        previous = read_manifest_document(manifest_path).get("config")
        previous = previous if isinstance(previous, dict) else {}
        changed = [k for k in record if previous.get(k) != record[k]]
        if changed:
            raise ConfigError(
                f"{out} already holds a dataset generated with different settings ({', '.join(changed)}); "
                "choose a new --out directory or delete the old one"
            )
    else:
        write_json_atomic(manifest_path, {"status": "incomplete", "config": record})
    for stale in out.glob(".shard-*.tmp"):  # left by a killed run; never a complete shard
        stale.unlink()
    plans = plan_shards(config, len(domains))
    done = {}
    for p in plans:
        path = out / shard_name(p.index)
        if not path.exists():
            continue
        problem = _shard_problem(config, p, path)
        if problem is None:
            done[p.index] = read_meta(path)
            continue
        if on_bad_shard is None:
            warnings.warn(f"{path}: {problem}; rebuilding it", stacklevel=2)
        else:
            on_bad_shard(path.name, problem)
        # Until it is rebuilt the dataset is not complete (the damaged file stays until its
        # replacement is renamed over it).
        write_json_atomic(manifest_path, {"status": "incomplete", "config": record})
    todo = [(config, domains[p.domain], p, str(out)) for p in plans if p.index not in done]
    if progress:
        progress(sum(m["count"] for m in done.values()))

    def finished(meta: dict) -> None:
        done[meta["index"]] = meta
        if progress:
            progress(meta["count"])

    if run_shards is not None and todo:
        run_shards(todo, finished)
    elif workers == 1 or len(todo) <= 1:
        for job in todo:
            finished(generate_shard(job))
    else:
        # spawn, not fork: each worker starts clean and opens its own PyBullet client.
        with mp.get_context("spawn").Pool(min(workers, len(todo))) as pool:
            for meta in pool.imap_unordered(generate_shard, todo):
                finished(meta)
    metas = [done[p.index] for p in plans]
    manifest = {
        "status": "complete",
        "config": record,
        "domain_sources": [d.source for d in domains],
        "shards": [
            {"file": shard_name(m["index"]), **{k: v for k, v in m.items() if k not in ("class_pixels",)}}
            for m in metas
        ],
        "total_samples": sum(m["count"] for m in metas),
        "stats": _summarise(metas, domains),
    }
    write_json_atomic(manifest_path, manifest)
    return load_manifest(out)
