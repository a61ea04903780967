"""``ncl-nav train``: a PPO run with its provenance record beside the policy."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from envs.domains import resolve_domains
from ncl_nav.experiments.provenance import command_line
from ncl_nav.nav.perception import resolve_perception
from ncl_nav.rl.config import TrainConfig


@dataclass(frozen=True, kw_only=True)
class TrainRun:
    """``ncl-nav train``: a PPO agent (Stable-Baselines3) with a perception in the loop."""

    train: TrainConfig = field(default_factory=TrainConfig)
    out: str = field(metadata={"help": "run folder"})
    progress: bool = field(default=True, metadata={"help": "no progress bar"})
    verbose: bool = field(default=True, metadata={"cli": False})

    def __post_init__(self):
        resolve_perception(self.train.perception)  # bad names fail before any worker starts
        resolve_domains(self.train.domains)


def train_run(run: TrainRun) -> dict:
    """Train, then write ``provenance.json`` into the run folder; returns a summary."""
    from ncl_nav.rl.ppo import provenance, train

    t0 = time.perf_counter()
    train(run.train, run.out, progress_bar=run.progress, verbose=1 if run.verbose else 0)
    wall = time.perf_counter() - t0
    record = provenance(run.out, command_line() or f"train {run.train}", wall)
    (Path(run.out) / "provenance.json").write_text(json.dumps(record, indent=2) + "\n")
    return {
        "command": "train",
        "out": run.out,
        "seconds": wall,
        "timesteps": run.train.timesteps,
        "steps_per_second": run.train.timesteps / wall,
        "policy": str(Path(run.out) / "policy.safetensors"),
    }
