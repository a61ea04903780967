"""PPO agents for ``NCLIndoorNav-v0`` (Stable-Baselines3), and their safetensors export.

:func:`train` builds ``n_envs`` envs in a ``SubprocVecEnv`` (each with its own perception
plug-in), wraps them in ``VecNormalize`` on the vector keys only (the freespace mask is an
image and is scaled by SB3), and trains ``MultiInputPolicy`` with :class:`NavExtractor`: one
sub-extractor per observation key (a small CNN for the mask, MLPs for the rest). Evaluation
and checkpoint callbacks, TensorBoard logs and SB3's progress bar come with it. A run folder
holds ``config.json``, SB3's ``model.zip`` + ``vecnormalize.pkl`` (to resume training), and
``policy.safetensors`` — the pickle-free export that ``ncl-nav evaluate`` and the shipped
policy use (policy weights + observation normalisation + config in the metadata).
With ``bc_episodes > 0`` the policy starts from a DAgger warm start (``ncl_nav.imitation``).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from torch import nn

VECTOR_KEYS = ("scan", "goal", "waypoint", "velocity")


@dataclass(frozen=True)
class TrainConfig:
    """A PPO run: env settings, perception, PPO hyper-parameters."""

    perception: str = "oracle"
    shield: str = "mask"
    env_config: str = "fast"
    domains: str = "base"
    timesteps: int = field(default=300_000, metadata={"min": 1})
    n_envs: int = field(default=2, metadata={"min": 1})
    seed: int = 0
    n_steps: int = field(default=512, metadata={"min": 1})
    batch_size: int = field(default=256, metadata={"min": 1})
    n_epochs: int = field(default=10, metadata={"min": 1})
    learning_rate: float = field(default=3e-4, metadata={"min": 0.0})
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    eval_every: int = field(default=50_000, metadata={"min": 1})
    eval_episodes: int = field(default=10, metadata={"min": 1})
    checkpoint_every: int = field(default=100_000, metadata={"min": 1})
    torch_threads: int = field(default=1, metadata={"min": 1})
    target_kl: float | None = None  # stop an update's epochs early past this KL (SB3)
    bc_episodes: int = field(default=0, metadata={"min": 0})  # DAgger warm start (ncl_nav.imitation); 0: none
    dagger_rounds: int = field(default=2, metadata={"min": 0})
    dagger_episodes: int = field(default=60, metadata={"min": 1})

    def __post_init__(self):
        from envs.config import check_bounds

        check_bounds(self)


class NavExtractor(nn.Module):
    """One sub-extractor per observation key, concatenated (SB3 ``features_extractor_class``).

    ``freespace`` (1×h×w, scaled to [0, 1] by SB3) → 3 strided convs → 128; ``scan`` → 64;
    ``goal``, ``waypoint``, ``velocity`` → 16 each.
    """

    def __init__(self, observation_space: spaces.Dict):
        super().__init__()
        h, w = observation_space["freespace"].shape[1:]
        self.mask = nn.Sequential(
            nn.Conv2d(1, 16, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU(), nn.Flatten())
        with torch.no_grad():
            n = self.mask(torch.zeros(1, 1, h, w)).shape[1]
        self.mask.append(nn.Linear(n, 128))
        self.mask.append(nn.ReLU())
        self.vectors = nn.ModuleDict({
            k: nn.Sequential(nn.Linear(observation_space[k].shape[0], 64 if k == "scan" else 16), nn.ReLU())
            for k in VECTOR_KEYS if k in observation_space.spaces})
        self.features_dim = 128 + sum(m[0].out_features for m in self.vectors.values())

    def forward(self, obs: dict) -> torch.Tensor:
        return torch.cat([self.mask(obs["freespace"])] + [m(obs[k]) for k, m in self.vectors.items()], dim=1)


def _sb3_extractor():
    """NavExtractor as a BaseFeaturesExtractor subclass (SB3 imported lazily)."""
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class SB3NavExtractor(BaseFeaturesExtractor):
        def __init__(self, observation_space: spaces.Dict):
            inner = NavExtractor(observation_space)
            super().__init__(observation_space, inner.features_dim)
            self.inner = inner

        def forward(self, obs):
            return self.inner(obs)

    return SB3NavExtractor


POLICY_KWARGS = {"net_arch": [128, 128]}


def normalise(obs: dict, rms: dict | None, clip: float = 10.0, eps: float = 1e-8) -> dict:
    """``VecNormalize``'s transform of the keys in ``rms`` (name → (mean, var)); the other
    keys (the mask image) pass through. Identity without statistics."""
    if not rms:
        return obs
    out = dict(obs)
    for k, (mean, var) in rms.items():
        out[k] = np.clip((np.asarray(obs[k]) - mean) / np.sqrt(var + eps), -clip, clip).astype(np.float32)
    return out


def make_policy(observation_space: spaces.Dict, action_space: spaces.Box):
    """An untrained ``MultiInputActorCriticPolicy`` with :class:`NavExtractor` — the
    architecture PPO trains and :class:`Policy` loads."""
    from stable_baselines3.common.policies import MultiInputActorCriticPolicy

    return MultiInputActorCriticPolicy(observation_space, action_space, lambda _: 0.0,
                                       features_extractor_class=_sb3_extractor(), **POLICY_KWARGS)


def make_env_fn(config: TrainConfig, rank: int, domains: str | None = None, seed_offset: int = 0):
    """A picklable env factory for (Subproc|Dummy)VecEnv, with SB3's Monitor recording success."""
    def make():
        import ncl_nav  # noqa: F401  (registers the env in the worker)
        from stable_baselines3.common.monitor import Monitor

        torch.set_num_threads(1)
        env = gym.make("NCLIndoorNav-v0", config=config.env_config, perception=config.perception,
                       shield=config.shield, domains=domains or config.domains)
        env = Monitor(env, info_keywords=("is_success",))
        env.reset(seed=config.seed * 1000 + rank + seed_offset)
        return env
    return make


