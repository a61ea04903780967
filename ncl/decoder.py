"""The light decoder: concatenated cosine maps (q+, q−) → two-class logits at image size.

Two 3×3 conv + GELU layers give the decoder a little spatial context (a freespace region
is contiguous; a chair leg is a thin vertical run), a 1×1 conv produces obstacle/freespace
logits, and bilinear upsampling returns to the input resolution. It is one of the two
modules trained during few-shot adaptation, so it is kept small and norm-free (adaptation
runs on batches of one to five frames).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class LightDecoder(nn.Module):
    """Cosine maps [B, in, h, w] → logits [B, 2, H, W] (class 0 obstacle, 1 freespace)."""

    def __init__(self, in_channels: int, hidden: int = 32):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, hidden, 3, padding=1), nn.GELU(),
            nn.Conv2d(hidden, hidden, 3, padding=1), nn.GELU(),
            nn.Conv2d(hidden, 2, 1),
        )

    def forward(self, maps: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        return F.interpolate(self.net(maps), size=size, mode="bilinear", align_corners=False)
