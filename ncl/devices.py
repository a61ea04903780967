"""Where the segmenters (and the navigation stack's PPO) run: ``cpu``, ``cuda`` or ``auto``.

``auto`` is CUDA when torch sees a CUDA device, else the CPU, so one command works on a laptop
and on a GPU node. Asking for ``cuda`` where there is none is a one-line error, not a silent
fall-back: a timing measured on the CPU must not be reported as a GPU figure.
"""

from __future__ import annotations

from envs.config import ConfigError

#: The accepted device names.
DEVICES = ("cpu", "cuda", "auto")


def resolve_device(name: str) -> str:
    """The torch device string ``name`` means here: ``cpu`` or ``cuda``."""
    import torch

    if name not in DEVICES:
        raise ConfigError(f"device = {name!r} is not one of: {', '.join(DEVICES)}")
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            f"device = 'cuda' but torch {torch.__version__} sees no CUDA device here; valid: cpu, auto (CUDA when "
            "available, else the CPU)"
        )
    return name
