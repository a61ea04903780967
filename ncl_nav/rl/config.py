"""The configuration of a PPO run and of its DAgger warm start (the ``ncl-nav train`` flags are generated from it)."""

from __future__ import annotations

from dataclasses import dataclass, field

from envs.sensor_presets import DEFAULT_SENSORS, SENSOR_PRESETS
from ncl_nav import MAX_EPISODE_STEPS
from ncl_nav.nav.config import PRESETS
from ncl_nav.nav.perception import perception_help
from ncl_nav.nav.shield import SHIELD_MODES


@dataclass(frozen=True)
class ImitationConfig:
    """DAgger warm start: expert episodes, rounds, the supervised fit."""

    episodes: int = field(default=120, metadata={"min": 0})  # round 0, the expert drives
    rounds: int = field(default=2, metadata={"min": 0})  # DAgger rounds after round 0
    round_episodes: int = field(default=60, metadata={"min": 1})
    # probability that the expert drives a step in a DAgger round
    beta: float = field(default=0.3, metadata={"min": 0.0, "max": 1.0})
    epochs: int = field(default=6, metadata={"min": 1})
    batch_size: int = field(default=256, metadata={"min": 1})
    learning_rate: float = field(default=1e-3, metadata={"min": 0.0})
    log_std: float = -1.0  # the Gaussian's log std handed to PPO (std 0.37 in [-1, 1] units)
    max_steps: int = field(default=MAX_EPISODE_STEPS, metadata={"min": 1})

    def __post_init__(self):
        from envs.config import check_bounds

        check_bounds(self)


_IMITATION = ImitationConfig()

#: The sensors of a policy whose config names none: policies trained before the realistic sensor
#: models existed drove on the first (now ``ideal``) ones.
LEGACY_SENSORS = "ideal"


@dataclass(frozen=True)
class TrainConfig:
    """A PPO run: env settings, perception, PPO hyper-parameters."""

    perception: str = field(default="oracle", metadata={"help": perception_help})
    shield: str = field(default="mask", metadata={"choices": SHIELD_MODES, "help": "safety shield"})
    env_config: str = field(
        default="fast", metadata={"flag": "--config", "choices": lambda: tuple(PRESETS), "help": "env preset"}
    )
    domains: str = field(
        default="base",
        metadata={"help": "training domains (names, groups, domain files, or randomized[:N[:SEED]]: N drawn domains)"},
    )
    sensors: str = field(
        default=DEFAULT_SENSORS, metadata={"choices": tuple(SENSOR_PRESETS), "help": "sensor preset of the env"}
    )
    timesteps: int = field(
        default=300_000,
        metadata={
            "min": 0,
            "help": "PPO environment steps (0: the warm start alone, no PPO: needs --bc-episodes or --init-policy)",
        },
    )
    n_envs: int = field(default=2, metadata={"min": 1, "help": "SubprocVecEnv workers"})
    seed: int = field(default=0, metadata={"min": 0})
    n_steps: int = field(default=512, metadata={"min": 1, "help": "rollout steps per env and update"})
    batch_size: int = field(default=256, metadata={"min": 1, "help": "PPO minibatch size"})
    n_epochs: int = field(default=10, metadata={"min": 1, "help": "PPO epochs per update"})
    learning_rate: float = field(default=3e-4, metadata={"min": 0.0, "help": "PPO's Adam learning rate"})
    gamma: float = field(default=0.99, metadata={"min": 0.0, "max": 1.0, "help": "discount"})
    gae_lambda: float = field(default=0.95, metadata={"min": 0.0, "max": 1.0, "help": "GAE lambda"})
    clip_range: float = field(default=0.2, metadata={"min": 0.0, "help": "PPO clip range"})
    ent_coef: float = field(default=0.0, metadata={"min": 0.0, "help": "entropy bonus"})
    eval_every: int = field(default=50_000, metadata={"min": 1, "help": "timesteps between evaluations"})
    eval_episodes: int = field(default=10, metadata={"min": 1, "help": "episodes per evaluation"})
    checkpoint_every: int = field(
        default=25_000, metadata={"min": 1, "help": "timesteps between checkpoints (a rerun resumes from the latest)"}
    )
    torch_threads: int = field(default=1, metadata={"min": 1, "help": "torch CPU threads of the learner"})
    device: str = field(
        default="cpu",
        metadata={
            "choices": ("cpu", "cuda", "auto"),
            "help": "where PPO's networks and a learned perception run: cpu, cuda, auto (CUDA when available)",
        },
    )
    serve_perception: str = field(
        default="auto",
        metadata={
            "choices": ("auto", "on", "off"),
            "help": "one segmenter in the learner process predicts every worker's frames in batches "
            "(ncl_nav.nav.perception.served): on, off, auto (on for a learned perception on CUDA with n_envs > 1)",
        },
    )
    target_kl: float | None = field(default=None, metadata={"help": "stop an update's epochs early past this KL"})
    init_policy: str = field(
        default="",
        metadata={
            "help": "start from this trained policy (a .safetensors file or run folder): its weights and "
            "observation statistics, which the warm start (if any) keeps while it and PPO fine-tune the "
            "weights; empty: a fresh network",
        },
    )
    bc_episodes: int = field(
        default=0,
        metadata={
            "min": 0,
            "help": "DAgger warm start from the scripted expert: expert episodes (0: PPO from scratch)",
        },
    )
    dagger_rounds: int = field(
        default=_IMITATION.rounds, metadata={"min": 0, "help": "DAgger rounds after the expert's"}
    )
    dagger_episodes: int = field(
        default=_IMITATION.round_episodes, metadata={"min": 1, "help": "episodes per DAgger round"}
    )

    def __post_init__(self):
        from envs.config import ConfigError, check_bounds

        check_bounds(self)
        if self.timesteps == 0 and not (self.bc_episodes or self.init_policy):
            # Nothing would train: the export would be a fresh, random network.
            raise ConfigError(
                "timesteps = 0 keeps the warm start alone, and this run has none: give --bc-episodes or --init-policy"
            )
