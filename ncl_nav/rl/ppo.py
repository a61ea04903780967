"""PPO training for ``NCLIndoorNav-v0`` (Stable-Baselines3).

:func:`train` builds ``n_envs`` envs in a ``SubprocVecEnv`` (each with its own perception
plug-in, or with clients of one segmenter served from the learner process:
``TrainConfig.serve_perception``, :mod:`ncl_nav.nav.perception.served`), wraps them in
``VecNormalize`` on the vector keys only (the freespace mask is an image and is scaled by
SB3), and trains ``MultiInputPolicy`` with :class:`~ncl_nav.rl.policy.NavExtractor`.
Evaluation and checkpoint callbacks, TensorBoard logs and SB3's progress bar come with it. A
run folder holds ``config.json``, SB3's ``model.zip`` + ``vecnormalize.pkl`` (to resume
training), and ``policy.safetensors``, the pickle-free export that ``ncl-nav evaluate`` and
the shipped policy use. With ``bc_episodes > 0`` the policy starts from a DAgger warm start
(:mod:`ncl_nav.rl.imitation`).

A run resumes: the warm start is saved as ``checkpoints/warm_start.zip`` (+ its
``VecNormalize``) when it ends, PPO every ``checkpoint_every`` steps, and :func:`train` on a
folder that holds a run of the same config continues from the latest of them (a finished run
is not trained again). A resumed run continues the same recipe but is not bit-identical to an
uninterrupted one: the envs restart their episodes and the rollout buffer starts empty.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from envs.config import ConfigError
from envs.domains import resolve_domains
from ncl.devices import resolve_device
from ncl_nav.nav.perception import resolve_perception
from ncl_nav.rl.config import ImitationConfig, TrainConfig
from ncl_nav.rl.imitation import warm_start
from ncl_nav.rl.policy import (
    POLICY_KWARGS,
    RANDOM,
    VECTOR_KEYS,
    _sb3_extractor,
    export,
    resolve_policy,
    start_from,
    stored_train_config,
)


def env_kwargs(config: TrainConfig) -> dict:
    """The ``gym.make`` arguments of a run, resolved once: the domains as frozen
    :class:`~envs.domains.Domain` objects and the perception as a
    :class:`~ncl_nav.nav.perception.PerceptionSpec`, which travel to the workers as they are
    (a domain file is read here, not in every worker)."""
    return {
        "config": config.env_config,
        "perception": resolve_perception(config.perception),
        "shield": config.shield,
        "domains": tuple(resolve_domains(config.domains)),
        "sensors": config.sensors,
        "device": config.device,
    }


def make_env_fn(kwargs: dict, seed: int):
    """A picklable env factory for (Subproc|Dummy)VecEnv, with SB3's Monitor recording success."""

    def make():
        from stable_baselines3.common.monitor import Monitor

        import ncl_nav  # noqa: F401  (registers the env in the worker)

        torch.set_num_threads(1)
        env = Monitor(gym.make("NCLIndoorNav-v0", **kwargs), info_keywords=("is_success",))
        env.reset(seed=seed)
        return env

    return make


def train(
    config: TrainConfig, out: str | Path, progress_bar: bool = True, verbose: int = 1, callbacks: list | None = None
):
    """Train a PPO agent; writes the run folder ``out``. Returns the SB3 model. ``callbacks``
    (SB3 callbacks) run beside the evaluation and checkpoint ones. With ``serve_perception``
    (:func:`serves_perception`) one segmenter in this process predicts the workers' frames."""
    from stable_baselines3 import PPO

    out = Path(out)
    resume = resume_point(config, out)
    if resume is None and config.init_policy:
        if config.init_policy == RANDOM:
            raise ConfigError("--init-policy random: the random adversary has no weights to start from")
        resolve_policy(config.init_policy)  # a missing start fails before anything is written or spawned
    out.mkdir(parents=True, exist_ok=True)
    if resume == "finished":
        if verbose:
            print(f"{out}: already trained (policy.safetensors of this config); nothing to do")
        return PPO.load(out / "model.zip")
    (out / "config.json").write_text(json.dumps(dataclasses.asdict(config), indent=2) + "\n")
    torch.set_num_threads(config.torch_threads)
    kwargs = env_kwargs(config)
    server = perception_server(config, kwargs["perception"])
    if server is not None:  # the workers' envs get clients of one segmenter here
        kwargs["perception"] = server.client()
    try:
        return _train(config, out, kwargs, resume, progress_bar, verbose, callbacks)
    finally:
        if server is not None:
            server.close()
            # how well the workers' frames batched: frames, batches, sizes, adaptations shared
            stats = dataclasses.asdict(server.stats) | {"mean_batch": server.stats.mean_batch}
            (out / "perception_server.json").write_text(json.dumps(stats, indent=2) + "\n")


