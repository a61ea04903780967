"""The policy network, its pickle-free safetensors export and the loader for trained policies.

``MultiInputPolicy`` with :class:`NavExtractor`: one sub-extractor per observation key (a
small CNN for the mask, MLPs for the rest). :func:`export` writes ``policy.safetensors``
(policy weights + ``VecNormalize`` statistics + config in the metadata), which
:class:`Policy` loads for evaluation; the shipped policy is :data:`SHIPPED_POLICY`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from envs.config import ConfigError, from_dict
from ncl_nav.rl.config import LEGACY_SENSORS, TrainConfig

VECTOR_KEYS = ("scan", "goal", "waypoint", "velocity")
SHIPPED_POLICY = Path(__file__).resolve().parents[1] / "policies" / "oracle-mask.safetensors"


#: The policy spec of :class:`RandomPolicy` (``--policy random``).
RANDOM = "random"


def resolve_policy(path: str | Path | None) -> Path:
    """The policy file (default: the shipped one); a missing file is a clear error.
    ``random`` (:data:`RANDOM`) resolves to the shipped file, whose config it borrows."""
    p = Path(path) if path and str(path) != RANDOM else SHIPPED_POLICY
    if p.is_dir():
        p = p / "policy.safetensors"
    if not p.is_file():
        hint = "train one with `ncl-nav train`" if path else "the shipped policy is missing from this checkout"
        raise FileNotFoundError(f"policy file {p} does not exist ({hint})")
    return p


class NavExtractor(nn.Module):
    """One sub-extractor per observation key, concatenated (SB3 ``features_extractor_class``).

    ``freespace`` (1×h×w, scaled to [0, 1] by SB3) → 3 strided convs → 128; ``scan`` → 64;
    ``goal``, ``waypoint``, ``velocity`` → 16 each.
    """

    def __init__(self, observation_space: spaces.Dict):
        super().__init__()
        h, w = observation_space["freespace"].shape[1:]
        self.mask = nn.Sequential(
            nn.Conv2d(1, 16, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n = self.mask(torch.zeros(1, 1, h, w)).shape[1]
        self.mask.append(nn.Linear(n, 128))
        self.mask.append(nn.ReLU())
        self.vectors = nn.ModuleDict(
            {
                k: nn.Sequential(nn.Linear(observation_space[k].shape[0], 64 if k == "scan" else 16), nn.ReLU())
                for k in VECTOR_KEYS
                if k in observation_space.spaces
            }
        )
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

    return MultiInputActorCriticPolicy(
        observation_space, action_space, lambda _: 0.0, features_extractor_class=_sb3_extractor(), **POLICY_KWARGS
    )


def stored_train_config(text: str, source: str | Path) -> TrainConfig:
    """The :class:`TrainConfig` of a stored training config, JSON ``text`` (a policy file's
    metadata, a run folder's ``config.json``), validated; one that names no sensors was trained
    on the legacy ones (:data:`~ncl_nav.rl.config.LEGACY_SENSORS`). A bad one is a one-line
    :class:`ConfigError` naming ``source``."""
    try:
        stored = json.loads(text)
        if isinstance(stored, dict):
            stored = {"sensors": LEGACY_SENSORS, **stored}
        return from_dict(TrainConfig, stored, "config")
    except (ConfigError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{source} holds no valid ncl-nav training config: {exc}") from None


def export(model, venv, path: str | Path, config: TrainConfig, extra: dict | None = None) -> Path:
    """Write the policy weights and observation statistics as safetensors (no pickle)."""
    from safetensors.torch import save_file

    tensors = {f"policy.{k}": v.detach().cpu().contiguous().clone() for k, v in model.policy.state_dict().items()}
    for k, rms in venv.obs_rms.items():
        tensors[f"obs_rms.{k}.mean"] = torch.as_tensor(rms.mean, dtype=torch.float64)
        tensors[f"obs_rms.{k}.var"] = torch.as_tensor(rms.var, dtype=torch.float64)
    meta = {
        "config": json.dumps(dataclasses.asdict(config)),
        "clip_obs": str(venv.clip_obs),
        "epsilon": str(venv.epsilon),
        "format": "ncl-nav-policy/1",
        **(extra or {}),
    }
    save_file(tensors, str(path), metadata=meta)
    return Path(path)


def start_from(model, venv, path: str | Path) -> dict:
    """Load the trained policy at ``path`` into an SB3 PPO ``model`` and its ``VecNormalize``
    ``venv``: the weights (actor and critic) and the observation statistics, so a run fine-tunes it
    (e.g. a policy trained on oracle masks, fine-tuned on its own perception's). A policy of another
    architecture or observation shape is a one-line :class:`~envs.config.ConfigError`. The return
    statistics are not in a policy file: a warm start sets them, PPO alone starts them afresh.
    Returns the file's path, sha256 and how it was trained (the provenance of the start)."""
    import hashlib

    file = resolve_policy(path)
    start = Policy(file)
    start._build(venv.observation_space, venv.action_space)  # checks every tensor's shape against this env
    model.policy.load_state_dict(start._state)
    # The statistics weigh as the start's own training steps (the file keeps no count): VecNormalize
    # starts a count at 1e-4, and the first observation would replace them.
    count = float(max(1, start.config.timesteps))
    for k, (mean, var) in start.rms.items():
        if k in venv.obs_rms:
            rms = venv.obs_rms[k]
            rms.mean, rms.var, rms.count = mean.astype(np.float64), var.astype(np.float64), count
    trained = {k: getattr(start.config, k) for k in ("perception", "domains", "sensors", "env_config", "seed")}
    return {"path": str(file), "sha256": hashlib.sha256(file.read_bytes()).hexdigest(), "trained": trained}


class Policy:
    """A trained policy loaded from ``policy.safetensors``: ``act(obs)`` for raw env observations.

    What is wrong with a file — not a policy, a config with an unknown or bad field, missing
    metadata, NaN or infinite weights or statistics, a tensor missing or of the wrong shape for the
    env it is asked to drive — is a one-line :class:`~envs.config.ConfigError` naming the file."""

    def __init__(self, path: str | Path):
        from safetensors import SafetensorError, safe_open

        from ncl.weights import check_finite

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"policy file {path} does not exist")
        try:
            with safe_open(str(path), framework="pt") as f:
                meta = f.metadata() or {}
                tensors = {k: f.get_tensor(k) for k in f.keys()}
        except (SafetensorError, OSError, ValueError) as exc:
            raise ConfigError(f"{path} is not a valid policy file ({exc})") from None
        if meta.get("format") != "ncl-nav-policy/1":
            raise ConfigError(f"{path} is not an ncl-nav policy (format {meta.get('format')!r})")
        self.path, self.meta = path, meta
        if "config" not in meta:
            raise ConfigError(f"{path} holds no training config (metadata key 'config'); export it with ncl-nav train")
        self.config = stored_train_config(meta["config"], path)
        self.clip, self.eps = (_number(meta, k, path) for k in ("clip_obs", "epsilon"))
        check_finite(tensors, path)
        keys = sorted({k.split(".")[1] for k in tensors if k.startswith("obs_rms.")})
        for k in keys:
            for part in ("mean", "var"):
                if f"obs_rms.{k}.{part}" not in tensors:
                    raise ConfigError(f"{path} lacks the tensor obs_rms.{k}.{part} (the {k} statistics)")
            if tensors[f"obs_rms.{k}.mean"].shape != tensors[f"obs_rms.{k}.var"].shape:
                raise ConfigError(f"{path}: obs_rms.{k}.mean and obs_rms.{k}.var differ in shape")
            if bool((tensors[f"obs_rms.{k}.var"] < 0).any()):
                raise ConfigError(f"{path}: obs_rms.{k}.var has negative variances")
        self.rms = {k: (tensors[f"obs_rms.{k}.mean"].numpy(), tensors[f"obs_rms.{k}.var"].numpy()) for k in keys}
        self._state = {k[len("policy.") :]: v for k, v in tensors.items() if k.startswith("policy.")}
        if not self._state:
            raise ConfigError(f"{path} holds no policy weights (no policy.* tensors)")
        self.policy = None

    def _build(self, observation_space: spaces.Dict, action_space: spaces.Box) -> None:
        policy = make_policy(observation_space, action_space)
        want = policy.state_dict()
        missing = sorted(set(want) - set(self._state))
        unexpected = sorted(set(self._state) - set(want))
        if missing or unexpected:
            what = (
                f"lacks the tensor policy.{missing[0]}" if missing else f"has an unknown tensor policy.{unexpected[0]}"
            )
            more = len(missing) + len(unexpected) - 1
            raise ConfigError(
                f"{self.path} {what}{f' (and {more} more differences)' if more else ''}; "
                "it is not a policy of this architecture"
            )
        for k, v in want.items():
            if tuple(self._state[k].shape) != tuple(v.shape):
                raise ConfigError(
                    f"{self.path}: tensor policy.{k} has shape {tuple(self._state[k].shape)}, this env needs "
                    f"{tuple(v.shape)} (the policy was trained with env preset {self.config.env_config!r}: "
                    "its mask_size and scan_bins)"
                )
        for k, (mean, _) in self.rms.items():
            space = observation_space.spaces.get(k)
            if space is None or tuple(mean.shape) != space.shape:
                shape = "is not observed" if space is None else f"has shape {space.shape}"
                raise ConfigError(
                    f"{self.path}: its {k} statistics have shape {tuple(mean.shape)}, but this env's {k} {shape}"
                )
        policy.load_state_dict(self._state)
        self.policy = policy.eval()

    def normalise(self, obs: dict) -> dict:
        """The observation as the policy saw it in training (VecNormalize's statistics)."""
        return normalise(obs, self.rms, self.clip, self.eps)

    def reset(self, seed: int) -> None:
        """A new episode (``seed``: its reset seed). Nothing to forget: the policy acts on the
        observation alone."""

    def act(
        self, obs: dict, observation_space: spaces.Dict, action_space: spaces.Box, deterministic: bool = True
    ) -> np.ndarray:
        """The action for one raw observation (or a batch, leading axis)."""
        if self.policy is None:
            self._build(observation_space, action_space)
        action, _ = self.policy.predict(self.normalise(obs), deterministic=deterministic)
        return action


def _number(meta: dict, key: str, path: Path) -> float:
    """A finite number stored under ``key`` in a policy file's metadata."""
    try:
        value = float(meta[key])
    except KeyError:
        raise ConfigError(f"{path} lacks the metadata key {key!r}; export it with ncl-nav train") from None
    except ValueError:
        raise ConfigError(f"{path}: metadata {key} = {meta[key]!r} must be a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"{path}: metadata {key} = {meta[key]!r} must be a finite number")
    return value


#: Mixed into the random policy's per-episode seed (``RandomPolicy.reset``): "RAND".
_RANDOM_STREAM = 0x52414E44


class RandomPolicy:
    """Random actions held for ``hold`` steps each: the shield-soundness adversary.

    A uniform draw every step jitters in place and meets nothing; held actions drive arcs and
    straight runs at full speed into whatever is there, as a bad policy would. ``config`` is the
    shipped policy's (env preset, sensors), so it runs in the same env as the trained policies.
    ``seed`` seeds the draws until the first :meth:`reset`; the benchmark resets it before every
    episode, so there each episode's draws come from that episode's seed alone.
    """

    def __init__(self, seed: int = 0, hold: int = 10):
        if hold < 1:
            raise ConfigError(f"hold = {hold} must be at least 1 step")
        self.path, self.hold = Path(RANDOM), hold
        self.config = Policy(SHIPPED_POLICY).config
        self.rng = np.random.default_rng(seed)
        self._action, self._left = None, 0

    def reset(self, seed: int) -> None:
        """A new episode: its draws come from its reset ``seed`` alone, so an episode is the same
        wherever it falls in a benchmark's plan (and a replay of it is the same episode). The
        constant keeps the draws apart from the env's own generator, which the same seed seeds."""
        self.rng = np.random.default_rng([seed, _RANDOM_STREAM])
        self._action, self._left = None, 0

    def act(self, obs: dict, observation_space: spaces.Dict, action_space: spaces.Box, **_) -> np.ndarray:
        """A uniform action in ``action_space``, redrawn every ``hold`` calls."""
        if self._left == 0:
            self._action = self.rng.uniform(action_space.low, action_space.high).astype(action_space.dtype)
            self._left = self.hold
        self._left -= 1
        return self._action.copy()


def load_policy(spec: str | Path | None, seed: int = 0) -> Policy | RandomPolicy:
    """A :class:`Policy` from a file or run folder (default: shipped), or ``random``."""
    return RandomPolicy(seed) if spec is not None and str(spec) == RANDOM else Policy(resolve_policy(spec))
