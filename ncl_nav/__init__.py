"""ncl-nav: NCL perception inside an indoor navigation benchmark (env, shield, PPO, CLI)."""

__version__ = "0.1.0"
