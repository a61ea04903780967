"""The support-pooling primitives the few-shot heads share (:mod:`ncl.heads`): the mask's share of each
feature cell, mask pooling into prototypes, support cells as rows, and cosine maps against a query
feature (Eq. 4/5).

``mask_pool`` turns support features and a soft support mask (the share of each feature
cell that belongs to the polarity) into prototypes. ``pool="local"`` is the paper's mask
pooling adapted from RoIAlign: the mask's bounding box is split into an S×S grid and each
bin gives a masked-average prototype, which keeps where in the support a floor or obstacle
appearance occurs; a global masked average (GAP, as PANet) is always prototype 0.
``pool="gap"`` keeps only that one.

Empty masks are normal (a support frame may show no obstacle at all): a bin without mask
pixels falls back to the global prototype, and a polarity with no pixels anywhere gives a
zero prototype whose cosine map is exactly 0 — never NaN.

Support masks may hold :data:`IGNORE` (255) pixels, as hand-drawn labels do (an ignore band
along outlines, a teacher's unsure pixels: :mod:`envs.annotation`): such a pixel is neither
freespace nor obstacle. :func:`cell_shares` gives each feature cell's freespace share (pixels
== 1) and obstacle share (pixels == 0); with a 0/1 mask they are exactly the ``frac`` and
``1 − frac`` the heads have always pooled, so exact labels give the same floats as before.
Every cross-entropy on a mask goes through :func:`cross_entropy`, which skips 255 pixels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from envs.annotation import IGNORE

EPS = 1e-6
POOLS = ("local", "gap")


def num_prototypes(pool: str, grid: int) -> int:
    """Prototypes per polarity: 1 global + grid² local for ``local``, 1 for ``gap``."""
    if pool not in POOLS:
        raise ValueError(f"unknown pool {pool!r}; valid: {', '.join(POOLS)}")
    return 1 + grid * grid if pool == "local" else 1


def _area_share(mask: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Area average of a full-resolution mask over each feature cell: [..., H, W] → [..., h, w]."""
    lead = mask.shape[:-2]
    m = mask.reshape(-1, 1, *mask.shape[-2:]).float()
    return F.adaptive_avg_pool2d(m, size).reshape(*lead, *size)