def train(config: TrainConfig, out: str | Path, progress_bar: bool = True, verbose: int = 1,
          callbacks: list | None = None):
    """Train a PPO agent; writes the run folder ``out``. Returns the SB3 model. ``callbacks``
    (SB3 callbacks) run beside the evaluation and checkpoint ones."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(dataclasses.asdict(config), indent=2) + "\n")
    torch.set_num_threads(config.torch_threads)
    fns = [make_env_fn(config, i) for i in range(config.n_envs)]
    venv = SubprocVecEnv(fns) if config.n_envs > 1 else DummyVecEnv(fns)
    keys = [k for k in VECTOR_KEYS if k in venv.observation_space.spaces]
    venv = VecNormalize(venv, norm_obs_keys=keys, norm_reward=True, clip_obs=10.0)
    eval_env = VecNormalize(DummyVecEnv([make_env_fn(config, 0, seed_offset=10_000)]), norm_obs_keys=keys,
                            training=False, norm_reward=False)
    model = PPO("MultiInputPolicy", venv, n_steps=config.n_steps, batch_size=config.batch_size,
                n_epochs=config.n_epochs, learning_rate=config.learning_rate, gamma=config.gamma,
                gae_lambda=config.gae_lambda, clip_range=config.clip_range, ent_coef=config.ent_coef,
                target_kl=config.target_kl, policy_kwargs=POLICY_KWARGS | {"features_extractor_class": _sb3_extractor()},
                tensorboard_log=str(out / "tb"), seed=config.seed, verbose=verbose)
    if config.bc_episodes:
        from ncl_nav.imitation import ImitationConfig, warm_start

        imitation = ImitationConfig(episodes=config.bc_episodes, rounds=config.dagger_rounds,
                                    round_episodes=config.dagger_episodes)
        history = warm_start(model, venv, {"config": config.env_config, "perception": config.perception,
                                           "shield": config.shield, "domains": config.domains},
                             imitation, config.seed, workers=config.n_envs, log=print if verbose else lambda *_: None)
        (out / "imitation.json").write_text(json.dumps(history, indent=2) + "\n")
    per_env = max(1, config.n_envs)
    callbacks = list(callbacks or []) + [
        EvalCallback(eval_env, n_eval_episodes=config.eval_episodes, eval_freq=max(1, config.eval_every // per_env),
                     best_model_save_path=None, log_path=str(out / "eval"), deterministic=True, verbose=verbose),
        CheckpointCallback(max(1, config.checkpoint_every // per_env), str(out / "checkpoints"),
                           save_vecnormalize=True),
    ]
    model.learn(config.timesteps, callback=callbacks, progress_bar=progress_bar)
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    export(model, venv, out / "policy.safetensors", config)
    venv.close()
    eval_env.close()
    return model


def provenance(run: str | Path, command: str, seconds: float | None = None) -> dict:
    """The provenance record of a run folder: config, command, date, machine, training seconds
    and the evaluation callback's curve (``eval/evaluations.npz``)."""
    import datetime
    import platform

    run = Path(run)
    record = {"command": command, "config": json.loads((run / "config.json").read_text()),
              "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
              "machine": f"{platform.machine()}, torch {torch.__version__}", "seconds": seconds}
    imitation = run / "imitation.json"
    if imitation.is_file():  # the DAgger warm start's rounds (expert: ncl_nav.agents.ScriptedAgent)
        record["imitation"] = json.loads(imitation.read_text())
    ev = run / "eval" / "evaluations.npz"
    if ev.is_file():
        d = np.load(ev)
        curve = [{"timesteps": int(t), "mean_reward": float(np.mean(r)),
                  "success_rate": float(np.mean(s)) if "successes" in d else None}
                 for t, r, s in zip(d["timesteps"], d["results"], d["successes"] if "successes" in d else d["results"])]
        record["eval_curve"] = curve
        record["eval_curve_note"] = (f"EvalCallback: {record['config']['eval_episodes']} deterministic episodes on "
                                     f"{record['config']['domains']}-domain buildings (env seeds offset 10000)")
    return record


