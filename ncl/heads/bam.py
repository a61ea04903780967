"""BAM (Lang et al., "Learning What Not to Segment: A New Perspective on Few-Shot Segmentation", CVPR 2022)
on the shared fused RGB-D encoder.

* :class:`BaseLearner` — BAM's base learner segments the base classes. There are no base
  classes here, so it is a supervised freespace/obstacle head trained on the base domains
  during pretraining, and frozen afterwards (BAM freezes it in its meta-training stage).
* :class:`BAMMetaLearner` — sees the query feature, the masked-average support prototypes
  of both classes and two prior masks (:func:`prior_mask`: per query pixel, the max cosine
  similarity to the support's freespace cells, and to its obstacle cells).
* :class:`BAMEnsemble` — adjusts the meta prediction by the Gram-matrix distance between
  support and query features (:func:`gram_distance`, a scene-shift estimate), then merges
  the adjusted "not freespace" map with the base learner's obstacle map, as BAM merges its
  background map with the base learner's base-class map.
* The support summary (:class:`BAMSupport`) therefore carries the support cells (for the
  priors) and the per-shot feature maps (for the Gram matrices), not just prototypes.

Simplifications versus the paper, detailed in each docstring: one feature level (the fused
1/4 feature) stands in for BAM's separate low-level (Gram) and high-level (prior) backbone
layers, and BAM's ASPP/PPM pyramid and K-shot re-weighting layer are dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from ncl.heads.base import FewShotHead, HeadConfig, Support, register_head
from ncl.prototypes import EPS, cell_shares, cross_entropy, mask_pool, support_cells

# Largest similarity block (elements) :func:`prior_mask` materialises at once: a 5-shot
# support at 160×120 has 6000 cells, and a 64-frame predict batch × 1200 query cells ×
# 6000 would be ~1.8 GB of float32.
PRIOR_CHUNK = 1 << 24


@dataclass(frozen=True)
class BAMConfig(HeadConfig):
    """The width of BAM's meta and base learners."""

    hidden: int = field(default=32, metadata={"min": 4})


@dataclass(frozen=True, eq=False)
class BAMSupport(Support):
    """BAM's support summary: the masked-average prototypes ``free_proto``/``obstacle_proto`` [B, 1, C], every
    support cell ``cells`` [B, K·h·w, C] with its freespace share ``free_share`` [B, K·h·w], and the same
    cells as per-shot feature maps ``shots`` [B, K, C, h, w] (a view of ``cells``). ``obstacle_share``
    [B, K·h·w] is each cell's obstacle share (1 − ``free_share`` unless the mask had ignored pixels;
    None in a summary built without it means exactly that)."""

    free_proto: torch.Tensor
    obstacle_proto: torch.Tensor
    cells: torch.Tensor
    free_share: torch.Tensor
    shots: torch.Tensor
    obstacle_share: torch.Tensor | None = None


def summarise_support(feat: torch.Tensor, frac: torch.Tensor, obstacle: torch.Tensor | None = None) -> BAMSupport:
    """:class:`BAMSupport` of support features [B, K, C, h, w] with freespace shares [B, K, h, w] and
    obstacle shares (default 1 − ``frac``; less where the mask had ignored pixels,
    :func:`ncl.prototypes.cell_shares`)."""
    b, k, c, h, w = feat.shape
    if obstacle is None:
        obstacle = 1.0 - frac
    cells, share = support_cells(feat, frac)
    return BAMSupport(
        mask_pool(feat, frac, "gap"),
        mask_pool(feat, obstacle, "gap"),
        cells,
        share,
        cells.reshape(b, k, h, w, c).permute(0, 1, 4, 2, 3),
        obstacle.reshape(b, k * h * w),
    )


