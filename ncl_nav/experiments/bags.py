"""Bag experiments: import ROS 1 / ROS 2 bags as a dataset (``ncl-nav bag import``), and write a
dataset as a bag (``ncl-nav dataset export-bag``). The work is :mod:`envs.bagfiles`'; this layer
times it, shows progress and words the summary."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

from envs.bagfiles import BagExportConfig, BagImportConfig
from envs.config import check_bounds


@dataclass(frozen=True, kw_only=True)
class BagImportRun:
    """``ncl-nav bag import``: read images, scans (and optionally camera info, /tf_static, odometry and
    commands) from ROS 1 / ROS 2 bags, pair each image with the scan nearest in stamp, and write an
    ncl-nav dataset (no labels: 255). An interrupted import resumes."""

    bag: BagImportConfig = field(default_factory=BagImportConfig, metadata={"nested": {}})
    out: str = field(metadata={"help": "output dataset directory"})
    quiet: bool = field(default=False, metadata={"help": "no progress bar"})

    def __post_init__(self):
        check_bounds(self)


@dataclass(frozen=True, kw_only=True)
class BagExportRun:
    """``ncl-nav dataset export-bag``: write a dataset as a ROS 1 / ROS 2 bag (image, camera info,
    scan, odometry, /tf_static), optionally with scan-stamp jitter and decoy scans to test pairing."""

    dir: str = field(metadata={"positional": True, "help": "dataset directory"})
    out: str = field(metadata={"help": "output bag (.bag file for ros1, a directory for ros2)"})
    export: BagExportConfig = field(default_factory=BagExportConfig, metadata={"nested": {}})
    quiet: bool = field(default=False, metadata={"help": "no progress bar"})

    def __post_init__(self):
        check_bounds(self)


class _LateBar:
    """A tqdm bar opened at its first update, not before: the import's first update comes once the bags'
    topics have checked out, so input refused before then (a missing bag, a missing topic) prints an
    error and no bar."""

    def __init__(self, **options):
        self._options, self._bar = options, None

    def update(self, n: int) -> None:
        """Advance the bar by ``n`` frames, opening it first."""
        from tqdm import tqdm

        if self._bar is None:
            self._bar = tqdm(**self._options)
        self._bar.update(n)

    def close(self) -> None:
        """Close the bar, if it was opened."""
        if self._bar is not None:
            self._bar.close()


def import_bag_run(run: BagImportRun) -> dict:
    """Import ``run.bag`` into ``run.out``; returns the summary (frames, shards, sync, geometry)."""
    from envs.bagfiles import import_bags

    t0 = time.perf_counter()
    # The frame count is known only once the bags have been read: the bar counts without a total.
    bar = _LateBar(unit="frame", desc="importing", disable=run.quiet, file=sys.stderr)
    try:
        manifest = import_bags(run.bag, run.out, progress=bar.update)
    finally:
        bar.close()
    source = manifest["source"]
    return {
        "command": "bag import",
        "out": run.out,
        "domain": manifest["config"]["domains"][0],
        "samples": manifest["total_samples"],
        "shards": len(manifest["shards"]),
        "resolution": manifest["config"]["resolution"],
        "seconds": time.perf_counter() - t0,
        "sync": source["sync"],
        "slop": source["slop"],
        "geometry": source["geometry"],
        "geometry_known": manifest["config"]["geometry_known"],
        "bearings_frame": manifest["config"]["lidar"].get("bearings_frame"),
        "velocity": source["velocity"],
        "bags": [b["path"] for b in source["bags"]],
    }


def import_lines(summary: dict) -> list[str]:
    """What ``bag import`` prints: the frames written, the pairing, the Δt histogram, the geometry."""
    s, dt = summary["sync"], summary["sync"]["dt"]
    w, h = summary["resolution"]
    lines = [
        f"imported {summary['samples']} frames ({w}x{h}) in {summary['shards']} shards to {summary['out']} "
        f"as domain {summary['domain']} ({summary['seconds']:.1f} s)",
        f"  images {s['images']} ({s['images_in_window']} in the window), scans {s['scans']}, pairs {s['pairs']}, "
        f"kept {s['frames']}; dropped images {s['dropped_images']}, unused scans {s['unused_scans']}",
        f"  image - scan stamp: mean {dt['mean']:+.4f} s, std {dt['std']:.4f} s, max |dt| {dt['max_abs']:.4f} s "
        f"(slop {summary['slop']} s)",
    ]
    edges, counts = dt["histogram"]["edges"], dt["histogram"]["counts"]
    lines.append(f"  dt histogram over [{edges[0]:+.3f}, {edges[-1]:+.3f}] s: {' '.join(map(str, counts))}")
    g = summary["geometry"]
    lines.append(
        f"  geometry: camera mount {g['camera']}, lidar mount {g['lidar']}, intrinsics {g['intrinsics']}; "
        f"velocity from {summary['velocity']}"
    )
    if not summary["geometry_known"]:
        lines.append(
            "  the camera's K or its mount is unknown: a shield replay on this dataset will be disabled "
            "(give --camera-yaml, or record /tf_static and camera info)"
        )
    if summary.get("bearings_frame") != "base":
        lines.append("  lidar mount unknown: bearings are the scanner's own; a shield replay will be disabled")
    return lines


def export_bag_run(run: BagExportRun) -> dict:
    """Write the dataset ``run.dir`` as a bag at ``run.out``; returns the summary."""
    from tqdm import tqdm

    from envs.bagfiles import export_bag
    from envs.shards import load_manifest

    total = load_manifest(run.dir)["total_samples"]
    t0 = time.perf_counter()
    with tqdm(total=total, unit="frame", desc="exporting", disable=run.quiet, file=sys.stderr) as bar:
        summary = export_bag(run.dir, run.out, run.export, progress=bar.update)
    return {**summary, "seconds": time.perf_counter() - t0}


def export_lines(summary: dict) -> list[str]:
    """What ``dataset export-bag`` prints."""
    fmt = summary["format"] + (f" ({summary['storage']})" if summary["format"] == "ros2" else "")
    topics = ", ".join(f"{t} {n}" for t, n in summary["topics"].items())
    return [
        f"wrote {summary['frames']} frames ({summary['duration_s']:.1f} s of drive) as a {fmt} bag to "
        f"{summary['out']} ({summary['seconds']:.1f} s)",
        f"  messages: {topics}",
        f"  scans {summary['scans']}, of them {summary['decoy_scans']} decoys; images {summary['image_encoding']}",
    ]
