"""The navigation world an agent sees: the ``NCLIndoorNav-v0`` env and its components (config,
task, observation, support collection, shield, render), the scripted agent, and the perception
plug-ins (:mod:`ncl_nav.nav.perception`)."""