def gram_matrix(feat: torch.Tensor) -> torch.Tensor:
    """Normalised Gram matrix of feature maps: [..., C, h, w] → [..., C, C].

    Entry (i, j) is the cosine similarity of channels i and j over all pixels,
    ⟨f_i, f_j⟩ / (|f_i| |f_j|), as BAM's ``get_gram_matrix``: it captures which channels
    fire together (the "style" of an image) and is invariant to each channel's scale. An
    all-zero channel gives a zero row and column (the epsilon guards the division).
    """
    f = feat.flatten(-2)  # [..., C, N]
    norm = f.norm(dim=-1, keepdim=True)  # [..., C, 1]
    return (f @ f.transpose(-1, -2)) / (norm @ norm.transpose(-1, -2) + 1e-7)


def gram_distance(query: torch.Tensor, support: torch.Tensor) -> torch.Tensor:
    """BAM's scene-difference estimate ψ: query [B, C, h, w], support [B, K, C, h, w] (or [B, C, h, w]) → [B].

    ψ = |G_q − G_s|_F / |1|_F: the Frobenius norm of the difference of the normalised Gram
    matrices (:func:`gram_matrix`), divided by that of the all-ones C×C matrix (= C) as BAM
    does, so ψ is 0 for identical feature statistics and at most 2. With K shots the K
    distances are averaged (BAM's learned K-shot re-weighting is sized for a fixed K, and
    our protocol pretrains 1-shot and evaluates 1- and 5-shot).
    """
    if support.dim() == 4:
        support = support.unsqueeze(1)
    if (
        query.dim() != 4
        or support.dim() != 5
        or support.shape[0] != query.shape[0]
        or support.shape[2:] != query.shape[1:]
    ):
        raise ValueError(
            f"gram_distance needs query [B, C, h, w] and support [B, K, C, h, w]; "
            f"got {list(query.shape)} and {list(support.shape)}"
        )
    diff = gram_matrix(query).unsqueeze(1) - gram_matrix(support)  # [B, K, C, C]
    return (diff.flatten(2).norm(dim=-1) / query.shape[1]).mean(1)


