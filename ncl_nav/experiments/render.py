"""``ncl-nav env render``: the scripted agent drives a few steps, then one composite frame."""

from __future__ import annotations

from dataclasses import dataclass, field

from envs.config import ConfigError, check_bounds
from ncl_nav.nav.config import PRESETS
from ncl_nav.nav.perception import perception_help, resolve_perception
from ncl_nav.nav.shield import SHIELD_MODES


@dataclass(frozen=True, kw_only=True)
class RenderConfig:
    """``ncl-nav env render``: drive the scripted agent and write one composite frame (PNG)."""

    config: str = field(default="default", metadata={"choices": lambda: tuple(PRESETS), "help": "env preset"})
    domains: str = field(default="all", metadata={"help": "domain spec (names, groups, files)"})
    perception: str = field(default="oracle", metadata={"help": perception_help})
    shield: str = field(default="mask", metadata={"choices": SHIELD_MODES, "help": "safety shield"})
    seed: int = field(default=0, metadata={"min": 0, "help": "episode seed"})
    steps: int = field(default=40, metadata={"min": 0, "help": "agent steps before the frame"})
    out: str = field(default="render.png", metadata={"help": "output PNG"})

    def __post_init__(self):
        check_bounds(self)
        if not self.out.lower().endswith(".png"):
            raise ConfigError(f"--out {self.out} must be a .png file")
        resolve_perception(self.perception)


def render_frame(config: RenderConfig) -> dict:
    """Write the frame; returns its summary (out, domain, size)."""
    import cv2
    import gymnasium as gym

    import ncl_nav  # noqa: F401
    from ncl_nav.nav.agents import ScriptedAgent

    env = gym.make(
        "NCLIndoorNav-v0",
        config=config.config,
        domains=config.domains,
        perception=resolve_perception(config.perception),
        shield=config.shield,
        render_mode="rgb_array",
    )
    try:
        obs, info = env.reset(seed=config.seed)
        agent = ScriptedAgent(env)
        agent.reset()
        for _ in range(config.steps):
            obs, _, terminated, truncated, info = env.step(agent.act(obs))
            if terminated or truncated:
                break
        frame = env.render()
    finally:
        env.close()
    if not cv2.imwrite(config.out, cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)):
        raise ConfigError(f"could not write {config.out}")
    return {"command": "env render", "out": config.out, "domain": info["domain"], "size": list(frame.shape)}
