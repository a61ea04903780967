"""``ncl-nav train``: a PPO run with its provenance record beside the policy."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from envs.config import check_bounds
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
        check_bounds(self)
        resolve_perception(self.train.perception)  # bad names fail before any worker starts
        resolve_domains(self.train.domains)


def train_run(run: TrainRun) -> dict:
    """Train (or resume: :func:`ncl_nav.rl.ppo.train`), then write ``provenance.json`` into the
    run folder; returns a summary. The seconds are summed over the sessions that trained it
    (``sessions.json``); a session that was interrupted has no end and counts 0, so a resumed
    run's seconds are a lower bound (provenance says how many sessions were interrupted)."""
    from ncl_nav.rl.ppo import provenance, resume_point, train

    out = Path(run.out)
    sessions_path = out / "sessions.json"
    point = resume_point(run.train, out)  # a folder with another config's run fails here
    finished = point == "finished" and (out / "provenance.json").is_file()
    resumed = point is not None and not finished and sessions_path.is_file()
    sessions = json.loads(sessions_path.read_text()) if resumed else []
    if not finished:  # an entry now, its seconds at the end: an interrupted session keeps None
        out.mkdir(parents=True, exist_ok=True)
        sessions.append({"started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "seconds": None})
        sessions_path.write_text(json.dumps(sessions, indent=2) + "\n")
    t0 = time.perf_counter()
    train(run.train, run.out, progress_bar=run.progress, verbose=1 if run.verbose else 0)
    if finished:
        wall = json.loads((out / "provenance.json").read_text())["seconds"]
    else:
        sessions[-1]["seconds"] = round(time.perf_counter() - t0, 1)
        sessions_path.write_text(json.dumps(sessions, indent=2) + "\n")
        wall = sum(x["seconds"] or 0.0 for x in sessions)
        record = provenance(run.out, command_line() or f"train {run.train}", wall)
        if len(sessions) > 1:  # resumed: the seconds count only the sessions that finished
            record["sessions"] = sessions
            record["interrupted_sessions"] = sum(x["seconds"] is None for x in sessions)
        (out / "provenance.json").write_text(json.dumps(record, indent=2) + "\n")
    return {
        "command": "train",
        "out": run.out,
        "seconds": wall,
        "timesteps": run.train.timesteps,
        # NaN when no session's time is known (a run finished by train() alone, found finished here).
        "steps_per_second": run.train.timesteps / wall if wall else float("nan"),
        "policy": str(Path(run.out) / "policy.safetensors"),
    }
