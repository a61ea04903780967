"""The interface every few-shot head implements, and the registry of heads.

A head turns fused support features and masks into a :class:`Support` summary once
(:meth:`FewShotHead.summarise`), then predicts any number of queries from it
(:meth:`FewShotHead.logits`). The split lets :class:`ncl.adapt.Adapted` cache the summary,
so predicting a query costs one encoder pass and the head. Shapes throughout: support
features [B, K, C, h, w] at 1/4 resolution, masks [B, K, H, W] at image resolution with
1 = freespace, logits [B, 2, H, W] with channel 0 = obstacle and 1 = freespace. A mask pixel may
also be 255 (:data:`ncl.prototypes.IGNORE`, a hand-drawn label's ignore band or a teacher's unsure
pixel): every head counts it as neither class when it pools a support, and every loss skips it
(:func:`ncl.prototypes.cross_entropy`).

A head is registered under a name with :func:`register_head`; ``ModelConfig.head`` names it
and ``ModelConfig.head_config`` holds an instance of its :attr:`FewShotHead.config_class`.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, TypeVar

import torch
import torch.nn.functional as F
from torch import nn

from envs.config import check_bounds
from ncl.prototypes import cross_entropy


@dataclass(frozen=True)
class HeadConfig:
    """Base of the per-head config dataclasses (frozen, JSON-serialisable, bounds in field metadata)."""

    def __post_init__(self):
        check_bounds(self)


S = TypeVar("S", bound="Support")


@dataclass(frozen=True, eq=False)
class Support:
    """Base of the per-head support summaries: tensor fields (or None) with a leading batch dimension."""

    @property
    def batch(self) -> int:
        """The number of support sets held (the leading dimension of every tensor field)."""
        return next(t.shape[0] for t in self._tensors().values())

    def expand(self: S, batch: int) -> S:
        """The same summary for ``batch`` queries: a summary of one support set is shared by all of them
        (a view, no copy, as adaptation predicts every support frame from one summary); a summary that
        already holds ``batch`` sets is returned as is."""
        if self.batch not in (1, batch):
            raise ValueError(
                f"a support summary of {self.batch} sets cannot serve {batch} queries; it must hold 1 or {batch}"
            )
        return dataclasses.replace(self, **{k: t.expand(batch, *t.shape[1:]) for k, t in self._tensors().items()})

    def _tensors(self) -> dict[str, torch.Tensor]:
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return {k: v for k, v in fields.items() if isinstance(v, torch.Tensor)}


class FewShotHead(nn.Module, ABC):
    """A few-shot segmentation head on fused features: support summary → query logits, and its losses.

    Subclasses set :attr:`config_class` and implement :meth:`summarise` and :meth:`logits`;
    :meth:`loss` (query cross-entropy) and :meth:`adaptation_loss` (the support predicts
    itself) are the defaults a head overrides when its method trains differently.
    ``channels`` is the fused feature width C and ``image_size`` the (H, W) of the logits.
    """

    name: ClassVar[str] = ""  # set by register_head
    config_class: ClassVar[type[HeadConfig]] = HeadConfig

    def __init__(self, config: HeadConfig, channels: int, image_size: tuple[int, int]):
        super().__init__()
        if not isinstance(config, self.config_class):
            raise ValueError(f"head {self.name!r} takes a {self.config_class.__name__}, got {type(config).__name__}")
        self.config, self.channels, self.image_size = config, channels, tuple(image_size)

    @abstractmethod
    def summarise(self, support_feat: torch.Tensor, support_mask: torch.Tensor) -> Support:
        """The summary of B support sets: features [B, K, C, h, w], masks [B, K, H, W]."""

    @abstractmethod
    def logits(self, query_feat: torch.Tensor, support: Support) -> torch.Tensor:
        """Query logits [B, 2, H, W] from query features [B, C, h, w] and a summary of B support sets."""

    def loss(
        self, support_feat: torch.Tensor, support_mask: torch.Tensor, query_feat: torch.Tensor, query_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The episode loss and the query logits: support [B or 1, K, ...] (a single support set is shared
        by all B queries), query features [B, C, h, w], query masks [B, H, W] (255 pixels are skipped)."""
        logits = self.logits(query_feat, self.summarise(support_feat, support_mask).expand(query_feat.shape[0]))
        return cross_entropy(logits, query_mask), logits

    def adaptation_loss(self, feat: torch.Tensor, mask: torch.Tensor) -> torch.Tensor | None:
        """The loss few-shot adaptation minimises on the K support frames (feat [K, C, h, w], mask
        [K, H, W]), or None where this head does not train on them. The paper's protocol: the
        support set predicts itself."""
        return self.loss(feat.unsqueeze(0), mask.unsqueeze(0), feat, mask)[0]

    def upsample(self, logits: torch.Tensor) -> torch.Tensor:
        """Feature-resolution logits [B, 2, h, w] → image resolution [B, 2, H, W] (bilinear)."""
        return F.interpolate(logits, size=self.image_size, mode="bilinear", align_corners=False)


HEADS: dict[str, type[FewShotHead]] = {}

H = TypeVar("H", bound=type[FewShotHead])


def register_head(name: str) -> Callable[[H], H]:
    """Class decorator: add a :class:`FewShotHead` subclass to :data:`HEADS` under ``name``."""
    if not name or any(ch in name for ch in "@,/ "):
        raise ValueError(f"head name {name!r} must be non-empty without '@', ',', '/' or spaces")

    def add(cls: H) -> H:
        if not (isinstance(cls, type) and issubclass(cls, FewShotHead)):
            raise ValueError(f"head {name!r} must be a FewShotHead subclass, got {cls!r}")
        if not (dataclasses.is_dataclass(cls.config_class) and issubclass(cls.config_class, HeadConfig)):
            raise ValueError(f"head {name!r} needs a HeadConfig dataclass as config_class")
        cls.name = name
        HEADS[name] = cls
        return cls

    return add


def head_class(name: str) -> type[FewShotHead]:
    """A registered head by name; unknown names list the valid ones."""
    try:
        return HEADS[name]
    except KeyError:
        raise KeyError(f"unknown head {name!r}; valid: {', '.join(HEADS)}") from None
