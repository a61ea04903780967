"""Modality backbones: the light RGB stem and the two-stage attention depth module.

Paper, Section III-C. The RGB backbone is two 3×3 stride-2 convolutions with GELU, so an
H×W image becomes a C×H/4×W/4 feature. The depth module lifts the robot's 1D scan
(``num_beams`` ranges, one per angle) into a feature of the same grid, without being told
the camera calibration:

* **Stage 1 (horizontal, Eq. 1)** — each beam is a token (range features + the beam's angle);
  self-attention runs over all beams, then one learned query per image column attends over
  the beams. Which beams fall into which column is learned from data: the *implicit
  registration* of the paper.
* **Stage 2 (vertical, Eq. 2)** — each column's feature is reshaped into one token per feature
  row (plus a row embedding) and self-attention runs down the column, followed by the
  standard residual + LayerNorm + MLP block. Every row has its own token, so the output varies
  down a column: the authors' public code feeds this stage a single key, which makes its
  softmax identically 1 and the output constant per column; ours is tested not to be.

``horizontal=False`` / ``vertical=False`` replace a stage by its attention-free counterpart
(per-beam MLP + a learned linear beam→column map; per-row MLP), the paper's −H/−W ablations.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class RGBBackbone(nn.Module):
    """Two 3×3 stride-2 convolutions with GroupNorm + GELU: 3×H×W → C×H/4×W/4.

    GroupNorm rather than BatchNorm: the backbone is frozen during few-shot adaptation and
    runs on batches of one frame in the env, where batch statistics would be meaningless.
    """

    def __init__(self, channels: int = 32, hidden: int = 16):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, hidden, 3, stride=2, padding=1), nn.GroupNorm(4, hidden), nn.GELU(),
            nn.Conv2d(hidden, channels, 3, stride=2, padding=1), nn.GroupNorm(4, channels), nn.GELU(),
        )

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        return self.net(rgb)


class Attention(nn.Module):
    """Multi-head scaled dot-product attention with separate q/k/v projections (FC in Eq. 1/2)."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        if dim % heads:
            raise ValueError(f"attention dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.q, self.k, self.v = nn.Linear(dim, dim), nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, query: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        context = query if context is None else context
        b, n, d = query.shape
        h = self.heads

        def split(x: torch.Tensor) -> torch.Tensor:
            return x.view(b, x.shape[1], h, d // h).transpose(1, 2)

        y = F.scaled_dot_product_attention(split(self.q(query)), split(self.k(context)), split(self.v(context)))
        return self.out(y.transpose(1, 2).reshape(b, n, d))


class Block(nn.Module):
    """Pre-LN transformer block: x + Attn(LN x), then x + MLP(LN x). ``attend=False`` drops the
    attention (an MLP-only block, for the ablations)."""

    def __init__(self, dim: int, heads: int, attend: bool = True, mlp_ratio: int = 2):
        super().__init__()
        self.attn = Attention(dim, heads) if attend else None
        self.norm1 = nn.LayerNorm(dim) if attend else None
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, dim * mlp_ratio), nn.GELU(), nn.Linear(dim * mlp_ratio, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.attn is not None:
            x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class DepthAttention(nn.Module):
    """The two-stage attention depth module: scan [B, beams] → feature [B, C, rows, cols].

    ``max_range`` normalises ranges; each beam token is (r/max, 1/r clipped, cos θ, sin θ) —
    the range *and* the beam's angle, as the paper's depth vector encodes both.
    """

    def __init__(self, num_beams: int, rows: int, cols: int, channels: int = 32, dim: int = 32,
                 row_dim: int = 16, heads: int = 4, max_range: float = 5.0,
                 horizontal: bool = True, vertical: bool = True):
        super().__init__()
        self.num_beams, self.rows, self.cols, self.max_range = num_beams, rows, cols, max_range
        self.horizontal, self.vertical = horizontal, vertical
        angles = torch.arange(num_beams) * (2 * math.pi / num_beams)
        self.register_buffer("angle_feat", torch.stack([angles.cos(), angles.sin()], -1), persistent=False)
        self.embed = nn.Linear(4, dim)
        # Stage 1: self-attention over beams, then column queries attend over beams.
        self.beam_block = Block(dim, heads, attend=horizontal)
        if horizontal:
            self.col_query = nn.Parameter(torch.randn(cols, dim) * 0.02)
            self.col_norm = nn.LayerNorm(dim)
            self.col_attn = Attention(dim, heads)
        else:  # −H: a learned linear map from beams to columns, no attention
            self.col_map = nn.Linear(num_beams, cols)
        # Stage 2: reshape each column's feature into one token per row, attend down the column.
        self.to_rows = nn.Linear(dim, rows * row_dim)
        self.row_embed = nn.Parameter(torch.randn(rows, row_dim) * 0.02)
        self.row_block = Block(row_dim, max(1, heads // 2), attend=vertical)
        self.proj = nn.Conv2d(row_dim, channels, 1)
        self.row_dim = row_dim

    def tokens(self, scan: torch.Tensor) -> torch.Tensor:
        """Beam tokens [B, beams, 4]: normalised range, inverse range, angle cos/sin."""
        if scan.dim() != 2 or scan.shape[1] != self.num_beams:
            raise ValueError(f"scan must be [batch, {self.num_beams}] (one range per beam), got {list(scan.shape)}")
        r = scan.clamp(min=0.05) / self.max_range
        feats = torch.stack([r, (0.05 / self.max_range / r).clamp(max=1.0)], -1)
        return torch.cat([feats, self.angle_feat.expand(scan.shape[0], -1, -1)], -1)

    def columns(self, scan: torch.Tensor) -> torch.Tensor:
        """Stage 1: per-column features [B, cols, dim] (the horizontal attention h_d1)."""
        x = self.beam_block(self.embed(self.tokens(scan)))
        if self.horizontal:
            q = self.col_query.expand(x.shape[0], -1, -1)
            return q + self.col_attn(self.col_norm(q), x)
        return self.col_map(x.transpose(1, 2)).transpose(1, 2)

    def forward(self, scan: torch.Tensor) -> torch.Tensor:
        cols = self.columns(scan)
        b = cols.shape[0]
        # reshape(h_d1): [B, cols, dim] → [B·cols, rows, row_dim], row embedding marks the height.
        x = self.to_rows(cols).view(b * self.cols, self.rows, self.row_dim) + self.row_embed
        x = self.row_block(x)  # Eq. 2 + residual/LN/MLP
        x = x.view(b, self.cols, self.rows, self.row_dim).permute(0, 3, 2, 1)
        return self.proj(x)
