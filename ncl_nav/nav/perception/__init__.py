"""Perception plug-ins and their one registry.

A perception spec is resolved once, by :func:`resolve_perception`, into a
:class:`PerceptionSpec` (frozen and picklable, so it travels to vector-env workers as it
is); :func:`make_perception` builds the plug-in from it. A spec is one of:

* a built-in name of :data:`PERCEPTIONS`: ``oracle`` (ground truth, an upper bound),
  ``none`` (all free), and the few-shot methods with shipped weights (``ncl``, ``vision``,
  ``panet``, ``cwt``, ``bam``);
* ``<method>[@<fusion>]`` of :data:`ncl.models.METHODS` whose weights are shipped;
* a path to a ``.safetensors`` weights file written by ``ncl-nav fss pretrain`` (the method
  is read from the file);
* an import path ``package.module:Name`` of a :class:`Perception` subclass (or a
  zero-argument factory returning one): a researcher's own segmenter, scored by the
  benchmark without editing this project.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from envs.config import ConfigError
from ncl_nav.nav.perception.base import (
    MASK_CONVENTION,
    CheckedPerception,
    Perception,
    PerceptionError,
    SupportFrame,
    check_mask,
    plugin_name,
)
from ncl_nav.nav.perception.builtin import NoPerception, OraclePerception

#: Methods with shipped weights, each also a built-in perception name.
LEARNED = ("ncl", "vision", "panet", "cwt", "bam")


def _learned(method: str | None = None, weights: str | None = None, device: str = "cpu") -> Perception:
    from ncl_nav.nav.perception.learned import LearnedPerception  # torch is imported only when used

    return LearnedPerception(method, weights=weights, device=device)


#: Built-in perceptions: name → zero-argument factory.
PERCEPTIONS: dict[str, Callable[[], Perception]] = {
    "oracle": OraclePerception,
    "none": NoPerception,
    **{m: (lambda m=m: _learned(m)) for m in LEARNED},
}


def perception_help() -> str:
    """One line naming every kind of perception spec (for CLI help)."""
    return (
        f"perception: {', '.join(PERCEPTIONS)}, <method>[@fusion] with shipped weights, "
        "a .safetensors weights file, or package.module:Class"
    )


@dataclass(frozen=True)
class PerceptionSpec:
    """A resolved perception: ``kind`` is ``builtin``, ``weights`` or ``import``; ``target`` the
    registry name, the weights file or the import path."""

    kind: str
    target: str

    @property
    def learned(self) -> bool:
        """A few-shot segmenter (a shipped method or a weights file), which adapts and runs on a device."""
        return self.kind == "weights" or (self.kind == "builtin" and self.target in LEARNED)

    @property
    def name(self) -> str:
        """How reports name it: the registry name, the weights file's stem or the import path."""
        return Path(self.target).stem if self.kind == "weights" else self.target


def _import(path: str):
    module, _, attr = path.partition(":")
    try:
        obj = importlib.import_module(module)
    except ImportError as exc:
        raise ConfigError(f"perception {path!r}: cannot import module {module!r} ({exc})") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"perception {path!r}: module {module!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ConfigError(f"perception {path!r} is not a class or factory")
    return obj


def resolve_perception(spec: str | PerceptionSpec) -> PerceptionSpec:
    """Resolve a perception spec (module docstring); a bad one is a one-line
    :class:`~envs.config.ConfigError` naming the valid choices."""
    if isinstance(spec, PerceptionSpec):
        return spec
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"perception {spec!r} must be a non-empty string; {perception_help()}")
    spec = spec.strip()
    if spec in PERCEPTIONS:
        return PerceptionSpec("builtin", spec)
    if ":" in spec:
        _import(spec)
        return PerceptionSpec("import", spec)
    if spec.endswith(".safetensors"):
        if not Path(spec).is_file():
            raise ConfigError(f"perception weights file {spec} does not exist")
        return PerceptionSpec("weights", spec)
    from ncl.models import METHODS, canonical_name
    from ncl.weights import shipped_path

    if spec.partition("@")[0] in METHODS:
        name = canonical_name(spec)
        if name in PERCEPTIONS:  # ncl@cmx is ncl
            return PerceptionSpec("builtin", name)
        if not shipped_path(name).is_file():
            raise ConfigError(
                f"perception {spec!r}: no shipped weights for {name!r} (shipped: {', '.join(LEARNED)}); "
                f"pretrain them with `ncl-nav fss pretrain --method {name}` and pass the .safetensors file"
            )
        return PerceptionSpec("weights", str(shipped_path(name)))
    raise ConfigError(f"unknown perception {spec!r}; valid: {perception_help()}")


def make_perception(spec: str | PerceptionSpec | Perception, device: str = "cpu") -> Perception:
    """A fresh perception plug-in from a spec (an instance passes through; a
    :class:`~ncl_nav.nav.perception.served.ServedPerception` client is copied, one per env). ``device`` is where a
    learned segmenter runs (``cpu``, ``cuda``, ``auto``: :mod:`ncl.devices`); the rule-based ones
    and import-path plug-ins ignore it."""
    if isinstance(spec, Perception):
        from ncl_nav.nav.perception.served import ServedPerception

        # A served client's state (the adaptation selected) is per env: each env its own copy.
        return spec.detached() if isinstance(spec, ServedPerception) else spec
    spec = resolve_perception(spec)
    if spec.kind == "builtin":
        if spec.learned:
            return _learned(spec.target, device=device)
        return PERCEPTIONS[spec.target]()  # constructed outside the lookup: its own errors stay its own
    if spec.kind == "weights":
        return _learned(weights=spec.target, device=device)
    made = _import(spec.target)()
    if not isinstance(made, Perception):
        raise ConfigError(
            f"perception {spec.target!r} made a {type(made).__name__}, not a ncl_nav.nav.perception.Perception"
        )
    return made


__all__ = [
    "LEARNED",
    "MASK_CONVENTION",
    "CheckedPerception",
    "PERCEPTIONS",
    "NoPerception",
    "OraclePerception",
    "Perception",
    "PerceptionError",
    "PerceptionSpec",
    "SupportFrame",
    "check_mask",
    "make_perception",
    "perception_help",
    "plugin_name",
    "resolve_perception",
]
