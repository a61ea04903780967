"""PANet (Wang et al., "PANet: Few-Shot Image Semantic Segmentation with Prototype Alignment", ICCV 2019).

One global-average prototype per class, logits = ``scale`` × cosine similarity (PANet's
20), no learned head at all, and the prototype alignment regularisation (PAR) in the
episode loss: the query's predicted mask, used as a support, must segment the support
frames back.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from ncl.heads.base import FewShotHead, HeadConfig, register_head
from ncl.heads.prototype import PrototypeSupport, pool_prototypes
from ncl.prototypes import cosine_maps, cross_entropy


@dataclass(frozen=True)
class PANetConfig(HeadConfig):
    """PANet's cosine temperature and the weight of its alignment (PAR) loss (0 turns PAR off)."""

    scale: float = 20.0
    par_weight: float = field(default=1.0, metadata={"min": 0.0})


@register_head("panet")
class PANetHead(FewShotHead):
    """Nearest prototype by scaled cosine: GAP prototypes [B, 1, C] of each class, no parameters."""

    config_class = PANetConfig

    def summarise(self, support_feat: torch.Tensor, support_mask: torch.Tensor) -> PrototypeSupport:
        return pool_prototypes(support_feat, support_mask, "gap")

    def logits(self, query_feat: torch.Tensor, support: PrototypeSupport) -> torch.Tensor:
        maps = torch.cat([cosine_maps(query_feat, support.neg), cosine_maps(query_feat, support.pos)], 1)
        return self.upsample(maps * self.config.scale)

    def loss(
        self, support_feat: torch.Tensor, support_mask: torch.Tensor, query_feat: torch.Tensor, query_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Query cross-entropy + ``par_weight`` × PAR: prototypes of the query under its own predicted
        (hard, as PANet) mask predict every support frame of its episode (ignored support pixels,
        255, are skipped there too)."""
        loss, logits = super().loss(support_feat, support_mask, query_feat, query_mask)
        if self.config.par_weight > 0:
            b, k = query_feat.shape[0], support_feat.shape[1]
            support_feat = support_feat.expand(b, *support_feat.shape[1:])
            support_mask = support_mask.expand(b, *support_mask.shape[1:])
            pred = logits.argmax(1).unsqueeze(1).float()
            back = self.summarise(query_feat.unsqueeze(1), pred)
            back = PrototypeSupport(back.pos.repeat_interleave(k, 0), back.neg.repeat_interleave(k, 0))
            back_logits = self.logits(support_feat.flatten(0, 1), back)
            loss = loss + self.config.par_weight * cross_entropy(back_logits, support_mask.flatten(0, 1))
        return loss, logits