def cell_fraction(mask: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Share of each feature cell covered by a full-resolution 0/1 mask: [..., H, W] → [..., h, w].

    :data:`IGNORE` (255) pixels count as not freespace (for the obstacle share, which does not
    count them either, see :func:`cell_shares`); every other value is averaged as it is, so a
    0/1 (or soft) mask gives the same floats as ever."""
    return _area_share(mask.masked_fill(mask == IGNORE, 0), size)


def cell_shares(mask: torch.Tensor, size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """(freespace share, obstacle share) of each feature cell: [..., H, W] → two [..., h, w].

    The freespace share counts pixels == 1 (:func:`cell_fraction`), the obstacle share pixels
    == 0; an :data:`IGNORE` pixel counts for neither, so in a cell with ignored pixels the two
    add up to less than 1, and a cell of only ignored pixels weighs nothing in either class.
    In cells without ignored pixels the obstacle share is ``1 − freespace`` — computed so, as it
    always was, so a 0/1 mask gives the same floats as before (and a soft mask its complement).
    """
    free = cell_fraction(mask, size)
    ignored = mask == IGNORE
    obstacle = torch.where(_area_share(ignored, size) > 0, _area_share(mask == 0, size), 1.0 - free)
    return free, obstacle


def labelled_share(mask: torch.Tensor, size: tuple[int, int]) -> torch.Tensor | None:
    """Share of each feature cell with a label (not :data:`IGNORE`), or None where the mask has no
    ignored pixel at all (every cell fully labelled) — for code whose exact-label path must stay
    as it was (:func:`ncl.heads.cwt.fit_classifier`). Reads the mask on the host once."""
    ignored = mask == IGNORE
    return 1.0 - _area_share(ignored, size) if bool(ignored.any()) else None


def cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy over the pixels of ``target`` that are not :data:`IGNORE` (255), as
    ``F.cross_entropy(..., ignore_index=255)``; a target with no labelled pixel gives a zero loss
    (with a graph), not torch's NaN (0 / 0). With no 255 pixel it is ``F.cross_entropy`` exactly."""
    if target.numel() and not bool((target != IGNORE).any()):
        return logits.sum() * 0.0
    return F.cross_entropy(logits, target, ignore_index=IGNORE)


def support_cells(feat: torch.Tensor, frac: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Support cells as rows: features [B, K, C, h, w] and freespace shares [B, K, h, w] → cell features
    [B, K·h·w, C] (shot-major, then row-major) and their shares [B, K·h·w].

    The cell features are always a contiguous copy (for some shapes the reshape alone is a view
    with channels ``h·w`` apart), so products and norms over them see one memory layout, and
    give the same floats, whatever B and K."""
    b, k, c, h, w = feat.shape
    return feat.permute(0, 1, 3, 4, 2).reshape(b, k * h * w, c).contiguous(), frac.reshape(b, k * h * w)


def _sums(feat: torch.Tensor, weight: torch.Tensor, pool: str, grid: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Weighted feature sums [P, C] and masses [P] of one support frame ([C, h, w], [h, w])."""
    total = weight.sum()
    sums = [(feat * weight).sum((1, 2))]
    mass = [total]
    if pool == "local":
        nz = (weight > 0).nonzero()
        if len(nz) == 0:
            sums.append(feat.new_zeros(grid * grid, feat.shape[0]))
            mass.append(weight.new_zeros(grid * grid))
        else:
            (y0, x0), (y1, x1) = nz.min(0).values.tolist(), (nz.max(0).values + 1).tolist()
            f, w = feat[:, y0:y1, x0:x1], weight[y0:y1, x0:x1]
            # Bin averages scaled by the crop's bin area give bin sums (adaptive pooling
            # bins may overlap when the box is smaller than the grid; that is fine).
            area = (y1 - y0) * (x1 - x0) / (grid * grid)
            fs = F.adaptive_avg_pool2d((f * w).unsqueeze(0), grid)[0] * area
            ms = F.adaptive_avg_pool2d(w[None, None], grid)[0, 0] * area
            sums.append(fs.flatten(1).t())
            mass.append(ms.flatten())
    return torch.cat([sums[0][None], *sums[1:]]), torch.cat([mass[0][None], *mass[1:]])


def mask_pool(feat: torch.Tensor, weight: torch.Tensor, pool: str = "local", grid: int = 3) -> torch.Tensor:
    """Prototypes [B, P, C] from K shots: ``feat`` [B, K, C, h, w], ``weight`` [B, K, h, w] in [0, 1].

    Sums and masses are pooled over the K shots before dividing, so a 5-shot prototype is the
    masked average over all five frames, not an average of averages.
    """
    num_prototypes(pool, grid)
    if feat.dim() != 5 or weight.shape != feat.shape[:2] + feat.shape[3:]:
        raise ValueError(
            f"mask_pool needs feat [B, K, C, h, w] and weight [B, K, h, w]; "
            f"got {list(feat.shape)} and {list(weight.shape)}"
        )
    out = []
    for b in range(feat.shape[0]):
        parts = [_sums(feat[b, k], weight[b, k], pool, grid) for k in range(feat.shape[1])]
        s = torch.stack([p[0] for p in parts]).sum(0)
        m = torch.stack([p[1] for p in parts]).sum(0)
        protos = s / m.clamp(min=EPS)[:, None]
        # Empty bins fall back to the global prototype (itself zero if the polarity is absent).
        empty = (m <= EPS)[:, None]
        protos = torch.where(empty, protos[:1].expand_as(protos), protos)
        out.append(protos)
    return torch.stack(out)


def cosine_maps(query: torch.Tensor, protos: torch.Tensor) -> torch.Tensor:
    """Cosine similarity of every query pixel to every prototype: [B, C, h, w] × [B, P, C] → [B, P, h, w].

    A zero prototype gives a zero map (``F.normalize`` guards the division).
    """
    if query.shape[0] != protos.shape[0] or query.shape[1] != protos.shape[2]:
        raise ValueError(f"query {list(query.shape)} and prototypes {list(protos.shape)} disagree in batch or channels")
    q = F.normalize(query, dim=1, eps=EPS)
    p = F.normalize(protos, dim=2, eps=EPS)
    return torch.einsum("bchw,bpc->bphw", q, p)
