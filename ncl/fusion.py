"""RGB–depth fusion modules (Eq. 3): ``Fusion(rgb_feat, depth_feat) → feat``, all C×h×w.

The paper plugs in existing fusion frameworks; this module defines the interface and a
CPU-sized CMX-style implementation (Zhang et al., CMX, T-ITS 2023):

1. **Feature rectification (FRM)** — each modality is corrected by the other along channels
   (an MLP on pooled statistics of both) and space (a 1×1-conv map of both).
2. **Feature fusion (FFM)** — cross-attention between the modalities with CMX's efficient
   global-context form (softmaxed keys × values gives a per-head context matrix, which the
   other modality's queries read: linear in the number of pixels), then a channel embedding
   (1×1 conv + depth-wise 3×3 conv, residual) that merges both streams into one feature.

and a CPU-sized DFormer-style block (Yin et al., DFormer, ICLR 2024), :class:`DFormerFusion`:

1. **Local enhancement attention** — the depth stream alone produces a spatial attention map
   (1×1 projection → large-kernel depth-wise conv), which multiplies a value projection of
   the RGB stream: depth decides *where* RGB evidence counts (depth-guided modulation).
2. **Global awareness attention** — as DFormer's GAA, queries come from both modalities
   average-pooled to a small fixed grid (7×7) and attend to keys/values of the full-resolution
   RGB stream; the 7×7 result is upsampled bilinearly to the feature grid, so global context
   costs O(49 × pixels) instead of O(pixels²). (DFormer's extra RGB-only local branch is left
   out at this size.)
3. Both results update the RGB stream (projection + residual, then an MLP); the depth stream
   keeps its own residual update; the two streams are merged into one feature exactly as in
   CMX's channel embedding, so both fusions end in the same kind of layer.

Register new fusion modules in :data:`FUSIONS`; every entry takes ``(channels)`` and maps
``(rgb, depth)``, both [B, C, h, w], to [B, C, h, w] (``C`` divisible by 4 for the GroupNorm).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn


class Fusion(nn.Module):
    """Interface: ``forward(rgb, depth)`` with both [B, C, h, w] → fused [B, C, h, w]."""

    def __init__(self, channels: int):
        super().__init__()
        self.channels = channels

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError


class Rectify(nn.Module):
    """CMX feature rectification: channel- and spatial-wise cross-modal correction."""

    def __init__(self, channels: int, reduction: int = 2, lam: float = 0.5):
        super().__init__()
        c = channels
        self.lam = lam
        self.channel = nn.Sequential(nn.Linear(4 * c, c // reduction), nn.GELU(), nn.Linear(c // reduction, 2 * c))
        self.spatial = nn.Sequential(nn.Conv2d(2 * c, c // reduction, 1), nn.GELU(), nn.Conv2d(c // reduction, 2, 1))

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b, c = rgb.shape[:2]
        stats = torch.cat([rgb.mean((2, 3)), rgb.amax((2, 3)), depth.mean((2, 3)), depth.amax((2, 3))], 1)
        cw = torch.sigmoid(self.channel(stats)).view(b, 2, c, 1, 1)
        sw = torch.sigmoid(self.spatial(torch.cat([rgb, depth], 1))).unsqueeze(2)  # [B, 2, 1, h, w]
        rgb_out = rgb + self.lam * (cw[:, 1] + sw[:, 1]) * depth
        depth_out = depth + self.lam * (cw[:, 0] + sw[:, 0]) * rgb
        return rgb_out, depth_out


class CrossContext(nn.Module):
    """CMX's efficient cross-attention: queries of one modality read the other's global context."""

    def __init__(self, channels: int, heads: int):
        super().__init__()
        if channels % heads:
            raise ValueError(f"fusion channels {channels} are not divisible by heads {heads}")
        self.heads = heads
        self.split_a = nn.Linear(channels, 2 * channels)  # → residual u, interactive x
        self.split_b = nn.Linear(channels, 2 * channels)
        self.kv_a, self.kv_b = nn.Linear(channels, 2 * channels), nn.Linear(channels, 2 * channels)
        self.merge_a, self.merge_b = nn.Linear(2 * channels, channels), nn.Linear(2 * channels, channels)

    def _context(self, x: torch.Tensor, kv: nn.Linear) -> torch.Tensor:
        b, n, c = x.shape
        k, v = kv(x).view(b, n, 2, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)  # [B, h, n, d] each
        return k.softmax(dim=2).transpose(-1, -2) @ v  # [B, h, d, d]: global context per head

    def _read(self, x: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        q = x.view(b, n, self.heads, c // self.heads).transpose(1, 2).softmax(dim=-1)
        return (q @ ctx).transpose(1, 2).reshape(b, n, c)

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        ua, xa = self.split_a(a).chunk(2, -1)
        ub, xb = self.split_b(b).chunk(2, -1)
        ctx_a, ctx_b = self._context(xa, self.kv_a), self._context(xb, self.kv_b)
        a_out = a + self.merge_a(torch.cat([ua, self._read(xa, ctx_b)], -1))
        b_out = b + self.merge_b(torch.cat([ub, self._read(xb, ctx_a)], -1))
        return a_out, b_out


class CMXFusion(Fusion):
    """CMX-style fusion: rectification, cross-context attention, channel embedding."""

    def __init__(self, channels: int, heads: int = 4):
        super().__init__(channels)
        c = channels
        self.rectify = Rectify(c)
        self.norm_a, self.norm_b = nn.LayerNorm(c), nn.LayerNorm(c)
        self.cross = CrossContext(c, heads)
        self.embed = nn.Conv2d(2 * c, c, 1)
        self.dw = nn.Conv2d(c, c, 3, padding=1, groups=c)
        self.norm = nn.GroupNorm(4, c)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        if rgb.shape != depth.shape:
            raise ValueError(
                f"fusion needs matching RGB and depth features, got {list(rgb.shape)} and {list(depth.shape)}"
            )
        b, c, h, w = rgb.shape
        rgb, depth = self.rectify(rgb, depth)
        ta = self.norm_a(rgb.flatten(2).transpose(1, 2))
        tb = self.norm_b(depth.flatten(2).transpose(1, 2))
        ta, tb = self.cross(ta, tb)
        x = torch.cat([ta, tb], -1).transpose(1, 2).reshape(b, 2 * c, h, w)
        x = self.embed(x)
        return self.norm(x + self.dw(F.gelu(x)))


class DFormerFusion(Fusion):
    """DFormer-style RGB-D block: depth-gated local attention + pooled global attention.

    DFormer interleaves such blocks inside a pretrained RGB-D encoder; here, as in the paper's
    use of it, one block fuses the already-encoded RGB and depth features of Eq. 3. Both
    streams keep ``C`` channels (our depth module already outputs ``C``; DFormer's thinner depth
    branch is a cost saving this tiny model does not need).

    Parameter count at ``C = 32``: 18,944, like :class:`CMXFusion`'s 19,426
    (``tests/ncl/test_fusion.py`` prints and bounds both).
    """

    def __init__(self, channels: int, heads: int = 4, kernel: int = 7, pool: int = 7, mlp_ratio: int = 2):
        super().__init__(channels)
        c = channels
        if c % heads:
            raise ValueError(f"fusion channels {c} are not divisible by heads {heads}")
        if kernel % 2 == 0:
            raise ValueError(f"kernel {kernel} must be odd so the depth attention map stays aligned with the pixels")
        self.heads, self.pool = heads, pool
        self.norm_rgb, self.norm_depth = nn.LayerNorm(c), nn.LayerNorm(c)
        # Local: the attention map comes from depth only, through a large depth-wise kernel, so a
        # range discontinuity (an obstacle edge) can re-weight RGB over a neighbourhood at the
        # cost of k² weights per channel rather than a dense k×k conv.
        self.depth_in = nn.Linear(c, c)
        self.depth_dw = nn.Conv2d(c, c, kernel, padding=kernel // 2, groups=c)
        self.depth_gate = nn.Linear(c, c)
        self.value = nn.Linear(c, c)
        # Global awareness (DFormer's GAA): queries from both modalities pooled to a coarse grid,
        # keys/values from the full-resolution RGB, the result upsampled back, so depth decides
        # what each region gathers from the whole image at the cost of pool² queries.
        self.query = nn.Linear(2 * c, c)
        self.kv = nn.Linear(c, 2 * c)
        self.proj = nn.Linear(2 * c, c)
        self.depth_out = nn.Linear(c, c)
        self.norm_mlp = nn.LayerNorm(c)
        self.mlp = nn.Sequential(nn.Linear(c, mlp_ratio * c), nn.GELU(), nn.Linear(mlp_ratio * c, c))
        # Merge of the two streams: the same channel embedding as CMX's FFM.
        self.embed = nn.Conv2d(2 * c, c, 1)
        self.dw = nn.Conv2d(c, c, 3, padding=1, groups=c)
        self.norm = nn.GroupNorm(4, c)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        return x.view(b, n, self.heads, c // self.heads).transpose(1, 2)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        if rgb.shape != depth.shape:
            raise ValueError(
                f"fusion needs matching RGB and depth features, got {list(rgb.shape)} and {list(depth.shape)}"
            )
        b, c, h, w = rgb.shape
        x = rgb.flatten(2).transpose(1, 2)  # tokens [B, n, C]
        d = depth.flatten(2).transpose(1, 2)
        xn, dn = self.norm_rgb(x), self.norm_depth(d)

        # Local enhancement: depth → large-kernel depth-wise attention map ⊙ RGB values.
        e = self.depth_in(dn).transpose(1, 2).reshape(b, c, h, w)
        e = F.gelu(self.depth_dw(e)).flatten(2).transpose(1, 2)
        local = self.depth_gate(e) * self.value(xn)

        # Global awareness: pooled RGB+depth queries over full-resolution RGB keys/values.
        both = torch.cat([xn, dn], -1).transpose(1, 2).reshape(b, 2 * c, h, w)
        ph, pw = min(self.pool, h), min(self.pool, w)
        pooled = F.adaptive_avg_pool2d(both, (ph, pw)).flatten(2).transpose(1, 2)
        k, v = self.kv(xn).chunk(2, -1)
        glob = F.scaled_dot_product_attention(self._heads(self.query(pooled)), self._heads(k), self._heads(v))
        glob = glob.transpose(1, 2).reshape(b, ph * pw, c).transpose(1, 2).reshape(b, c, ph, pw)
        glob = F.interpolate(glob, size=(h, w), mode="bilinear", align_corners=False).flatten(2).transpose(1, 2)

        x = x + self.proj(torch.cat([local, glob], -1))
        x = x + self.mlp(self.norm_mlp(x))
        d = d + self.depth_out(e)  # the depth stream keeps its own (local) update

        y = torch.cat([x, d], -1).transpose(1, 2).reshape(b, 2 * c, h, w)
        y = self.embed(y)
        return self.norm(y + self.dw(F.gelu(y)))


FUSIONS: dict[str, Callable[..., Fusion]] = {"cmx": CMXFusion, "dformer": DFormerFusion}


def make_fusion(name: str, channels: int) -> Fusion:
    """A fusion module by name; unknown names list the valid ones."""
    try:
        return FUSIONS[name](channels)
    except KeyError:
        raise KeyError(f"unknown fusion {name!r}; valid: {', '.join(FUSIONS)}") from None
