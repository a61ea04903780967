"""The CWT and BAM baselines, rebuilt on the shared fused RGB-D encoder.

Both plug into :class:`~ncl.models.FewShotSegmenter` through the same two hooks as NCL and
PANet: ``prototypes(support features, support masks) → (pos, neg)`` summarises the support
set once (so :class:`ncl.adapt.Adapted` caches it and a query costs one encoder pass), and
``head(query, pos, neg)`` predicts the query. ``pos`` is always the freespace side and
``neg`` the obstacle side; what the tensors hold depends on the method.

**CWT** — Lu et al., "Simpler is Better: Few-shot Semantic Segmentation with Classifier
Weight Transformer", ICCV 2021.

* :func:`fit_classifier` trains a per-episode two-class linear classifier (a 1×1 conv,
  weights [2, C] plus a bias) on the support features. It starts from the nearest-mean
  classifier of the masked-average prototypes and takes ``steps`` gradient steps of the
  support cross-entropy. The gradient of softmax cross-entropy of a linear model has a
  closed form, so the steps need no autograd: they run under ``torch.no_grad`` (as
  ``Adapted`` calls ``prototypes``) and stay differentiable during pretraining.
* :class:`ClassifierWeightTransformer` adapts those weights to each query image: the two
  classifier weight vectors are the attention queries, the query image's pixel features
  the keys and values (single head, as CWT), with a residual connection.
* Meta-trained: the transformer. During few-shot adaptation only the transformer is
  trained; the encoder stays frozen, as in CWT.

**BAM** — Lang et al., "Learning What Not to Segment: A New Perspective on Few-Shot
Segmentation", CVPR 2022.

* :class:`BaseLearner` — BAM's base learner segments the base classes. There are no base
  classes here, so it is a supervised freespace/obstacle head trained on the base domains
  during pretraining, and frozen afterwards (BAM freezes it in its meta-training stage).
* :class:`BAMMetaLearner` — sees the query feature, the masked-average support prototypes
  of both classes and two prior masks (:func:`prior_mask`: per query pixel, the max cosine
  similarity to the support's freespace pixels, and to its obstacle pixels).
* :class:`BAMEnsemble` — adjusts the meta prediction by the Gram-matrix distance between
  support and query features (:func:`gram_distance`, a scene-shift estimate), then merges
  the adjusted "not freespace" map with the base learner's obstacle map, as BAM merges its
  background map with the base learner's base-class map.
* The support summary for BAM must carry the support pixels (for the prior) and the
  per-shot feature maps (for the Gram matrices), not just prototypes, so
  :func:`pack_support` stores them in the ``[B, P, C + 1]`` tensors that the shared
  ``prototypes``/``head`` interface passes around (:func:`unpack_support` reads them).

Simplifications versus the papers are listed in each docstring; the main ones: one
feature level (the fused 1/4 feature) stands in for BAM's separate low-level (Gram) and
high-level (prior) backbone layers, BAM's ASPP/PPM pyramid and K-shot re-weighting layer
are dropped, and CWT's support classifier is initialised from prototypes and refined for a
few steps instead of trained from scratch for hundreds.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ncl.prototypes import EPS, mask_pool

# Largest similarity block (elements) :func:`prior_mask` materialises at once: a 5-shot
# support at 160×120 has 6000 cells, and a 64-frame predict batch × 1200 query cells ×
# 6000 would be ~1.8 GB of float32.
PRIOR_CHUNK = 1 << 24


# -- CWT -------------------------------------------------------------------------------
def _support_cells(feat: torch.Tensor, frac: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Support cells as rows: [B, K, C, h, w], [B, K, h, w] → features [B, K·h·w, C] and freespace share
    [B, K·h·w]."""
    b, k, c, h, w = feat.shape
    return feat.permute(0, 1, 3, 4, 2).reshape(b, k * h * w, c), frac.reshape(b, k * h * w)


