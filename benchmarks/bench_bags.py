"""ROS bag round trips and real-data throughput: export a simulated drive as bags, import them back,
and measure what came back and how fast.

    python benchmarks/bench_bags.py                      # 150-frame office drive, 160x120
    python benchmarks/bench_bags.py --samples 300 --out runs/bench-bags

For each bag kind (ROS 1 raw / JPEG, ROS 2 sqlite3 / mcap raw) the drive is exported with stamp
jitter, imported with ``--slop 0.2`` (the simulated RPLIDAR A1's scans finish up to 0.18 s before
an image), and compared with the drive frame by frame (matched by stamp): RGB error, scan error
(no returns compared as such), pose error, and the share of frames paired with their own scan.
Then NCL is adapted on frame 0 of the imported ROS 1 JPEG bag and ``segment`` timed over every
frame (masks as PNGs, no video), with its mIoU against the drive. Import and segment throughput
are frames per second on this machine, measured side by side in this run.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

from envs.bagfiles import BagExportConfig, BagImportConfig, export_bag, import_bags
from envs.dataset import DatasetConfig, generate
from ncl_nav.experiments.real import (
    AdaptRun,
    Frames,
    LabelsImportRun,
    LabelsSimulateRun,
    SegmentRun,
    adapt_run,
    labels_import,
    labels_simulate,
    segment_run,
)

KINDS = {
    "ros1-raw": ("drive.bag", BagExportConfig(format="ros1", image_encoding="raw", scan_jitter=0.005)),
    "ros1-jpeg": ("drive-jpeg.bag", BagExportConfig(format="ros1", image_encoding="jpeg", scan_jitter=0.005)),
    "ros2-sqlite3": ("drive-sqlite3", BagExportConfig(format="ros2", storage="sqlite3", scan_jitter=0.005)),
    "ros2-mcap": ("drive-mcap", BagExportConfig(format="ros2", storage="mcap", scan_jitter=0.005)),
}


def compare(sim: Frames, imported: Frames) -> dict:
    """Frame-by-frame differences between the drive and what the bag gave back."""
    ts, ds = sim.stamps(), imported.stamps()
    rgb_err, pose_err, own = [], [], 0
    for i, t in enumerate(ds):
        k = int(np.argmin(np.abs(ts - t)))
        a, b = sim.get(k, "rgb").astype(np.int16), imported.get(i, "rgb").astype(np.int16)
        rgb_err.append(np.abs(a - b).mean())
        pose_err.append(float(np.abs(sim.get(k, "pose") - imported.get(i, "pose")).max()))
        # Paired with its own scan: the very ranges the drive recorded with this image.
        own += bool(np.array_equal(sim.get(k, "scan"), imported.get(i, "scan")))
    return {
        "frames": len(ds),
        "rgb_mean_abs_err": float(np.mean(rgb_err)),
        "rgb_max_frame_err": float(np.max(rgb_err)),
        "pose_max_err": float(np.max(pose_err)),
        "own_scan_share": own / max(len(ds), 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=150)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--out", default="runs/bench-bags")
    ap.add_argument("--json", default=None, help="write the results here too")
    args = ap.parse_args()
    out = Path(args.out)
    sim_dir = out / "sim"
    generate(
        DatasetConfig(domains="office", samples=args.samples, samples_per_shard=args.samples, seed=args.seed),
        sim_dir,
        workers=1,
    )
    sim = Frames(sim_dir)
    rows = {}
    for kind, (name, cfg) in KINDS.items():
        bag, data = out / name, out / f"imported-{kind}"
        for p in (bag, data):
            subprocess.run(["rm", "-rf", str(p)], check=True)
        t0 = time.perf_counter()
        summary = export_bag(sim_dir, bag, cfg)
        t1 = time.perf_counter()
        topic = "/camera/image_raw/compressed" if cfg.image_encoding == "jpeg" else "/camera/image_raw"
        manifest = import_bags(
            BagImportConfig(
                bags=(str(bag),),
                image_topic=topic,
                camera_info_topic="/camera/camera_info",
                odom_topic="/odom",
                slop=0.2,
            ),
            data,
        )
        t2 = time.perf_counter()
        row = compare(sim, Frames(data))
        sync = manifest["source"]["sync"]
        row.update(
            export_frames_per_s=args.samples / (t1 - t0),
            import_frames_per_s=manifest["total_samples"] / (t2 - t1),
            scans=summary["scans"],
            pairs=sync["pairs"],
            dropped_images=sync["dropped_images"],
            dt_mean=sync["dt"]["mean"],
            dt_max_abs=sync["dt"]["max_abs"],
        )
        rows[kind] = row
        print(kind, json.dumps(row))
    data = out / "imported-ros1-jpeg"
    labels_simulate(LabelsSimulateRun(data=str(sim_dir), frames=(0,), name="stamp", out=str(out / "labels")))
    labels_import(LabelsImportRun(sources=(str(out / "labels"),), data=str(data)))
    adapted = adapt_run(AdaptRun(data=str(data), support=(0,), method="ncl", out=str(out / "adapted.safetensors")))
    seg = segment_run(
        SegmentRun(
            data=str(data),
            adapted=str(out / "adapted.safetensors"),
            truth=str(sim_dir),
            out=str(out / "seg"),
            video=False,
        )
    )
    result = {
        "command": "python benchmarks/bench_bags.py " + " ".join(f"--{k} {v}" for k, v in vars(args).items() if v),
        "machine": f"{platform.machine()}, {platform.python_version()}",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "round_trips": rows,
        "adapt_seconds": adapted["seconds"],
        "segment": {k: seg[k] for k in ("frames", "frames_per_s", "miou", "labelled_frames", "shield")},
    }
    print("adapt", f"{adapted['seconds']:.1f} s;", "segment", json.dumps(result["segment"]))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
