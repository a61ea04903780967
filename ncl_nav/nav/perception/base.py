"""The perception interface: what turns the robot's RGB + scan into a freespace mask.

:meth:`Perception.adapt` runs once per domain with K labelled support frames, then
:meth:`Perception.predict` on each observation. A researcher's own segmenter subclasses
:class:`Perception` and plugs in by import path (``perception="my_pkg.seg:MySegmenter"``).

The env checks every mask a plug-in returns (:func:`check_mask`) and names the plug-in in a
:class:`PerceptionError` when the mask breaks the convention or the plug-in raises.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from envs.config import ConfigError


@dataclass(frozen=True)
class SupportFrame:
    """One labelled frame an operator would provide in a new building."""

    rgb: np.ndarray
    scan: np.ndarray
    mask: np.ndarray  # uint8 0/1 freespace


#: The mask :meth:`Perception.predict` returns, as error messages state it.
MASK_CONVENTION = "uint8 (or bool), 0 = obstacle, 1 = free"


class PerceptionError(ValueError):
    """A perception plug-in broke its contract: its mask is not in the convention
    (:data:`MASK_CONVENTION`, :func:`check_mask`), or its ``adapt``, ``select`` or ``predict``
    raised — that exception is the ``__cause__``, with its traceback. The one-line message names
    the plug-in (:func:`plugin_name`)."""


def plugin_name(perception: Perception) -> str:
    """A plug-in instance's import path, ``module:Class``, as errors name it."""
    cls = type(perception)
    return f"{cls.__module__}:{cls.__qualname__}"


def check_mask(mask, shape: tuple[int, int], name: str) -> np.ndarray:
    """``mask`` if it is a freespace mask of ``shape`` (H, W) in the convention, else a one-line
    :class:`PerceptionError` naming the plug-in ``name`` and what is wrong.

    Any integer dtype holding only 0 and 1 passes, as does bool: the observation and the shield
    read those alike. Floats do not (probabilities or NaN would be cut to 0, an obstacle), nor
    values above 1 (the observation's 255 for free would read as an obstacle there and as free in
    the shield). Cheap enough for every step: a dtype, a shape and a max (and a min for signed
    integers) over one frame.
    """
    where = f"perception {name!r}: predict returned"
    expected = f"expected a {shape[0]}x{shape[1]} (the camera's HxW) numpy array, {MASK_CONVENTION}"
    if not isinstance(mask, np.ndarray):
        got = "None" if mask is None else f"a {type(mask).__name__}"
        raise PerceptionError(f"{where} {got}, not a numpy array; {expected}")
    kind = mask.dtype.kind
    if kind not in "biu":
        hint = " (threshold probabilities: (p > 0.5).astype(np.uint8))" if kind == "f" else ""
        raise PerceptionError(f"{where} a {mask.dtype} mask; {expected}{hint}")
    if mask.shape != tuple(shape):
        raise PerceptionError(f"{where} a mask of shape {mask.shape}; {expected}")
    if kind != "b" and (mask.max() > 1 or (kind == "i" and mask.min() < 0)):
        bad = np.unique(mask[(mask < 0) | (mask > 1)])
        shown = ", ".join(map(str, bad[:5].tolist())) + (", ..." if len(bad) > 5 else "")
        hint = " (255 is the observation's free; a plug-in's free is 1)" if 255 in bad else ""
        raise PerceptionError(f"{where} mask values {shown}; {expected}{hint}")
    return mask


class Perception(ABC):
    """Maps (rgb, scan) to a freespace mask (uint8 0/1, the camera's H×W: :data:`MASK_CONVENTION`)."""

    #: True if :meth:`predict` needs the ground-truth labels (only the oracle does).
    needs_truth: bool = False
    #: True if :meth:`adapt` learns from support frames (the env then records them).
    needs_support: bool = False

    def adapt(self, support: Sequence[SupportFrame], key: str | None = None) -> None:
        """Adapt to a new building from its support frames (default: nothing to learn).

        ``key`` (the env passes the domain name) lets a plug-in keep one adaptation per
        domain and return to it with :meth:`select`. An instance holds the adaptation of the
        domain last selected, so give each env its own instance.
        """

    def select(self, key: str) -> None:
        """Switch back to the adaptation made under ``key`` (default: nothing to switch)."""

    @abstractmethod
    def predict(self, rgb: np.ndarray, scan: np.ndarray, truth: np.ndarray | None = None) -> np.ndarray:
        """Freespace mask for one frame (the camera's H×W, uint8 0/1, 1 = free; bool is taken as
        well); ``truth`` (labels) is passed only if ``needs_truth``."""

    def predict_batch(self, rgb: np.ndarray, scan: np.ndarray, truth: np.ndarray | None = None) -> np.ndarray:
        """Masks for a batch (N×H×W×3, N×beams); learned plug-ins override this to batch."""
        return np.stack([self.predict(rgb[i], scan[i], None if truth is None else truth[i]) for i in range(len(rgb))])


class CheckedPerception(Perception):
    """A plug-in as the env and its ``DomainAdapter`` call it: a mask out of the
    convention, or an exception from ``adapt``, ``select`` or ``predict``, becomes one line naming
    the plug-in — a :class:`PerceptionError` chained to the plug-in's own exception, or a
    ``ConfigError`` where the plug-in rejected the configuration. The masks are the plug-in's own."""

    def __init__(self, plugin: Perception, name: str, shape: tuple[int, int]):
        self.plugin, self.name, self.shape = plugin, name, shape

    @property
    def needs_truth(self) -> bool:
        return self.plugin.needs_truth

    @property
    def needs_support(self) -> bool:
        return self.plugin.needs_support

    def _failed(self, what: str, exc: Exception) -> Exception:
        first = str(exc).strip().splitlines()
        said = f": {first[0]}" if first else ""
        if isinstance(exc, ConfigError):
            return ConfigError(f"perception {self.name!r}: {what}{said}")
        return PerceptionError(f"perception {self.name!r}: {what} raised {type(exc).__name__}{said}")

    def adapt(self, support: Sequence[SupportFrame], key: str | None = None) -> None:
        try:
            self.plugin.adapt(support, key=key)
        except Exception as exc:
            raise self._failed("adapt", exc) from exc

    def select(self, key: str) -> None:
        try:
            self.plugin.select(key)
        except KeyError:  # not kept (a bounded cache): DomainAdapter adapts again
            raise
        except Exception as exc:
            raise self._failed("select", exc) from exc

    def predict(self, rgb, scan, truth=None):
        try:
            mask = self.plugin.predict(rgb, scan, truth=truth)
        except Exception as exc:
            raise self._failed("predict", exc) from exc
        return check_mask(mask, self.shape, self.name)
