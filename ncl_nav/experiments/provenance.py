"""Provenance records: what command, data, config, machine and date produced an artifact.

Written beside every shipped weights file and policy, and into every result, so a number can
be traced to the command that made it.
"""

from __future__ import annotations

import datetime
import platform
import sys
from pathlib import Path

from envs.config import to_dict
from ncl.train import PretrainConfig


def command_line() -> str | None:
    """The ``ncl-nav ...`` command being run (the console script or ``python -m ncl_nav.cli``)."""
    if sys.argv and (
        "ncl-nav" in sys.argv[0] or Path(sys.argv[0]).parts[-2:] in (("ncl_nav", "cli"), ("cli", "__main__.py"))
    ):
        return "ncl-nav " + " ".join(sys.argv[1:])
    return None


def git_commit() -> str:
    """The short commit id of the working tree, or "unknown" outside a git checkout."""
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return out.stdout.strip()


def cpu_kind() -> dict:
    """The kind of CPU a result was computed on, as far as it decides torch's arithmetic: the
    processor's model name and a digest of its feature flags (both from ``/proc/cpuinfo``, where
    ``lscpu`` reads them; two hosts that show the same model name may still differ in features,
    and so in the kernels oneDNN picks), torch's version and ATen vector capability, and the oneDNN
    instruction-set limit (``ONEDNN_MAX_CPU_ISA``; unset, oneDNN takes the processor's best).
    Closed-loop values are only reproducible on the same kind (docs/determinism.md)."""
    import hashlib
    import os

    import torch

    found: dict[str, str] = {}  # the first core's lines: every core of a host is the same kind
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            found.setdefault(key.strip(), value.strip())
    except OSError:  # not Linux: the platform's own name for it, and no flags
        pass
    model = found.get("model name") or platform.processor() or platform.machine()
    flags = " ".join(sorted((found.get("flags") or found.get("Features") or "").split()))  # x86 / ARM
    return {
        "cpu_model": model,
        "cpu_flags_sha256": hashlib.sha256(flags.encode()).hexdigest()[:12] if flags else None,
        "torch": torch.__version__,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "onednn_max_cpu_isa": os.environ.get("ONEDNN_MAX_CPU_ISA"),
    }


def run_record() -> dict:
    """Who made a result: the command, the commit, the machine and the UTC date (written into
    every benchmark report, so its tables can name them)."""
    import os

    import torch

    return {
        "command": command_line(),
        "commit": git_commit(),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}",
        "cpu": cpu_kind(),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
    }


def file_sha256(path) -> str:
    """The sha256 (hex) of a file's bytes: the identity of weights and policies in resume stores."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def data_record(root: Path) -> dict:
    """What a provenance record says about a dataset: its generation config and size."""
    from envs.shards import load_manifest

    manifest = load_manifest(root)  # the one validated reader: a broken manifest is one line, not a KeyError
    cfg = manifest["config"]
    w, h = cfg.get("resolution", (160, 120))
    sensors = cfg.get("sensors", "ideal")  # datasets written before the sensor presets had the ideal ones
    regenerate = (
        f"ncl-nav dataset generate --domains {','.join(cfg['domains'])} --samples {manifest['total_samples']} "
        f"--samples-per-shard {cfg['samples_per_shard']} --seed {cfg['seed']} --resolution {w}x{h} "
        + (f"--sensors {sensors} " if sensors != "custom" else "")
        + (f"--frame-every {cfg['frame_every']} " if cfg.get("frame_every", 1) != 1 else "")
        + f"--out {root}"
    )
    if sensors == "custom":  # a lidar or imaging config given in Python: the manifest holds it whole
        regenerate += "  # custom sensors: see the manifest's camera.imaging and lidar records"
    return {
        "path": str(root),
        "domains": cfg.get("domains"),
        "samples": manifest["total_samples"],
        "seed": cfg.get("seed"),
        "samples_per_shard": cfg.get("samples_per_shard"),
        "resolution": cfg.get("resolution"),
        "sensors": sensors,  # "custom": see the manifest's camera.imaging and lidar records
        "shards": len(manifest["shards"]),
        "regenerate": regenerate,
    }


def pretrain_record(
    method: str,
    config: PretrainConfig,
    model,
    data,
    root: Path,
    domains,
    figures: dict,
    note: str | None = None,
    command: str | None = None,
) -> dict:
    """The provenance JSON written beside pretrained weights (``command``: the driver's, for a run
    made by a worker process, whose own argv is not the command)."""
    import torch

    trainable, total = model.parameter_counts()
    record = {
        "method": method,
        "command": command or command_line(),
        "pretrain": to_dict(config),
        "model": model.config.to_dict(),
        "data": data_record(root),
        "data_domains": domains,
        "frames": len(data),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": f"{platform.machine()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}",
        "params": {"trainable": trainable, "total": total},
        "figures": figures,
    }
    if note:
        record["note"] = note
    return record
