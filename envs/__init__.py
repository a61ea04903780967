"""The simulated indoor world: buildings, robot, sensors and exact labels.

Data flows one way through the project: ``envs`` (world → sensors) → ``ncl`` (segmenter)
→ ``ncl_nav`` (observation, shield, policy). Nothing here imports the other two packages.
"""

__version__ = "0.1.0"
