"""Few-shot segmentation heads on the fused RGB-D feature, one module per head (:mod:`ncl.heads.base` has
the interface and the :data:`HEADS` registry):

* ``prototype`` (:mod:`ncl.heads.prototype`) — the paper's: local mask-pooled prototypes, cosine maps q+/q−,
  light decoder; its p2p-only and GAP variants are options of its config.
* ``panet`` (:mod:`ncl.heads.panet`) — PANet: GAP prototypes, scaled cosine, PAR alignment loss.
* ``cwt`` (:mod:`ncl.heads.cwt`) — CWT: support-fitted linear classifier + classifier weight transformer.
* ``bam`` (:mod:`ncl.heads.bam`) — BAM: meta learner, base learner, Gram-distance ensemble, prior masks.
"""

from ncl.heads.bam import BAMConfig, BAMHead, BAMSupport
from ncl.heads.base import HEADS, FewShotHead, HeadConfig, Support, head_class, register_head
from ncl.heads.cwt import CWTConfig, CWTHead, CWTSupport
from ncl.heads.panet import PANetConfig, PANetHead
from ncl.heads.prototype import PrototypeConfig, PrototypeHead, PrototypeSupport

__all__ = [
    "HEADS",
    "FewShotHead",
    "HeadConfig",
    "Support",
    "head_class",
    "register_head",
    "PrototypeConfig",
    "PrototypeHead",
    "PrototypeSupport",
    "PANetConfig",
    "PANetHead",
    "CWTConfig",
    "CWTHead",
    "CWTSupport",
    "BAMConfig",
    "BAMHead",
    "BAMSupport",
]