def prior_mask(query: torch.Tensor, bank: torch.Tensor, weight: torch.Tensor, normalise: bool = True) -> torch.Tensor:
    """PFENet/BAM's training-free prior: query [B, C, h, w], support cells ``bank`` [B, M, C] with
    ``weight`` [B, M] → [B, 1, h, w].

    For each query pixel, the maximum cosine similarity to the support cells that belong to
    the class (``weight`` > 0: a cell partly covered by the class mask counts, as PFENet
    multiplies the features by the downsampled mask, which keeps a partial cell's direction).
    ``normalise`` then min-max scales each query's map to [0, 1], as PFENet/BAM. A class
    with no support cell at all gives a zero map, never NaN.
    """
    b, c, h, w = query.shape
    if bank.dim() != 3 or bank.shape[0] != b or bank.shape[2] != c or weight.shape != bank.shape[:2]:
        raise ValueError(
            f"prior_mask needs query [B, C, h, w], bank [B, M, C], weight [B, M]; "
            f"got {list(query.shape)}, {list(bank.shape)}, {list(weight.shape)}"
        )
    q = F.normalize(query.flatten(2), dim=1, eps=EPS)  # [B, C, hw]
    s = F.normalize(bank, dim=2, eps=EPS)
    member = weight > 0
    best = query.new_full((b, h * w), -math.inf)
    step = max(1, PRIOR_CHUNK // max(1, b * h * w))
    for i in range(0, bank.shape[1], step):
        sim = torch.bmm(s[:, i : i + step], q).masked_fill(~member[:, i : i + step, None], -math.inf)
        best = torch.maximum(best, sim.amax(1))
    best = torch.where(torch.isfinite(best), best, torch.zeros_like(best))  # no member cell → 0
    if normalise:
        lo, hi = best.amin(1, keepdim=True), best.amax(1, keepdim=True)
        best = (best - lo) / (hi - lo + 1e-7)
    return best.view(b, 1, h, w)


class BaseLearner(nn.Module):
    """BAM's base learner, here a supervised freespace/obstacle head: feature [B, C, h, w] → logits [B, 2, h, w].

    BAM's base learner is a PSPNet trained on the base classes, so it recognises what is
    *not* the novel target. Our two classes exist in every domain, so the base learner
    segments them directly; trained on the base domains during pretraining, it carries the
    base-domain prior the meta learner may lack. A small conv head (no PPM: feature maps are
    40×30) and norm-free, like the decoder.
    """

    def __init__(self, channels: int, hidden: int = 32):
        super().__init__()
        self.net = nn.Sequential(nn.Conv2d(channels, hidden, 3, padding=1), nn.GELU(), nn.Conv2d(hidden, 2, 1))

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.net(feat)


class BAMMetaLearner(nn.Module):
    """BAM's meta learner: query feature [B, C, h, w], prototypes [B, 1, C] ×2 and priors [B, 1, h, w] ×2
    → logits [B, 2, h, w].

    As BAM (after PFENet), the query feature is concatenated with the expanded support
    prototype and the prior mask, merged by a 1×1 conv and refined by a residual 3×3 block
    before a 1×1 classifier. Both classes get a prototype and a prior because here both
    are few-shot targets, where BAM has one foreground class. BAM's ASPP and multi-scale
    pyramid are left out: at 40×30 a 3×3 residual block already sees a large share of the
    image.
    """

    def __init__(self, channels: int, hidden: int = 32):
        super().__init__()
        self.merge = nn.Sequential(nn.Conv2d(3 * channels + 2, hidden, 1), nn.GELU())
        self.refine = nn.Sequential(
            nn.Conv2d(hidden, hidden, 3, padding=1), nn.GELU(), nn.Conv2d(hidden, hidden, 3, padding=1), nn.GELU()
        )
        self.cls = nn.Conv2d(hidden, 2, 1)

    def forward(self, query, free_proto, obstacle_proto, free_prior, obstacle_prior) -> torch.Tensor:
        h, w = query.shape[-2:]

        def spread(p):  # [B, 1, C] → [B, C, h, w]
            return p[:, 0, :, None, None].expand(-1, -1, h, w)

        x = self.merge(torch.cat([query, spread(free_proto), spread(obstacle_proto), free_prior, obstacle_prior], 1))
        return self.cls(x + self.refine(x))


class BAMEnsemble(nn.Module):
    """BAM's ensemble: meta and base logits [B, 2, h, w] and the Gram distance ψ [B] → final scores [B, 2, h, w].

    On softmax probabilities, as BAM: (1) each meta class map is adjusted with ψ by a 1×1
    conv over (map, ψ), initialised to pass the map through; (2) the adjusted "not freespace"
    (obstacle) map and the base learner's obstacle map are merged by a second 1×1 conv,
    initialised to the meta map — BAM merges its background map with the base learner's
    base-class map the same way, "learning what not to segment". The freespace channel is
    the adjusted meta map. BAM shares one adjustment conv between its two maps; here each
    class has its own, because with a shared one and the merge at its initial weight the
    gradient on ψ's coefficient cancels exactly between the two classes (softmax gradients
    sum to zero), so ψ could never start to matter. The base probabilities are detached:
    the base learner is frozen in BAM's meta stage and trained only by its own loss.
    """

    def __init__(self):
        super().__init__()
        self.adjust = nn.Conv2d(4, 2, 1, groups=2, bias=False)  # per class: (meta map, ψ) → map
        self.merge = nn.Conv2d(2, 1, 1, bias=False)  # (adjusted meta obstacle, base obstacle) → obstacle
        with torch.no_grad():
            self.adjust.weight.copy_(torch.tensor([1.0, 0.0]).view(1, 2, 1, 1).repeat(2, 1, 1, 1))
            self.merge.weight.copy_(torch.tensor([1.0, 0.0]).view(1, 2, 1, 1))

    def forward(self, meta: torch.Tensor, base: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
        pm, pb = meta.softmax(1), base.detach().softmax(1)
        d = distance.view(-1, 1, 1, 1).expand_as(pm[:, :1])
        adj = self.adjust(torch.cat([pm[:, :1], d, pm[:, 1:], d], 1))
        obstacle = self.merge(torch.cat([adj[:, :1], pb[:, :1]], 1))
        return torch.cat([obstacle, adj[:, 1:]], 1)


@register_head("bam")
class BAMHead(FewShotHead):
    """BAM: meta learner + base learner, merged by the Gram-distance ensemble."""

    config_class = BAMConfig

    def __init__(self, config: BAMConfig, channels: int, image_size: tuple[int, int]):
        super().__init__(config, channels, image_size)
        self.meta = BAMMetaLearner(channels, config.hidden)
        self.base = BaseLearner(channels, config.hidden)
        self.ensemble = BAMEnsemble()

    def summarise(self, support_feat: torch.Tensor, support_mask: torch.Tensor) -> BAMSupport:
        return summarise_support(support_feat, *cell_shares(support_mask, support_feat.shape[-2:]))

    def predict(self, query_feat: torch.Tensor, support: BAMSupport) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """BAM on one query batch at feature resolution: (final, meta, base), each [B, 2, h, w].

        The prior masks and ψ are computed without gradient: PFENet's prior is "training-free"
        by design (it comes from frozen high-level features), and ψ is an estimate of the scene
        shift that the encoder should not learn to shrink.
        """
        with torch.no_grad():
            q, cells = query_feat.detach(), support.cells.detach()
            obstacle = support.obstacle_share if support.obstacle_share is not None else 1.0 - support.free_share
            priors = [prior_mask(q, cells, support.free_share), prior_mask(q, cells, obstacle)]
            distance = gram_distance(q, support.shots.detach())
        meta = self.meta(query_feat, support.free_proto, support.obstacle_proto, *priors)
        base = self.base(query_feat)
        return self.ensemble(meta, base, distance), meta, base

    def logits(self, query_feat: torch.Tensor, support: BAMSupport) -> torch.Tensor:
        return self.upsample(self.predict(query_feat, support)[0])

    def loss(
        self, support_feat: torch.Tensor, support_mask: torch.Tensor, query_feat: torch.Tensor, query_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """BAM's losses: the final (ensembled) prediction, the meta learner's own prediction (BAM's
        auxiliary term, weight 1) and — while the base learner is being trained, i.e. in
        pretraining, where its parameters require grad — its supervised cross-entropy (each skipping
        ignored pixels, 255, of the query mask: in adaptation the queries are support frames). BAM
        trains the base learner in a first stage and freezes it; here both stages run in one
        pretraining, and adaptation (base frozen) drops the term, which would be a constant."""
        support = self.summarise(support_feat, support_mask).expand(query_feat.shape[0])
        final, meta, base = (self.upsample(x) for x in self.predict(query_feat, support))
        loss = cross_entropy(final, query_mask) + cross_entropy(meta, query_mask)
        if any(p.requires_grad for p in self.base.parameters()):
            loss = loss + cross_entropy(base, query_mask)
        return loss, final

    def adaptation_loss(self, feat: torch.Tensor, mask: torch.Tensor) -> torch.Tensor | None:
        """Leave-one-out: each support frame predicted from the other K − 1, and None at 1-shot.

        BAM's prior mask is the max cosine similarity to the support's own cells, so a frame
        predicting itself sees a prior equal to its label (and ψ = 0 at 1-shot): adaptation
        would teach the meta learner to trust a prior that is far noisier on real queries.
        Not adapting at 1-shot is BAM's own test-time protocol.
        """
        k = feat.shape[0]
        if k < 2:
            return None
        others = torch.tensor([[j for j in range(k) if j != i] for i in range(k)], device=feat.device)
        return self.loss(feat[others], mask[others], feat, mask)[0]