def export(model, venv, path: str | Path, config: TrainConfig, extra: dict | None = None) -> Path:
    """Write the policy weights and observation statistics as safetensors (no pickle)."""
    from safetensors.torch import save_file

    tensors = {f"policy.{k}": v.detach().cpu().contiguous().clone() for k, v in model.policy.state_dict().items()}
    for k, rms in venv.obs_rms.items():
        tensors[f"obs_rms.{k}.mean"] = torch.as_tensor(rms.mean, dtype=torch.float64)
        tensors[f"obs_rms.{k}.var"] = torch.as_tensor(rms.var, dtype=torch.float64)
    meta = {"config": json.dumps(dataclasses.asdict(config)), "clip_obs": str(venv.clip_obs),
            "epsilon": str(venv.epsilon), "format": "ncl-nav-policy/1", **(extra or {})}
    save_file(tensors, str(path), metadata=meta)
    return Path(path)


class Policy:
    """A trained policy loaded from ``policy.safetensors``: ``act(obs)`` for raw env observations."""

    def __init__(self, path: str | Path):
        from safetensors import SafetensorError, safe_open

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"policy file {path} does not exist")
        try:
            with safe_open(str(path), framework="pt") as f:
                meta = f.metadata() or {}
                tensors = {k: f.get_tensor(k) for k in f.keys()}
        except (SafetensorError, OSError, ValueError) as exc:
            raise ValueError(f"{path} is not a valid policy file ({exc})") from None
        if meta.get("format") != "ncl-nav-policy/1":
            raise ValueError(f"{path} is not an ncl-nav policy (format {meta.get('format')!r})")
        self.path, self.meta = path, meta
        self.config = TrainConfig(**json.loads(meta["config"]))
        self.clip, self.eps = float(meta["clip_obs"]), float(meta["epsilon"])
        self.rms = {k.split(".")[1]: (tensors[f"obs_rms.{k.split('.')[1]}.mean"].numpy(),
                                      tensors[f"obs_rms.{k.split('.')[1]}.var"].numpy())
                    for k in tensors if k.startswith("obs_rms.")}
        self._state = {k[len("policy."):]: v for k, v in tensors.items() if k.startswith("policy.")}
        self.policy = None

    def _build(self, observation_space: spaces.Dict, action_space: spaces.Box) -> None:
        self.policy = make_policy(observation_space, action_space)
        try:
            self.policy.load_state_dict(self._state)
        except RuntimeError as exc:
            raise ValueError(f"{self.path} does not fit this env's observation space: "
                             f"{str(exc).splitlines()[-1].strip()}") from None
        self.policy.eval()

    def normalise(self, obs: dict) -> dict:
        """The observation as the policy saw it in training (VecNormalize's statistics)."""
        return normalise(obs, self.rms, self.clip, self.eps)

    def act(self, obs: dict, observation_space: spaces.Dict, action_space: spaces.Box,
            deterministic: bool = True) -> np.ndarray:
        """The action for one raw observation (or a batch, leading axis)."""
        if self.policy is None:
            self._build(observation_space, action_space)
        action, _ = self.policy.predict(self.normalise(obs), deterministic=deterministic)
        return action