def fit_classifier(feat: torch.Tensor, frac: torch.Tensor, steps: int = 10,
                   lr: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """CWT's support-trained linear classifier: (freespace, obstacle) weights, each [B, 1, C + 1].

    ``feat`` [B, K, C, h, w] are the support features, ``frac`` [B, K, h, w] the freespace
    share of each feature cell (:func:`ncl.prototypes.cell_fraction`). The last weight entry
    is the bias (features get a constant 1 appended), so the transformer adapts it too.

    Initialisation: the nearest-mean classifier of the masked-average prototypes p_c,
    w_c = [p_c, −|p_c|²/2] (argmax_c w_c·[f, 1] = argmin_c |f − p_c|²). CWT trains its
    classifier from scratch for ~100s of SGD iterations; starting at the prototype solution
    lets a handful of steps suffice inside every pretraining episode. Each step descends the
    mean soft-label cross-entropy over all support cells, whose gradient for a linear
    softmax model is exactly (P − Y)ᵀF / N. The step is ``lr`` / mean |[f, 1]|²: the
    Hessian's largest eigenvalue is at most mean |[f, 1]|² / 2 (two-class softmax curvature
    ≤ 1/2, and λ_max(mean xxᵀ) ≤ its trace), so any lr < 4 is stable whatever the feature
    scale.

    A class absent from the support (an empty mask) gets a zero prototype; the steps then
    only lower its score — finite, never NaN.
    """
    if feat.dim() != 5 or frac.shape != feat.shape[:2] + feat.shape[3:]:
        raise ValueError(f"fit_classifier needs feat [B, K, C, h, w] and frac [B, K, h, w]; "
                         f"got {list(feat.shape)} and {list(frac.shape)}")
    protos = torch.cat([mask_pool(feat, 1.0 - frac, "gap"), mask_pool(feat, frac, "gap")], 1)  # [B, 2, C]
    weights = torch.cat([protos, -0.5 * protos.pow(2).sum(-1, keepdim=True)], -1)  # [B, 2, C+1]
    cells, share = _support_cells(feat, frac)
    x = torch.cat([cells, torch.ones_like(cells[..., :1])], -1)  # [B, N, C+1]
    target = torch.stack([1.0 - share, share], -1)  # [B, N, 2], soft labels at cell boundaries
    step = lr / x.pow(2).sum(-1).mean(1).clamp(min=EPS)  # [B]
    n = x.shape[1]
    for _ in range(steps):
        prob = torch.softmax(torch.einsum("bnc,bkc->bnk", x, weights), -1)
        grad = torch.einsum("bnk,bnc->bkc", prob - target, x) / n
        weights = weights - step[:, None, None] * grad
    return weights[:, 1:], weights[:, :1]


def classify(weights: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
    """Apply per-episode 1×1-conv classifiers: weights [B, 2, C + 1] (last entry = bias), query
    [B, C, h, w] → logits [B, 2, h, w]."""
    c = query.shape[1]
    return torch.einsum("bkc,bchw->bkhw", weights[..., :c], query) + weights[..., c, None, None]


class ClassifierWeightTransformer(nn.Module):
    """CWT's classifier weight transformer: support-fitted weights [B, 2, C + 1] + query features [B, C, h, w]
    → query-adapted weights [B, 2, C + 1].

    One attention head (CWT uses a single head): the two weight vectors are the queries,
    the query image's pixel features the keys and values, and the attended value is added
    back to the weights (residual), so an untrained transformer leaves the support
    classifier nearly intact. Departures from CWT, both because our weights carry a bias
    entry and a feature-dependent scale that the classifier needs: the layer norm is applied
    to the attention inputs (pre-LN) instead of to the sum (CWT's post-LN would rescale the
    fitted classifier), and there is no dropout (adaptation trains on one to five frames).
    """

    def __init__(self, channels: int):
        super().__init__()
        d = channels + 1  # weight vectors carry the bias
        self.norm_w = nn.LayerNorm(d)
        self.norm_f = nn.LayerNorm(channels)
        self.q = nn.Linear(d, channels)
        self.k = nn.Linear(channels, channels)
        self.v = nn.Linear(channels, channels)
        self.out = nn.Linear(channels, d)
        self.scale = 1.0 / math.sqrt(channels)

    def forward(self, weights: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
        pixels = query.flatten(2).transpose(1, 2)  # [B, hw, C]
        q = self.q(self.norm_w(weights))
        keys = self.norm_f(pixels)
        attn = torch.softmax(torch.einsum("bkc,bnc->bkn", q, self.k(keys)) * self.scale, -1)
        return weights + self.out(torch.einsum("bkn,bnc->bkc", attn, self.v(keys)))


def cwt_logits(transformer: ClassifierWeightTransformer, query: torch.Tensor, free: torch.Tensor,
               obstacle: torch.Tensor) -> torch.Tensor:
    """Query logits [B, 2, h, w] (0 = obstacle, 1 = freespace) from the support classifier's weights
    (each [B, 1, C + 1], as :func:`fit_classifier` returns them), adapted to this query."""
    return classify(transformer(torch.cat([obstacle, free], 1), query), query)


# -- BAM -------------------------------------------------------------------------------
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
    if query.dim() != 4 or support.dim() != 5 or support.shape[0] != query.shape[0] \
            or support.shape[2:] != query.shape[1:]:
        raise ValueError(f"gram_distance needs query [B, C, h, w] and support [B, K, C, h, w]; "
                         f"got {list(query.shape)} and {list(support.shape)}")
    diff = gram_matrix(query).unsqueeze(1) - gram_matrix(support)  # [B, K, C, C]
    return (diff.flatten(2).norm(dim=-1) / query.shape[1]).mean(1)


def prior_mask(query: torch.Tensor, bank: torch.Tensor, weight: torch.Tensor,
               normalise: bool = True) -> torch.Tensor:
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
        raise ValueError(f"prior_mask needs query [B, C, h, w], bank [B, M, C], weight [B, M]; "
                         f"got {list(query.shape)}, {list(bank.shape)}, {list(weight.shape)}")
    q = F.normalize(query.flatten(2), dim=1, eps=EPS)  # [B, C, hw]
    s = F.normalize(bank, dim=2, eps=EPS)
    member = weight > 0
    best = query.new_full((b, h * w), -math.inf)
    step = max(1, PRIOR_CHUNK // max(1, b * h * w))
    for i in range(0, bank.shape[1], step):
        sim = torch.bmm(s[:, i:i + step], q).masked_fill(~member[:, i:i + step, None], -math.inf)
        best = torch.maximum(best, sim.amax(1))
    best = torch.where(torch.isfinite(best), best, torch.zeros_like(best))  # no member cell → 0
    if normalise:
        lo, hi = best.amin(1, keepdim=True), best.amax(1, keepdim=True)
        best = (best - lo) / (hi - lo + 1e-7)
    return best.view(b, 1, h, w)


def pack_support(feat: torch.Tensor, frac: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """BAM's support summary in the shared (pos, neg) form: each [B, 1 + K·h·w, C + 1].

    Row 0 is the class's masked-average prototype with its mask mass in the last column;
    rows 1.. are every support cell's feature with the class's share of that cell in the
    last column (the freespace share for ``pos``, the obstacle share for ``neg``). Both
    hold all cells, so the per-shot feature maps for the Gram matrices can be read back
    from either.
    """
    cells, share = _support_cells(feat, frac)
    out = []
    for wgt, cell_w in ((frac, share), (1.0 - frac, 1.0 - share)):
        proto = mask_pool(feat, wgt, "gap")  # [B, 1, C]
        mass = wgt.flatten(1).sum(1)[:, None, None]
        out.append(torch.cat([torch.cat([proto, mass], -1), torch.cat([cells, cell_w[..., None]], -1)], 1))
    return out[0], out[1]


def unpack_support(packed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Inverse of one half of :func:`pack_support`: prototype [B, 1, C], cells [B, M, C], cell weights [B, M]."""
    return packed[:, :1, :-1], packed[:, 1:, :-1], packed[:, 1:, -1]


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
        self.refine = nn.Sequential(nn.Conv2d(hidden, hidden, 3, padding=1), nn.GELU(),
                                    nn.Conv2d(hidden, hidden, 3, padding=1), nn.GELU())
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


def bam_forward(meta: BAMMetaLearner, base: BaseLearner, ensemble: BAMEnsemble, query: torch.Tensor,
                free: torch.Tensor, obstacle: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """BAM on one query batch at feature resolution: (final, meta, base), each [B, 2, h, w].

    ``free``/``obstacle`` are the two halves of :func:`pack_support`. The prior masks and
    ψ are computed without gradient: PFENet's prior is "training-free" by design (it comes
    from frozen high-level features), and ψ is an estimate of the scene shift that the
    encoder should not learn to shrink.
    """
    b, c, h, w = query.shape
    free_proto, cells, free_w = unpack_support(free)
    obstacle_proto, _, obstacle_w = unpack_support(obstacle)
    with torch.no_grad():
        q, s = query.detach(), cells.detach()
        priors = [prior_mask(q, s, free_w), prior_mask(q, s, obstacle_w)]
        shots = s.shape[1] // (h * w)
        support = s.reshape(b, shots, h, w, c).permute(0, 1, 4, 2, 3)
        distance = gram_distance(q, support)
    meta_logits = meta(query, free_proto, obstacle_proto, *priors)
    base_logits = base(query)
    return ensemble(meta_logits, base_logits, distance), meta_logits, base_logits
