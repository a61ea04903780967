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

``horizontal=False`` / ``vertical=False`` are the paper's ablations (Table III), each built,
as its text describes them, by *adding* one stage to the baseline:

* **−H −W (baseline)** — no learned registration at all: the scan is warped to the image width
  by the camera's horizontal field of view (:func:`warp_scan_to_columns`), duplicated down the
  rows, and projected per pixel to the feature channels.
* **−H +W** — the same FOV warp gives the columns (a linear lift of each column's range
  features), then stage 2 attends down each column.
* **+H −W** — stage 1 registers the beams to the columns by attention, and each column's
  feature is duplicated down the rows (no stage 2).

Every −H variant uses the camera calibration (``hfov_deg``, and optionally an assumed lidar
``yaw_offset_deg``); +H +W never does.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

# envs.sensors.CameraConfig().hfov_deg, repeated here so the model does not import the simulator
# (tests/ncl/test_depth_ablation.py checks the two agree).
DEFAULT_HFOV_DEG = 80.0


def nominal_beam_angles(num_beams: int) -> torch.Tensor:
    """Beam ``i`` at ``2π i / num_beams`` rad, counter-clockwise from forward (envs.sensors)."""
    return torch.arange(num_beams, dtype=torch.float64) * (2 * math.pi / num_beams)


def column_weights(
    width: int, hfov_deg: float, beam_angles: torch.Tensor | int, yaw_offset_deg: float = 0.0
) -> torch.Tensor:
    """The [width, beams] averaging matrix of the FOV warp (each row sums to 1).

    Geometry of ``envs.sensors.CameraConfig.intrinsics``: focal ``f = (width/2)/tan(hfov/2)``,
    centre ``cx = (width-1)/2`` (pixel-index coordinates), x to the right; a beam is
    counter-clockwise (to the left) positive, so a beam at bearing ``φ`` (``|φ| < 90°``)
    lands at ``u = cx - f·tan φ`` and belongs to column ``floor(u + 0.5)`` if that lies in
    ``[0, width)`` (both columns if ``u`` is on their shared edge). A column averages the
    beams it holds; a column holding none (more columns than beams in the FOV) takes the beam
    nearest in angle to its centre bearing ``-atan((j - cx)/f)``. The feature grid at 1/4
    resolution gets the same bearings as the image columns it covers, so ``width`` can be
    either.

    ``beam_angles`` are radians (a tensor, array or sequence; an int means that many nominal
    beams); ``yaw_offset_deg`` is an assumed lidar mount yaw, added to every beam's angle as
    ``envs.sensors.Lidar`` does. The warp ignores the camera pitch and the lidar–camera
    translation (parallax): it is the crude, calibration-only registration that the attention
    stages are compared against.
    """
    if width < 1:
        raise ValueError(f"width = {width} must be at least 1")
    if not 0.0 < hfov_deg < 180.0:
        raise ValueError(f"hfov_deg = {hfov_deg} must lie in (0, 180)")
    angles = (
        nominal_beam_angles(beam_angles)
        if isinstance(beam_angles, int)
        else torch.as_tensor(beam_angles, dtype=torch.float64).flatten()
    )
    if angles.numel() == 0:
        raise ValueError("need at least one beam")
    phi = angles + math.radians(yaw_offset_deg)
    phi = torch.atan2(phi.sin(), phi.cos())  # wrap to (-π, π]
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    cx = (width - 1) / 2
    weights = torch.zeros(width, angles.numel(), dtype=torch.float64)
    ahead = phi.cos() > 1e-9  # behind the camera plane a beam has no image column
    u = cx - f * torch.tan(torch.where(ahead, phi, torch.zeros_like(phi)))
    col = torch.floor(u + 0.5).long()
    # A beam exactly on a column edge (beam 0 on the centre edge of an even width) counts for
    # both columns, so mirroring the scan mirrors the warp (flip augmentation, ncl.data).
    on_edge = (u + 0.5 - col).abs() < 1e-9
    for c in (col, torch.where(on_edge, col - 1, col)):
        inside = ahead & (c >= 0) & (c < width)
        beams = torch.nonzero(inside).flatten()
        weights[c[beams], beams] = 1.0
    centre = -torch.atan((torch.arange(width, dtype=torch.float64) - cx) / f)  # [width]
    gap = torch.atan2((phi[None] - centre[:, None]).sin(), (phi[None] - centre[:, None]).cos()).abs()
    empty = weights.sum(1) == 0
    weights[empty, gap[empty].argmin(1)] = 1.0
    return (weights / weights.sum(1, keepdim=True)).float()


