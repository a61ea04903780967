"""CWT (Lu et al., "Simpler is Better: Few-shot Semantic Segmentation with Classifier Weight Transformer",
ICCV 2021) on the shared fused RGB-D encoder.

* :func:`fit_classifier` trains a per-episode two-class linear classifier (a 1×1 conv,
  weights [2, C] plus a bias) on the support features. It starts from the nearest-mean
  classifier of the masked-average prototypes and takes ``inner_steps`` gradient steps of
  the support cross-entropy. The gradient of softmax cross-entropy of a linear model has a
  closed form, so the steps need no autograd: they run under ``torch.no_grad`` (as
  :class:`ncl.adapt.Adapted` summarises the support) and stay differentiable in pretraining.
* :class:`ClassifierWeightTransformer` adapts those weights to each query image: the two
  classifier weight vectors are the attention queries, the query image's pixel features
  the keys and values (single head, as CWT), with a residual connection.
* Meta-trained: the transformer. During few-shot adaptation only the transformer is
  trained; the encoder stays frozen, as in CWT.

Simplification: CWT trains its support classifier from scratch for hundreds of steps; here
it is initialised from prototypes and refined for a few.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import nn

from ncl.heads.base import FewShotHead, HeadConfig, Support, register_head
from ncl.prototypes import EPS, cell_shares, labelled_share, mask_pool, support_cells


@dataclass(frozen=True)
class CWTConfig(HeadConfig):
    """The support classifier's fit: gradient steps per episode and the normalised step size (< 4 is stable,
    :func:`fit_classifier`)."""

    inner_steps: int = field(default=10, metadata={"min": 0})
    inner_lr: float = field(default=1.0, metadata={"min": 0.0, "max": 4.0})


@dataclass(frozen=True, eq=False)
class CWTSupport(Support):
    """The support-fitted classifier: weights [B, 2, C + 1] (row 0 obstacle, row 1 freespace; last entry
    the bias)."""

    weights: torch.Tensor


def fit_classifier(
    feat: torch.Tensor,
    frac: torch.Tensor,
    steps: int = 10,
    lr: float = 1.0,
    obstacle: torch.Tensor | None = None,
    labelled: torch.Tensor | None = None,
) -> torch.Tensor:
    """CWT's support-trained linear classifier: weights [B, 2, C + 1] (obstacle, freespace).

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

    Ignored support pixels (255, :func:`ncl.prototypes.cell_shares`): ``obstacle`` [B, K, h, w] is
    then each cell's obstacle share and ``labelled`` its labelled share (freespace + obstacle
    pixels). The prototypes pool the two shares, and each cell enters the cross-entropy with
    weight ``labelled`` and soft label (obstacle, frac) / labelled: the loss is the mean over the
    labelled pixels, the gradient Σ (labelled·P − [obstacle, frac])ᵀ[f, 1] / Σ labelled, and the
    step ``lr`` over the labelled-weighted mean |[f, 1]|² (the same curvature bound). A cell of
    only ignored pixels has no say at all, and an all-ignored support leaves the initial
    (zero) classifier as it is. Without ``labelled`` (every pixel labelled, ``obstacle`` = 1 −
    ``frac``) the fit runs unweighted, exactly as it did before ignored pixels existed.
    """
    if feat.dim() != 5 or frac.shape != feat.shape[:2] + feat.shape[3:]:
        raise ValueError(
            f"fit_classifier needs feat [B, K, C, h, w] and frac [B, K, h, w]; "
            f"got {list(feat.shape)} and {list(frac.shape)}"
        )
    if labelled is None:
        obstacle = 1.0 - frac
    elif obstacle is None or obstacle.shape != frac.shape or labelled.shape != frac.shape:
        raise ValueError("fit_classifier with labelled shares needs obstacle and labelled shaped like frac")
    protos = torch.cat([mask_pool(feat, obstacle, "gap"), mask_pool(feat, frac, "gap")], 1)  # [B, 2, C]
    weights = torch.cat([protos, -0.5 * protos.pow(2).sum(-1, keepdim=True)], -1)  # [B, 2, C+1]
    cells, share = support_cells(feat, frac)
    x = torch.cat([cells, torch.ones_like(cells[..., :1])], -1)  # [B, N, C+1]
    if labelled is None:
        target = torch.stack([1.0 - share, share], -1)  # [B, N, 2], soft labels at cell boundaries
        step = lr / x.pow(2).sum(-1).mean(1).clamp(min=EPS)  # [B]
        n = x.shape[1]
        for _ in range(steps):
            prob = torch.softmax(torch.einsum("bnc,bkc->bnk", x, weights), -1)
            grad = torch.einsum("bnk,bnc->bkc", prob - target, x) / n
            weights = weights - step[:, None, None] * grad
        return weights
    b = feat.shape[0]
    w = labelled.reshape(b, -1)  # [B, N]
    target = torch.stack([obstacle.reshape(b, -1), share], -1)  # [B, N, 2] = w × the soft label
    total = w.sum(1).clamp(min=EPS)  # [B]
    step = lr / ((x.pow(2).sum(-1) * w).sum(1) / total).clamp(min=EPS)
    for _ in range(steps):
        prob = torch.softmax(torch.einsum("bnc,bkc->bnk", x, weights), -1)
        grad = torch.einsum("bnk,bnc->bkc", prob * w[..., None] - target, x) / total[:, None, None]
        weights = weights - step[:, None, None] * grad
    return weights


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


@register_head("cwt")
class CWTHead(FewShotHead):
    """CWT: the support-fitted classifier (:func:`fit_classifier`), adapted to each query by the
    :class:`ClassifierWeightTransformer`, applied to the query features."""

    config_class = CWTConfig

    def __init__(self, config: CWTConfig, channels: int, image_size: tuple[int, int]):
        super().__init__(config, channels, image_size)
        self.transformer = ClassifierWeightTransformer(channels)

    def summarise(self, support_feat: torch.Tensor, support_mask: torch.Tensor) -> CWTSupport:
        size = support_feat.shape[-2:]
        frac, obstacle = cell_shares(support_mask, size)
        labelled = labelled_share(support_mask, size)  # None for a 0/1 mask: the unweighted fit
        c = self.config
        return CWTSupport(fit_classifier(support_feat, frac, c.inner_steps, c.inner_lr, obstacle, labelled))

    def logits(self, query_feat: torch.Tensor, support: CWTSupport) -> torch.Tensor:
        return self.upsample(classify(self.transformer(support.weights, query_feat), query_feat))
