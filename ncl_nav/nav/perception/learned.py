"""Few-shot segmenters as env perception plug-ins (``ncl``, ``vision``, ``panet``, ``cwt``, ``bam``, or any
weights file written by ``ncl-nav fss pretrain``).

A :class:`LearnedPerception` loads a method's weights (the shipped ones by default), adapts
them to each new domain from the env's support frames with the paper's protocol
(:func:`ncl.adapt.adapt`), keeps one adaptation per domain, and predicts freespace for single
frames or batches (:meth:`LearnedPerception.predict_batch`, one encoder pass). Frames at
another resolution than the model's are resized in and the mask resized back, so the
``fast`` preset's 80×60 camera works with weights trained at 160×120.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence

import cv2
import numpy as np

from envs.config import ConfigError
from ncl_nav.nav.perception.base import Perception, SupportFrame


class LearnedPerception(Perception):
    """A few-shot segmenter behind the :class:`~ncl_nav.nav.perception.Perception` interface.

    ``method`` names the segmenter (``ncl``, ``vision``, ``ncl@dformer``, ...; default ``ncl``) and
    ``weights`` a file to load in place of its shipped weights. Without ``method``, the file's own
    method is used; with both, they must agree — a file of another method is a
    :class:`~envs.config.ConfigError` naming both, unless ``allow_other_method=True`` (the file's
    method is then used). ``device`` is where the segmenter adapts and predicts: ``cpu`` (default),
    ``cuda``, or ``auto`` (CUDA when torch sees one; :func:`ncl.devices.resolve_device`); frames
    go to it as uint8 and masks come back to the CPU. It keeps the adaptations of the
    ``max_adaptations`` domains used last (about 1 MB each for the shipped models): a run over
    hundreds of randomised domains stays bounded, and :class:`~ncl_nav.nav.support.DomainAdapter`
    re-adapts a domain that was dropped from the same support frames (the same segmenter).
    """

    needs_support = True

    def __init__(
        self,
        method: str | None = None,
        weights: str | None = None,
        adapt_config=None,
        *,
        allow_other_method: bool = False,
        device: str = "cpu",
        max_adaptations: int = 32,
    ):
        from ncl.adapt import AdaptConfig
        from ncl.devices import resolve_device
        from ncl.models import canonical_name, variant_name
        from ncl.weights import load

        self.device = resolve_device(device)  # a bad name or a missing GPU fails before any loading
        self.model = load(weights or method or "ncl").to(self.device)
        self.method = variant_name(self.model.config)
        if weights and method is not None and not allow_other_method:
            asked = canonical_name(method)  # an unknown name lists the valid ones
            if self.method != asked:
                raise ConfigError(
                    f"weights {weights} are {self.method!r} weights, not {asked!r}; pass method={self.method!r} "
                    "(or None: the file's own), or allow_other_method=True"
                )
        if not isinstance(max_adaptations, int) or max_adaptations < 1:
            raise ConfigError(f"max_adaptations = {max_adaptations!r} must be a positive integer")
        self.adapt_config = adapt_config or AdaptConfig()
        self.max_adaptations = max_adaptations
        self._adapted: OrderedDict[str | None, object] = OrderedDict()  # least recently used first
        self._current = None

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) the model takes."""
        return self.model.config.width, self.model.config.height

    def _resize_rgb(self, rgb: np.ndarray) -> np.ndarray:
        w, h = self.size
        if rgb.shape[-3:-1] == (h, w):
            return rgb
        return np.stack(
            [cv2.resize(f, (w, h), interpolation=cv2.INTER_LINEAR) for f in rgb.reshape(-1, *rgb.shape[-3:])]
        )

    def _check_scan(self, scan: np.ndarray) -> np.ndarray:
        n = self.model.config.num_beams
        if scan.shape[-1] != n:
            raise ConfigError(f"scan has {scan.shape[-1]} beams; the {self.method} model needs {n}")
        return scan.reshape(-1, n)

    def adapt(self, support: Sequence[SupportFrame], key: str | None = None) -> None:
        from ncl.adapt import adapt

        if not support:
            raise ValueError("adaptation needs at least one support frame")
        w, h = self.size
        rgb = self._resize_rgb(np.stack([s.rgb for s in support]))
        scan = self._check_scan(np.stack([s.scan for s in support]))
        mask = np.stack([cv2.resize(s.mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) for s in support])
        self._current = self._adapted[key] = adapt(self.model, rgb, scan, mask, self.adapt_config)
        self._adapted.move_to_end(key)
        while len(self._adapted) > self.max_adaptations:
            self._adapted.popitem(last=False)

    def select(self, key: str) -> None:
        if key not in self._adapted:
            kept = ", ".join(sorted(map(str, self._adapted))) or "none"
            raise KeyError(f"no adaptation for {key!r}; adapted: {kept}")
        self._adapted.move_to_end(key)
        self._current = self._adapted[key]

    def predict(self, rgb, scan, truth=None):
        return self.predict_batch(rgb[None], scan[None])[0]

    def predict_batch(self, rgb, scan, truth=None):
        if self._current is None:
            raise RuntimeError(f"{self.method} perception must adapt() to support frames before predicting")
        h, w = rgb.shape[1:3]
        masks = self._current.predict(self._resize_rgb(rgb), self._check_scan(scan))
        if masks.shape[1:] != (h, w):
            masks = np.stack([cv2.resize(m, (w, h), interpolation=cv2.INTER_NEAREST) for m in masks])
        return masks