def serves_perception(config: TrainConfig) -> bool:
    """Whether a run serves its perception from the learner process (``serve_perception``:
    ``auto`` does for a learned perception on CUDA with more than one env — on the CPU each
    worker predicting its own frames in parallel is faster: ``docs/results/ppo.md``)."""
    if config.serve_perception != "auto":
        return config.serve_perception == "on"
    learned = resolve_perception(config.perception).learned
    return learned and config.n_envs > 1 and resolve_device(config.device) == "cuda"


def perception_server(config: TrainConfig, spec):
    """The :class:`~ncl_nav.nav.perception.served.PerceptionServer` of a run serving ``spec`` (its
    resolved perception, :func:`env_kwargs`), or None."""
    if not serves_perception(config):
        return None
    from ncl_nav.nav.perception.served import PerceptionServer

    return PerceptionServer(spec, device=config.device)


def _train(config: TrainConfig, out: Path, kwargs: dict, resume, progress_bar: bool, verbose: int, callbacks):
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    fns = [make_env_fn(kwargs, config.seed * 1000 + i) for i in range(config.n_envs)]
    venv = SubprocVecEnv(fns) if config.n_envs > 1 else DummyVecEnv(fns)
    keys = [k for k in VECTOR_KEYS if k in venv.observation_space.spaces]
    venv = VecNormalize(venv, norm_obs_keys=keys, norm_reward=True, clip_obs=10.0)
    eval_env = VecNormalize(
        DummyVecEnv([make_env_fn(kwargs, config.seed * 1000 + 10_000)]),
        norm_obs_keys=keys,
        training=False,
        norm_reward=False,
    )
    done = 0
    if resume is not None:  # the checkpoint's model and statistics, not a fresh model
        model_path, stats_path, done = resume
        venv = VecNormalize.load(str(stats_path), venv.venv)
        model = PPO.load(
            model_path, env=venv, tensorboard_log=str(out / "tb"), verbose=verbose, device=resolve_device(config.device)
        )
        if verbose:
            print(f"{out}: resuming from {model_path.name} ({done} PPO steps done)")
    else:
        model = PPO(
            "MultiInputPolicy",
            venv,
            n_steps=config.n_steps,
            batch_size=config.batch_size,
            n_epochs=config.n_epochs,
            learning_rate=config.learning_rate,
            gamma=config.gamma,
            gae_lambda=config.gae_lambda,
            clip_range=config.clip_range,
            ent_coef=config.ent_coef,
            target_kl=config.target_kl,
            policy_kwargs=POLICY_KWARGS | {"features_extractor_class": _sb3_extractor()},
            tensorboard_log=str(out / "tb"),
            seed=config.seed,
            device=resolve_device(config.device),
            verbose=verbose,
        )
    start_stats = None
    if resume is None:
        (out / "init_policy.json").unlink(missing_ok=True)  # an earlier attempt's start is not this run's
    if resume is None and config.init_policy:
        start = start_from(model, venv, config.init_policy)
        start_stats = {k: (rms.mean.copy(), rms.var.copy()) for k, rms in venv.obs_rms.items()}
        (out / "init_policy.json").write_text(json.dumps(start, indent=2) + "\n")
        if verbose:
            print(f"{out}: starting from {start['path']} (sha256 {start['sha256'][:12]})")
    if resume is None and config.bc_episodes:
        imitation = ImitationConfig(
            episodes=config.bc_episodes, rounds=config.dagger_rounds, round_episodes=config.dagger_episodes
        )
        history = warm_start(
            model,
            venv,
            kwargs,
            imitation,
            config.seed,
            workers=config.n_envs,
            log=print if verbose else lambda *_: None,
            obs_stats=start_stats,
        )
        (out / "imitation.json").write_text(json.dumps(history, indent=2) + "\n")
        (out / "checkpoints").mkdir(exist_ok=True)
        model.save(out / "checkpoints" / WARM_START)
        venv.save(str(out / "checkpoints" / WARM_START_STATS))
    per_env = max(1, config.n_envs)
    evaluation = EvalCallback(
        eval_env,
        n_eval_episodes=config.eval_episodes,
        eval_freq=max(1, config.eval_every // per_env),
        best_model_save_path=None,
        log_path=str(out / "eval"),
        deterministic=True,
        verbose=verbose,
    )
    _keep_eval_history(evaluation, out / "eval" / "evaluations.npz", done)
    checkpoint = CheckpointCallback(
        max(1, config.checkpoint_every // per_env), str(out / "checkpoints"), save_vecnormalize=True
    )
    # A resumed run keeps the evaluation and checkpoint grid of the uninterrupted one.
    evaluation.n_calls = checkpoint.n_calls = done // per_env
    callbacks = list(callbacks or []) + [evaluation, checkpoint]
    # Not learn(0): its first reset would move the warm start's observation statistics.
    if config.timesteps > done:  # timesteps = 0: the warm start alone is the policy
        model.learn(
            config.timesteps - done, callback=callbacks, progress_bar=progress_bar, reset_num_timesteps=done == 0
        )
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    export(model, venv, out / "policy.safetensors", config)
    venv.close()
    eval_env.close()
    return model


WARM_START, WARM_START_STATS = "warm_start.zip", "warm_start_vecnormalize.pkl"


def resume_point(config: TrainConfig, out: Path):
    """Where a run folder stands: None (start afresh), ``"finished"``, or (model zip,
    VecNormalize pickle, PPO steps done) of its latest checkpoint. A folder holding a run of
    another config is an error (a resumed run must not mix recipes)."""
    from envs.config import ConfigError

    stored = out / "config.json"
    if not stored.is_file():
        return None
    try:
        # Where and how it runs is not the recipe: a run started on the CPU may resume on a GPU,
        # served or not (and runs written before those fields have none).
        # A run written before --init-policy existed started from a fresh network.
        def recipe(d: dict) -> dict:
            return {k: v for k, v in {"init_policy": "", **d}.items() if k not in ("device", "serve_perception")}

        same = recipe(json.loads(stored.read_text())) == recipe(json.loads(json.dumps(dataclasses.asdict(config))))
    except json.JSONDecodeError:
        same = False
    ckpt = out / "checkpoints"
    has_work = (out / "policy.safetensors").is_file() or (ckpt.is_dir() and any(ckpt.iterdir()))
    if not same:
        if has_work:
            raise ConfigError(
                f"{out} holds a run of another config (its config.json differs); pass another --out to train this one"
            )
        return None
    if (out / "policy.safetensors").is_file() and (out / "model.zip").is_file():
        return "finished"
    saved = _ppo_checkpoints(ckpt)
    latest = saved[-1] if saved else None
    if latest is None and (ckpt / WARM_START).is_file() and (ckpt / WARM_START_STATS).is_file():
        latest = (ckpt / WARM_START, ckpt / WARM_START_STATS, 0)
    return latest


def _ppo_checkpoints(ckpt: Path) -> list[tuple[Path, Path, int]]:
    """The PPO checkpoints in a run's ``checkpoints`` folder that have their ``VecNormalize``
    statistics beside them, as (model zip, statistics pickle, PPO steps), by steps."""
    found = []
    for zip_path in ckpt.glob("rl_model_*_steps.zip") if ckpt.is_dir() else ():
        steps = int(zip_path.stem.split("_")[2])
        stats = ckpt / f"rl_model_vecnormalize_{steps}_steps.pkl"
        if stats.is_file():
            found.append((zip_path, stats, steps))
    return sorted(found, key=lambda c: c[2])


def _keep_eval_history(callback, path: Path, done: int) -> None:
    """Seed a fresh EvalCallback with the evaluations of the run's first ``done`` steps, which it
    would otherwise overwrite in ``evaluations.npz``."""
    if not done or not path.is_file():
        return
    d = np.load(path)
    keep = d["timesteps"] <= done
    callback.evaluations_timesteps = [int(t) for t in d["timesteps"][keep]]
    callback.evaluations_results = [list(r) for r in d["results"][keep]]
    callback.evaluations_length = [list(r) for r in d["ep_lengths"][keep]]
    if "successes" in d and len(d["successes"]) == len(keep):  # saved only when episodes report success
        callback.evaluations_successes = [list(r) for r in d["successes"][keep]]


def provenance(run: str | Path, command: str, seconds: float | None = None) -> dict:
    """The provenance record of a run folder: config, command, date, machine, training seconds
    and the evaluation callback's curve (``eval/evaluations.npz``)."""
    import datetime
    import platform

    run = Path(run)
    record = {
        "command": command,
        "config": json.loads((run / "config.json").read_text()),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": f"{platform.machine()}, torch {torch.__version__}",
        "seconds": seconds,
    }
    init = run / "init_policy.json"
    if init.is_file():  # the trained policy this run started from (--init-policy)
        record["init_policy"] = json.loads(init.read_text())
    imitation = run / "imitation.json"
    if imitation.is_file():  # the DAgger warm start's rounds (expert: ncl_nav.nav.agents.ScriptedAgent)
        record["imitation"] = json.loads(imitation.read_text())
    ev = run / "eval" / "evaluations.npz"
    if ev.is_file():
        d = np.load(ev)
        curve = [
            {
                "timesteps": int(t),
                "mean_reward": float(np.mean(r)),
                "success_rate": float(np.mean(s)) if "successes" in d else None,
            }
            for t, r, s in zip(d["timesteps"], d["results"], d["successes"] if "successes" in d else d["results"])
        ]
        record["eval_curve"] = curve
        record["eval_curve_note"] = (
            f"EvalCallback: {record['config']['eval_episodes']} deterministic episodes on "
            f"{record['config']['domains']}-domain buildings (env seeds offset 10000)"
        )
    return record


def checkpoint_files(run: str | Path, checkpoint: str) -> tuple[Path, Path, int | None]:
    """The SB3 model zip and ``VecNormalize`` pickle of one of a run folder's stages, and its PPO
    steps: ``warm_start`` (the DAgger warm start, 0 steps), ``final`` (the finished run; its steps
    are the config's) or a checkpoint's step count (``"25000"``). A stage the folder lacks is a
    one-line :class:`~envs.config.ConfigError` naming the ones it has."""
    run = Path(run)
    ckpt = run / "checkpoints"
    stages = {"final": (run / "model.zip", run / "vecnormalize.pkl", None)}
    stages[WARM_START.removesuffix(".zip")] = (ckpt / WARM_START, ckpt / WARM_START_STATS, 0)
    stages |= {str(steps): (zip_path, stats, steps) for zip_path, stats, steps in _ppo_checkpoints(ckpt)}
    have = [k for k, (z, v, _) in stages.items() if z.is_file() and v.is_file()]
    if checkpoint not in have:
        raise ConfigError(
            f"checkpoint = {checkpoint!r}: {run} has {', '.join(have) or 'no stage to export'}"
            + ("" if have else " (not a run folder?)")
        )
    return stages[checkpoint]


def export_checkpoint(run: str | Path, checkpoint: str, out: str | Path, command: str) -> dict:
    """Write one stage of a run folder (:func:`checkpoint_files`) as a policy file, as the run's own
    ``policy.safetensors`` is written, with its provenance (:func:`provenance`, with the stage, its
    PPO steps as the config's ``timesteps`` and the evaluations up to them) in ``<out>.json``.
    Returns the provenance record. So a run's warm start or a checkpoint can be evaluated and
    shipped without training it again."""
    import pickle

    from stable_baselines3 import PPO

    run, out = Path(run), Path(out)
    config_path = run / "config.json"
    if not config_path.is_file():
        raise ConfigError(f"run = {str(run)!r}: no config.json there (not a run folder written by ncl-nav train)")
    config = stored_train_config(config_path.read_text(), config_path)
    model_path, stats_path, steps = checkpoint_files(run, checkpoint)
    steps = config.timesteps if steps is None else steps
    config = dataclasses.replace(config, timesteps=steps)
    model = PPO.load(model_path, device="cpu")
    with open(stats_path, "rb") as f:  # VecNormalize pickles itself without its envs: the statistics
        stats = pickle.load(f)
    out.parent.mkdir(parents=True, exist_ok=True)
    export(model, stats, out, config, extra={"stage": checkpoint, "run": str(run)})
    record = provenance(run, command)
    record["config"] = dataclasses.asdict(config)
    record["stage"] = {"run": str(run), "checkpoint": checkpoint, "file": str(model_path), "ppo_timesteps": steps}
    if "eval_curve" in record:  # what the stage had seen, not the run's later evaluations
        record["eval_curve"] = [e for e in record["eval_curve"] if e["timesteps"] <= steps]
    finished = run / "provenance.json"
    if finished.is_file():  # the command is the export's; the run's own is the training command
        record["stage"]["run_command"] = json.loads(finished.read_text()).get("command")
    sessions = run / "sessions.json"
    if sessions.is_file():  # the stage's own training seconds are not recorded: the run's sessions are
        record["run_sessions"] = json.loads(sessions.read_text())
    out.with_suffix(".json").write_text(json.dumps(record, indent=2) + "\n")
    return record
