"""Sensor-model benchmark: what each realism effect costs, and what each lidar sees of a chair leg.

1. Camera: ms per frame of the render + imaging pipeline for each supersampling factor and for
   each imaging effect alone (on top of the ideal pipeline), measured interleaved on the same
   poses in one run; the ratio to the ideal camera is the figure to compare.
2. Lidar: ms per scan of each preset and of each lidar effect alone (on top of ``ideal``).
3. Lidar chair-leg hit rate by range for each preset: the share of scans (random phases) in
   which a 2.5-cm leg straight ahead returns at least one beam, against the beam-spacing limit
   (a thin ray on a grid of spacing Δ hits a leg of angular width w with probability min(1, w/Δ);
   at 1° a 2.5-cm leg is certain to be hit only within 0.025 / tan 1° = 1.43 m).
4. Dataset generation: frames per second on ``workers`` processes, ideal and realistic, and the
   projected time for the paper's 91,951 pairs.

    python benchmarks/bench_sensors.py --out docs/results/sensors-bench    # writes .json and .md
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import shutil
import tempfile
import time
from datetime import date
from pathlib import Path

import numpy as np

from envs import semantics as sem
from envs.building import generate_building, single_room
from envs.camera_effects import IDEAL, REALISTIC
from envs.dataset import DatasetConfig, generate
from envs.domains import builtin_domain
from envs.objects import ObjectSpec, Part
from envs.recording import drive
from envs.sensor_presets import LIDAR_PRESETS, lidar_preset
from envs.sensors import Camera, Lidar
from envs.specs import CameraConfig
from envs.world import World
from ncl_nav.experiments.provenance import git_commit

PAPER_PAIRS = 91_951
LEG_RADIUS = 0.0125

CAMERA_VARIANTS = {
    "ideal": IDEAL,
    **{f"supersample x{f}": dataclasses.replace(IDEAL, supersample=f) for f in (2, 3, 4)},
    **{
        f"supersample x{f} columns only": dataclasses.replace(IDEAL, supersample=f, supersample_vertical=False)
        for f in (2, 4)
    },
    "motion blur (20 ms)": dataclasses.replace(IDEAL, exposure_s=REALISTIC.exposure_s),
    "auto exposure": dataclasses.replace(IDEAL, auto_exposure=True),
    "vignetting": dataclasses.replace(IDEAL, vignetting=REALISTIC.vignetting),
    "shot + read noise": dataclasses.replace(IDEAL, full_well=REALISTIC.full_well, read_noise=REALISTIC.read_noise),
    "JPEG q80": dataclasses.replace(IDEAL, jpeg_quality=REALISTIC.jpeg_quality),
    "realistic (all)": REALISTIC,
}

_IDEAL_LIDAR = lidar_preset("ideal")
LIDAR_VARIANTS = {
    **{f"preset {k}": v for k, v in LIDAR_PRESETS.items()},
    "ideal + random phase": dataclasses.replace(_IDEAL_LIDAR, phase_jitter=True),
    "ideal + footprint (3 sub-rays)": dataclasses.replace(_IDEAL_LIDAR, sub_rays=3, divergence_mrad=5.0),
    "ideal + surface returns": dataclasses.replace(_IDEAL_LIDAR, surface_returns=True),
}


def _poses(frames: int, seed: int = 0):
    building = generate_building(builtin_domain("cafeteria"), seed)
    with World(building, camera=CameraConfig(imaging=IDEAL), lidar=_IDEAL_LIDAR) as world:
        rng = np.random.default_rng(seed)
        poses = [tuple(float(v) for v in f.pose) for f in drive(world, rng, frames)]
    return building, poses


def camera_costs(frames: int, rounds: int = 3) -> dict:
    building, poses = _poses(frames)
    times = {k: [] for k in CAMERA_VARIANTS}
    with World(building, camera=CameraConfig(imaging=IDEAL), lidar=_IDEAL_LIDAR) as world:
        cams = {k: Camera(world.client, CameraConfig(imaging=v)) for k, v in CAMERA_VARIANTS.items()}
        rng = np.random.default_rng(0)
        for _ in range(rounds):  # interleaved: every variant sees the same load
            for k, cam in cams.items():
                t = time.perf_counter()
                for pose in poses:
                    light = building.light_at(pose[0], pose[1])
                    cam.render(pose, light, world.label_lut, building.ceiling_rgb, rng=rng, motion=(0.8, 0.6, 0.1))
                times[k].append(1e3 * (time.perf_counter() - t) / len(poses))
    ms = {k: float(np.median(v)) for k, v in times.items()}
    return {k: {"ms": v, "ratio_to_ideal": v / ms["ideal"]} for k, v in ms.items()}


def lidar_costs(frames: int, rounds: int = 3) -> dict:
    building, poses = _poses(frames)
    times = {k: [] for k in LIDAR_VARIANTS}
    with World(building, camera=CameraConfig(imaging=IDEAL), lidar=_IDEAL_LIDAR) as world:
        lidars = {
            k: Lidar(world.client, v, footprint_half=world.lidar.footprint_half) for k, v in LIDAR_VARIANTS.items()
        }
        rng = np.random.default_rng(0)
        for _ in range(rounds):
            for k, lidar in lidars.items():
                t = time.perf_counter()
                for pose in poses:
                    lidar.scan(pose, world.label_lut, rng)
                times[k].append(1e3 * (time.perf_counter() - t) / len(poses))
    ms = {k: float(np.median(v)) for k, v in times.items()}
    base = ms["preset ideal"]
    return {
        k: {"ms": v, "ratio_to_ideal": v / base, "native_beams": LIDAR_VARIANTS[k].native_beams} for k, v in ms.items()
    }


def leg_hit_rates(ranges: list[float], scans: int) -> dict:
    """Per preset and range: share of scans with a return from a 2.5-cm leg straight ahead."""
    office = builtin_domain("office")
    out = {}
    for name, lidar in LIDAR_PRESETS.items():
        rates = []
        for d in ranges:
            leg = ObjectSpec(
                "leg",
                [Part("cylinder", (LEG_RADIUS, 0.43), (0, 0, 0.215), (0.2, 0.2, 0.2), sem.CHAIR_LEG)],
                (LEG_RADIUS, LEG_RADIUS),
                1.0 + d,
                4.0,
            )
            with World(
                single_room(office, 8.0, 8.0, [leg]), camera=CameraConfig(8, 8, imaging=IDEAL), lidar=lidar
            ) as w:
                w.lidar.set_misregistration(0.0, (0.0, 0.0))
                w.reset_robot(1.0, 4.0, 0.0)
                hits = 0
                for k in range(scans):
                    _, classes = w.lidar.scan((1.0, 4.0, 0.0), w.label_lut, np.random.default_rng(k))
                    hits += bool((classes == sem.CHAIR_LEG).any())
            rates.append(hits / scans)
        spacing = math.radians(lidar.native_step_deg)
        limit = [min(1.0, 2 * math.asin(LEG_RADIUS / d) / spacing) for d in ranges]
        out[name] = {"hit_rate": rates, "spacing_limit": limit, "spacing_deg": lidar.native_step_deg}
    return {"ranges_m": ranges, "presets": out}


def generation_rate(samples: int, workers: int) -> dict:
    out = {}
    for sensors in ("ideal", "realistic"):
        tmp = Path(tempfile.mkdtemp())
        try:
            cfg = DatasetConfig(
                domains="base",
                samples=samples,
                seed=3,
                samples_per_shard=max(1, samples // (2 * workers)),
                sensors=sensors,
            )
            t = time.perf_counter()
            generate(cfg, tmp / "ds", workers=workers)
            secs = time.perf_counter() - t
        finally:
            shutil.rmtree(tmp)
        out[sensors] = {"frames_per_s": samples / secs, "paper_pairs_min": PAPER_PAIRS / (samples / secs) / 60}
    out["ratio"] = out["ideal"]["frames_per_s"] / out["realistic"]["frames_per_s"]
    return out


def markdown(r: dict, command: str) -> str:
    lines = [
        "# Sensor models: what each effect costs, and what each lidar sees of a chair leg",
        "",
        "| | |",
        "|---|---|",
        f"| command | `{command}` |",
        "| data | [sensors-bench.json](sensors-bench.json) |",
        f"| commit, date | `{r['commit']}` (with the working tree it ran on), {r['date']} |",
        f"| machine | {r['machine']} |",
        "",
        "Camera (160×120 output, render + imaging, median of interleaved rounds):",
        "",
        "| pipeline | ms/frame | × ideal |",
        "|---|---|---|",
    ]
    lines += [f"| {k} | {v['ms']:.2f} | {v['ratio_to_ideal']:.2f} |" for k, v in r["camera"].items()]
    lines += ["", "Lidar (one scan):", "", "| model | native beams | ms/scan | × ideal |", "|---|---|---|---|"]
    lines += [
        f"| {k} | {v['native_beams']} | {v['ms']:.2f} | {v['ratio_to_ideal']:.2f} |" for k, v in r["lidar"].items()
    ]
    legs = r["leg_hits"]
    head = " | ".join(f"{d:g} m" for d in legs["ranges_m"])
    lines += [
        "",
        f"Chair-leg hit rate (2.5-cm leg straight ahead, {r['leg_scans']} scans at random phases) against the "
        "beam-spacing limit min(1, w/Δ) in brackets:",
        "",
        f"| preset | Δ | {head} |",
        "|---|---|" + "---|" * len(legs["ranges_m"]),
    ]
    for name, v in legs["presets"].items():
        cells = " | ".join(f"{h:.2f} ({lim:.2f})" for h, lim in zip(v["hit_rate"], v["spacing_limit"]))
        lines.append(f"| {name} | {v['spacing_deg']:.2f}° | {cells} |")
    if r.get("generation"):
        g = r["generation"]
        lines += [
            "",
            f"Dataset generation ({r['gen_samples']} frames, {r['gen_workers']} workers, base domains, 160×120):",
            "",
            "| sensors | frames/s | the paper's 91,951 pairs |",
            "|---|---|---|",
        ]
        for k in ("ideal", "realistic"):
            lines.append(f"| {k} | {g[k]['frames_per_s']:.1f} | {g[k]['paper_pairs_min']:.0f} min |")
        lines.append(f"\nideal / realistic throughput = {g['ratio']:.2f}.")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=40, help="poses per timing round")
    ap.add_argument("--leg-scans", type=int, default=200)
    ap.add_argument("--gen-samples", type=int, default=800, help="frames for the generation timing (0: skip)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None, help="write OUT.json and OUT.md")
    args = ap.parse_args()
    r = {
        "commit": git_commit(),
        "date": date.today().isoformat(),
        "machine": f"{platform.machine()}, {__import__('os').cpu_count()} CPU cores, no GPU, PyBullet TinyRenderer",
        "camera": camera_costs(args.frames),
        "lidar": lidar_costs(args.frames),
        "leg_scans": args.leg_scans,
        "leg_hits": leg_hit_rates([0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 4.8], args.leg_scans),
        "gen_samples": args.gen_samples,
        "gen_workers": args.workers,
    }
    if args.gen_samples:
        r["generation"] = generation_rate(args.gen_samples, args.workers)
    command = "python benchmarks/bench_sensors.py" + (f" --out {args.out}" if args.out else "")
    text = markdown(r, command)
    print(text)
    if args.out:
        Path(args.out + ".json").write_text(json.dumps(r, indent=2) + "\n")
        Path(args.out + ".md").write_text(text)


if __name__ == "__main__":
    main()
