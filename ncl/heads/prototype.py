"""The paper's head (Fig. 2, Eq. 4/5): mask-pooled prototypes, cosine maps q+ and q−, light decoder.

The support's freespace and obstacle pixels are pooled into positive and negative
prototypes (:func:`ncl.prototypes.mask_pool`: local RoIAlign-style bins plus the global
average, or only the global average with ``pool="gap"``). Every query pixel's cosine
similarity to every prototype gives the maps q+ (p2p) and q− (n2p), which the
:class:`LightDecoder` turns into logits. ``negative=False`` drops the n2p branch (the paper's
"p2p only" ablation).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from ncl.heads.base import FewShotHead, HeadConfig, Support, register_head
from ncl.prototypes import POOLS, cell_shares, cosine_maps, mask_pool, num_prototypes


@dataclass(frozen=True)
class PrototypeConfig(HeadConfig):
    """Options of the prototype head: pooling (``local`` grid × grid bins + global, or ``gap``), the n2p
    branch, and the decoder width."""

    pool: str = field(default="local", metadata={"choices": POOLS})
    grid: int = field(default=3, metadata={"min": 1, "max": 8})
    negative: bool = True  # the n2p branch (False = the paper's "p2p only")
    hidden: int = field(default=32, metadata={"min": 4})  # the light decoder's width

    def __post_init__(self):
        super().__post_init__()
        num_prototypes(self.pool, self.grid)


@dataclass(frozen=True, eq=False)
class PrototypeSupport(Support):
    """Positive (freespace) and negative (obstacle) prototypes, each [B, P, C]; ``neg`` is None where the
    head has no n2p branch."""

    pos: torch.Tensor
    neg: torch.Tensor | None


def pool_prototypes(
    feat: torch.Tensor, mask: torch.Tensor, pool: str = "gap", grid: int = 3, negative: bool = True
) -> PrototypeSupport:
    """Prototypes of B support sets (features [B, K, C, h, w], masks [B, K, H, W]): freespace cells pool
    into ``pos``, obstacle cells into ``neg``, each weighted by its share of pixels of the class
    (:func:`ncl.prototypes.cell_shares`: an ignored pixel, 255, counts for neither; with a 0/1 mask
    the obstacle share is 1 − the freespace share)."""
    free, obstacle = cell_shares(mask, feat.shape[-2:])
    pos = mask_pool(feat, free, pool, grid)
    return PrototypeSupport(pos, mask_pool(feat, obstacle, pool, grid) if negative else None)


class LightDecoder(nn.Module):
    """Cosine maps [B, in, h, w] → logits [B, 2, H, W] (class 0 obstacle, 1 freespace).

    Two 3×3 conv + GELU layers give the decoder a little spatial context (a freespace region
    is contiguous; a chair leg is a thin vertical run), a 1×1 conv produces the logits, and
    bilinear upsampling returns to the input resolution. It is trained during few-shot
    adaptation, so it is kept small and norm-free (adaptation runs on batches of one to five
    frames).
    """

    def __init__(self, in_channels: int, hidden: int = 32):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, hidden, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(hidden, hidden, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(hidden, 2, 1),
        )

    def forward(self, maps: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        return F.interpolate(self.net(maps), size=size, mode="bilinear", align_corners=False)


@register_head("prototype")
class PrototypeHead(FewShotHead):
    """NCL's head: prototypes → cosine maps q+ (and q−) → :class:`LightDecoder`."""

    config_class = PrototypeConfig

    def __init__(self, config: PrototypeConfig, channels: int, image_size: tuple[int, int]):
        super().__init__(config, channels, image_size)
        maps = num_prototypes(config.pool, config.grid) * (2 if config.negative else 1)
        self.decoder = LightDecoder(maps, config.hidden)

    def summarise(self, support_feat: torch.Tensor, support_mask: torch.Tensor) -> PrototypeSupport:
        c = self.config
        return pool_prototypes(support_feat, support_mask, c.pool, c.grid, c.negative)

    def logits(self, query_feat: torch.Tensor, support: PrototypeSupport) -> torch.Tensor:
        maps = [cosine_maps(query_feat, support.pos)]
        if self.config.negative:
            maps.append(cosine_maps(query_feat, support.neg))
        return self.decoder(torch.cat(maps, 1), self.image_size)
