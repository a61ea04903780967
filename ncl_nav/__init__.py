"""ncl-nav: NCL perception inside an indoor navigation benchmark (env, shield, PPO, CLI).

Importing the package registers ``NCLIndoorNav-v0`` with Gymnasium (Gymnasium 1.x has no
plug-in entry points); ``gym.make("ncl_nav:NCLIndoorNav-v0")`` imports it on demand.
"""

import gymnasium as gym

__version__ = "0.1.0"

#: The registered env's ``TimeLimit``, and the default episode limit of every experiment.
MAX_EPISODE_STEPS = 500

if "NCLIndoorNav-v0" not in gym.registry:
    gym.register(
        id="NCLIndoorNav-v0", entry_point="ncl_nav.nav.env:NCLIndoorNavEnv", max_episode_steps=MAX_EPISODE_STEPS
    )
