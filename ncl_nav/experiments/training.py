"""``ncl-nav train``: a PPO run with its provenance record beside the policy; with ``--seeds``, one
run per training seed, as work items of the execution layer (:mod:`~ncl_nav.experiments.execution`:
a local pool or Ray), each in ``<out>/seed<N>`` and each resumable from its own checkpoints."""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from envs.config import ConfigError, check_bounds
from envs.domains import resolve_domains
from ncl_nav.experiments.execution import ExecutionConfig, WorkItem, run_items
from ncl_nav.experiments.jsonfiles import strict_json
from ncl_nav.experiments.provenance import command_line, git_commit
from ncl_nav.nav.perception import resolve_perception
from ncl_nav.rl.config import TrainConfig


@dataclass(frozen=True, kw_only=True)
class TrainRun:
    """``ncl-nav train``: a PPO agent (Stable-Baselines3) with a perception in the loop."""

    train: TrainConfig = field(default_factory=TrainConfig)
    out: str = field(metadata={"help": "run folder (with --seeds: one seed<N> folder per seed in it)"})
    seeds: tuple[int, ...] = field(
        default=(),
        metadata={
            "items": {"min": 0},
            "help": "training seeds, comma-separated: one run each, replacing --seed (default: --seed only)",
        },
    )
    execution: ExecutionConfig = field(
        default_factory=lambda: ExecutionConfig(workers=1),
        metadata={
            "nested": {
                "help": {
                    "workers": "with --seeds: training runs at a time (each uses --n-envs processes of its own)",
                }
            }
        },
    )
    progress: bool = field(default=True, metadata={"help": "no progress bar"})
    verbose: bool = field(default=True, metadata={"cli": False})
    # The command line recorded in provenance (a seed's run records the driver's command, which its
    # worker process does not know).
    command: str | None = field(default=None, metadata={"cli": False})

    def __post_init__(self):
        check_bounds(self)
        if len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"seeds = {list(self.seeds)} repeats a seed")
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
        # The commit at the start: a worktree may move on while a long run trains from it.
        sessions.append(
            {"started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "commit": git_commit(), "seconds": None}
        )
        sessions_path.write_text(json.dumps(sessions, indent=2) + "\n")
    t0 = time.perf_counter()
    train(run.train, run.out, progress_bar=run.progress, verbose=1 if run.verbose else 0)
    if finished:
        wall = json.loads((out / "provenance.json").read_text())["seconds"]
    else:
        sessions[-1]["seconds"] = round(time.perf_counter() - t0, 1)
        sessions_path.write_text(json.dumps(sessions, indent=2) + "\n")
        wall = sum(x["seconds"] or 0.0 for x in sessions)
        record = provenance(run.out, run.command or command_line() or f"train {run.train}", wall)
        commits = list(dict.fromkeys(x.get("commit") or "unrecorded" for x in sessions))
        record["commit"] = commits[0] if len(commits) == 1 else ", ".join(commits)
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


def train_seed(run: TrainRun, seed: int) -> dict:
    """One seed of a ``--seeds`` run: :func:`train_run` with ``train.seed = seed`` in
    ``<out>/seed<seed>`` (a work item of :func:`train_seeds`)."""
    single = dataclasses.replace(
        run,
        train=dataclasses.replace(run.train, seed=seed),
        out=str(Path(run.out) / f"seed{seed}"),
        seeds=(),
        command=f"{run.command or command_line() or 'train'} (seed {seed})",
    )
    return train_run(single)


def train_seeds(run: TrainRun) -> dict:
    """Every seed of ``run.seeds`` on ``run.execution``'s backend; writes ``<out>/seeds.json`` (each
    seed's summary, in seed order) and returns it. A seed that fails does not stop the others
    (:class:`~ncl_nav.experiments.execution.SweepError` after they finish); a rerun resumes each
    unfinished seed from its checkpoints and keeps the finished ones."""
    parallel = run.execution.backend == "ray" or run.execution.workers > 1
    # Progress bars of parallel runs would garble each other: the sweep's own bar counts seeds.
    base = dataclasses.replace(run, progress=run.progress and not parallel, command=run.command or command_line())
    items = [
        WorkItem({"seed": s}, "ncl_nav.experiments.training:train_seed", (base, s), cpus=run.train.n_envs)
        for s in run.seeds
    ]
    rows = run_items(items, run.execution, desc="seeds", progress=run.progress and parallel)
    report = {"command": base.command or "train", "seeds": list(run.seeds), "runs": rows}
    out = Path(run.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "seeds.json").write_text(strict_json(report, default=str) + "\n")
    return report


@dataclass(frozen=True, kw_only=True)
class PolicyExportRun:
    """``ncl-nav policy export``: one stage of a training run (its warm start, a checkpoint, or
    the finished run) as a policy file, with its provenance beside it."""

    run: str = field(metadata={"help": "run folder written by ncl-nav train (one seed's: <out>/seed<N>)"})
    checkpoint: str = field(
        default="final",
        metadata={"help": "the stage: warm_start (the DAgger warm start), final, or a checkpoint's PPO steps (25000)"},
    )
    out: str = field(metadata={"help": "policy file to write (.safetensors; its provenance goes beside as .json)"})

    def __post_init__(self):
        if not self.out.endswith(".safetensors"):
            raise ConfigError(f"out = {self.out!r}: a policy file ends in .safetensors")


def export_policy(run: PolicyExportRun) -> dict:
    """Export ``run.checkpoint`` of ``run.run`` (:func:`ncl_nav.rl.ppo.export_checkpoint`); returns
    a summary."""
    from ncl_nav.rl.ppo import export_checkpoint

    record = export_checkpoint(run.run, run.checkpoint, run.out, command_line() or f"policy export {run}")
    return {
        "command": "policy export",
        "run": run.run,
        "checkpoint": run.checkpoint,
        "ppo_timesteps": record["stage"]["ppo_timesteps"],
        "policy": run.out,
        "provenance": str(Path(run.out).with_suffix(".json")),
    }