def warp_scan_to_columns(
    scan: torch.Tensor,
    width: int,
    hfov_deg: float = DEFAULT_HFOV_DEG,
    beam_angles: torch.Tensor | None = None,
    yaw_offset_deg: float = 0.0,
) -> torch.Tensor:
    """The scan warped to the image width: [..., beams] ranges → [..., width] (see
    :func:`column_weights`); ``beam_angles`` defaults to the nominal ``2π i / beams``."""
    angles = scan.shape[-1] if beam_angles is None else beam_angles
    w = column_weights(width, hfov_deg, angles, yaw_offset_deg).to(scan.device, scan.dtype)
    if w.shape[1] != scan.shape[-1]:
        raise ValueError(f"scan has {scan.shape[-1]} beams but {w.shape[1]} beam angles were given")
    return scan @ w.T


class RGBBackbone(nn.Module):
    """Two 3×3 stride-2 convolutions with GroupNorm + GELU: 3×H×W → C×H/4×W/4.

    GroupNorm rather than BatchNorm: the backbone is frozen during few-shot adaptation and
    runs on batches of one frame in the env, where batch statistics would be meaningless.
    """

    def __init__(self, channels: int = 32, hidden: int = 16):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, hidden, 3, stride=2, padding=1),
            nn.GroupNorm(4, hidden),
            nn.GELU(),
            nn.Conv2d(hidden, channels, 3, stride=2, padding=1),
            nn.GroupNorm(4, channels),
            nn.GELU(),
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

    ``horizontal``/``vertical`` select the ablations (module docstring); ``hfov_deg`` and
    ``yaw_offset_deg`` are used by the −H ones only (the FOV warp). The −H −W per-pixel projection is a
    two-layer 1×1-conv MLP on (r/max, 1/r clipped) rather than one linear layer: with a single
    linear map every depth channel would be an affine function of the range, whereas the
    paper's baseline feeds its pseudo-depth map to the fusion framework's own depth stem. It
    still mixes nothing across pixels, columns or beams.
    """

    def __init__(
        self,
        num_beams: int,
        rows: int,
        cols: int,
        channels: int = 32,
        dim: int = 32,
        row_dim: int = 16,
        heads: int = 4,
        max_range: float = 5.0,
        horizontal: bool = True,
        vertical: bool = True,
        hfov_deg: float = DEFAULT_HFOV_DEG,
        yaw_offset_deg: float = 0.0,
        beam_bearings: tuple[float, float] | None = None,
    ):
        super().__init__()
        self.num_beams, self.rows, self.cols, self.max_range = num_beams, rows, cols, max_range
        self.horizontal, self.vertical = horizontal, vertical
        self.row_dim = row_dim
        if beam_bearings is None:  # the full-circle convention, computed as it always was
            angles = torch.arange(num_beams) * (2 * math.pi / num_beams)
            beams: torch.Tensor | int = num_beams
        else:  # e.g. the front 90° of a 0.25° scanner (envs.sensor_presets "authors-front90")
            start, step = beam_bearings
            step = step or 360.0 / num_beams
            angles = torch.deg2rad(start + torch.arange(num_beams, dtype=torch.float64) * step).float()
            beams = angles.double()
        self.register_buffer("angle_feat", torch.stack([angles.cos(), angles.sin()], -1), persistent=False)
        self.warped = not (horizontal or vertical)  # the −H −W baseline
        if not horizontal:  # −H: the calibrated FOV warp stands in for stage 1
            self.hfov_deg, self.yaw_offset_deg = float(hfov_deg), float(yaw_offset_deg)
            # not persistent: it is geometry, not a weight, and state dicts stay as they were
            self.register_buffer("warp", column_weights(cols, hfov_deg, beams, yaw_offset_deg), persistent=False)
        if self.warped:  # −H −W: warp, row duplication, per-pixel projection; nothing else
            self.lift = nn.Conv2d(2, dim, 1)
            self.proj = nn.Conv2d(dim, channels, 1)
            return
        if horizontal:
            # Stage 1: self-attention over beams, then column queries attend over beams.
            self.embed = nn.Linear(4, dim)
            self.beam_block = Block(dim, heads)
            self.col_query = nn.Parameter(torch.randn(cols, dim) * 0.02)
            self.col_norm = nn.LayerNorm(dim)
            self.col_attn = Attention(dim, heads)
        else:  # −H +W: each warped column's range features lifted to a token
            self.col_embed = nn.Linear(2, dim)
        if vertical:
            # Stage 2: reshape each column's feature into one token per row, attend down the column.
            self.to_rows = nn.Linear(dim, rows * row_dim)
            self.row_embed = nn.Parameter(torch.randn(rows, row_dim) * 0.02)
            self.row_block = Block(row_dim, max(1, heads // 2))
            self.proj = nn.Conv2d(row_dim, channels, 1)
        else:  # +H −W: the column features duplicated down the rows, projected per pixel
            self.proj = nn.Conv2d(dim, channels, 1)

    def _check(self, scan: torch.Tensor) -> None:
        if scan.dim() != 2 or scan.shape[1] != self.num_beams:
            raise ValueError(f"scan must be [batch, {self.num_beams}] (one range per beam), got {list(scan.shape)}")

    def range_features(self, ranges: torch.Tensor) -> torch.Tensor:
        """[..., n] ranges → [..., n, 2]: normalised range and clipped inverse range."""
        r = ranges.clamp(min=0.05) / self.max_range
        return torch.stack([r, (0.05 / self.max_range / r).clamp(max=1.0)], -1)

    def tokens(self, scan: torch.Tensor) -> torch.Tensor:
        """Beam tokens [B, beams, 4]: normalised range, inverse range, angle cos/sin."""
        self._check(scan)
        return torch.cat([self.range_features(scan), self.angle_feat.expand(scan.shape[0], -1, -1)], -1)

    def columns(self, scan: torch.Tensor) -> torch.Tensor:
        """Stage 1: per-column features [B, cols, dim] (the horizontal attention h_d1); without
        stage 1 the FOV-warped range features instead ([B, cols, 2] in the −H −W baseline)."""
        self._check(scan)
        if not self.horizontal:
            # warp the ranges themselves (the paper warps "the depth vector"), then featurise
            warped = self.range_features(scan @ self.warp.T)
            return warped if self.warped else self.col_embed(warped)
        x = self.beam_block(self.embed(self.tokens(scan)))
        q = self.col_query.expand(x.shape[0], -1, -1)
        return q + self.col_attn(self.col_norm(q), x)

    def forward(self, scan: torch.Tensor) -> torch.Tensor:
        cols = self.columns(scan)
        b = cols.shape[0]
        if not self.vertical:  # duplicate each column down the rows, then project every pixel alike
            x = cols.transpose(1, 2)[:, :, None, :].expand(b, cols.shape[-1], self.rows, self.cols)
            return self.proj(F.gelu(self.lift(x))) if self.warped else self.proj(x)
        # reshape(h_d1): [B, cols, dim] → [B·cols, rows, row_dim], row embedding marks the height.
        x = self.to_rows(cols).view(b * self.cols, self.rows, self.row_dim) + self.row_embed
        x = self.row_block(x)  # Eq. 2 + residual/LN/MLP
        x = x.view(b, self.cols, self.rows, self.row_dim).permute(0, 3, 2, 1)
        return self.proj(x)
