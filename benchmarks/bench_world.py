"""World benchmark: render, lidar and physics cost per frame, and dataset samples/s.

Prints per-domain timings of each stage on one core, then times a real multi-worker
dataset generation and projects the time for the paper's 91,951 pairs.

    python benchmarks/bench_world.py                 # defaults: 160x120, all domains
    python benchmarks/bench_world.py --samples 4000 --workers 2 --json
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time

import numpy as np

from envs.building import generate_building
from envs.bullet import p
from envs.dataset import DatasetConfig, generate, parse_resolution
from envs.domains import resolve_domains
from envs.recording import drive
from envs.specs import CameraConfig
from envs.world import World

PAPER_PAIRS = 91_951


def stage_costs(domain, resolution, frames: int, seed: int = 0) -> dict:
    """Milliseconds per frame for world build, render, lidar, physics (one control step)."""
    t0 = time.perf_counter()
    building = generate_building(domain, seed)
    world = World(building, camera=CameraConfig(*resolution))
    build_s = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    poses = [f.pose.copy() for f in drive(world, rng, frames)]  # realistic viewpoints
    render = lidar = physics = 0.0
    for pose in poses:
        pose = tuple(float(v) for v in pose)
        light = building.light_at(pose[0], pose[1])
        t = time.perf_counter()
        world.camera.render(pose, light, world.label_lut, building.ceiling_rgb, rng=rng)
        render += time.perf_counter() - t
        t = time.perf_counter()
        world.lidar.scan(pose, world.label_lut, rng)
        lidar += time.perf_counter() - t
    world.reset_robot(*[float(v) for v in poses[0]])
    t = time.perf_counter()
    for _ in range(frames):
        world.step(0.5, 0.3)
    physics = time.perf_counter() - t
    bodies = p.getNumBodies(physicsClientId=world.client)
    world.close()
    n = len(poses)
    return {
        "domain": domain.name,
        "build_s": build_s,
        "bodies": bodies,
        "render_ms": 1e3 * render / n,
        "lidar_ms": 1e3 * lidar / n,
        "physics_ms": 1e3 * physics / frames,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--domains", default="all")
    ap.add_argument("--resolution", default="160x120")
    ap.add_argument("--frames", type=int, default=100, help="frames per domain for the stage timings")
    ap.add_argument("--samples", type=int, default=4000, help="samples for the generation timing (0: skip)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    resolution = parse_resolution(args.resolution)
    domains = resolve_domains(args.domains)
    rows = [stage_costs(d, resolution, args.frames) for d in domains]
    print(f"stage costs at {args.resolution}, one core, ms per frame (physics = one 10 Hz control step = 24 x 240 Hz):")
    print(f"{'domain':<10} {'bodies':>6} {'build s':>8} {'render':>7} {'lidar':>6} {'physics':>8}")
    for r in rows:
        print(
            f"{r['domain']:<10} {r['bodies']:>6} {r['build_s']:>8.2f} {r['render_ms']:>7.2f} {r['lidar_ms']:>6.2f} "
            f"{r['physics_ms']:>8.2f}"
        )
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("render_ms", "lidar_ms", "physics_ms")}
    print(f"{'mean':<10} {'':>6} {'':>8} {mean['render_ms']:>7.2f} {mean['lidar_ms']:>6.2f} {mean['physics_ms']:>8.2f}")
    summary = {"resolution": args.resolution, "stages": rows, "mean": mean}
    if args.samples:
        out = tempfile.mkdtemp(prefix="ncl-nav-bench-")
        try:
            cfg = DatasetConfig(domains=args.domains, samples=args.samples, resolution=resolution, seed=0)
            t = time.perf_counter()
            generate(cfg, out, workers=args.workers)
            wall = time.perf_counter() - t
        finally:
            shutil.rmtree(out, ignore_errors=True)
        rate = args.samples / wall
        projected = PAPER_PAIRS / rate
        print(
            f"generation: {args.samples} samples, {args.workers} workers, {wall:.1f} s -> {rate:.1f} samples/s; "
            f"projected for {PAPER_PAIRS:,} pairs: {projected / 60:.1f} min"
        )
        summary.update(
            {
                "samples": args.samples,
                "workers": args.workers,
                "wall_s": wall,
                "samples_per_s": rate,
                "projected_paper_min": projected / 60,
            }
        )
    if args.json:
        print(json.dumps(summary, sort_keys=True))


if __name__ == "__main__":
    main()
