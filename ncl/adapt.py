"""Few-shot adaptation to a new building, exactly as the paper's protocol (Section IV-B).

Given K labelled support frames, the method's trainable modules (NCL: depth module +
decoder) are trained for ``epochs`` epochs with cross-entropy, AdamW (lr 6e-5, weight decay
0.01) and WarmUpPolyLR (power 0.9, 5 warm-up epochs); the RGB backbone and the fusion stay
frozen. Each epoch predicts every support frame from the head's summary of all K support
frames (:meth:`ncl.heads.FewShotHead.adaptation_loss`; BAM's leaves each frame out). The
result, :class:`Adapted`, holds the adapted copy of the model and its head's summary of the
support set (:meth:`ncl.heads.FewShotHead.summarise`), so predicting a query costs one
encoder pass and the head.

The frozen RGB backbone's support features are computed once, which is most of why
120 epochs take about a second on a CPU.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from envs.config import check_bounds
from ncl.heads import Support
from ncl.models import FewShotSegmenter
from ncl.prototypes import IGNORE


@dataclass(frozen=True)
class AdaptConfig:
    """Adaptation hyper-parameters (defaults: the paper's)."""

    epochs: int = field(default=120, metadata={"min": 0})
    lr: float = field(default=6e-5, metadata={"min": 0.0})
    weight_decay: float = field(default=0.01, metadata={"min": 0.0})
    warmup_epochs: int = field(default=5, metadata={"min": 0})
    power: float = field(default=0.9, metadata={"min": 0.0})

    def __post_init__(self):
        check_bounds(self)


class WarmUpPolyLR(torch.optim.lr_scheduler.LambdaLR):
    """DFormer's WarmUpPolyLR: linear warm-up over ``warmup`` steps, then polynomial decay.

    Step ``t`` (0-based) has factor t/warmup while t < warmup, else (1 − t/total)^power —
    the decay is measured over the whole run, as in DFormer/CMX. Stepped once per epoch here.
    """

    def __init__(self, optimizer, total: int, warmup: int = 5, power: float = 0.9):
        if total <= 0 or not 0 <= warmup <= total:
            raise ValueError(f"WarmUpPolyLR needs 0 <= warmup ({warmup}) <= total ({total}) and total > 0")
        self.total, self.warmup, self.power = total, warmup, power
        super().__init__(optimizer, self.factor)

    def factor(self, t: int) -> float:
        if t < self.warmup:
            return t / self.warmup
        return max(0.0, 1.0 - t / self.total) ** self.power


def to_tensors(rgb: np.ndarray, scan: np.ndarray, mask: np.ndarray | None = None, device=None):
    """uint8 [N, H, W, 3] images, [N, beams] scans, [N, H, W] masks → model tensors (on
    ``device``; the images are converted to float there, so only uint8 crosses the bus)."""
    r = torch.from_numpy(np.ascontiguousarray(rgb)).to(device).permute(0, 3, 1, 2).float().div_(255.0)
    s = torch.from_numpy(np.asarray(scan, dtype=np.float32)).to(device)
    m = None if mask is None else torch.from_numpy(np.asarray(mask, dtype=np.int64)).to(device)
    return r, s, m


def model_device(model: torch.nn.Module) -> torch.device:
    """The device a model's parameters live on (where its inputs must go)."""
    return next(model.parameters()).device


class Adapted:
    """A model adapted to one building: ``predict`` gives freespace masks, ``logits`` the raw logits.

    ``support`` is the head's summary of the K support frames (one support set), shared by
    every query batch; ``frames`` the support frames themselves (uint8 images [K, H, W, 3], scans
    [K, beams], masks [K, H, W]), which is what :func:`ncl.weights.save_adapted` stores beside the
    adapted weights so that the summary can be rebuilt.
    """

    def __init__(
        self,
        model: FewShotSegmenter,
        s_feat: torch.Tensor,
        s_mask: torch.Tensor,
        seconds: float,
        losses: list[float],
        frames: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ):
        self.frames = frames
        self.model = model.eval()
        with torch.no_grad():
            self.support: Support = model.head.summarise(s_feat.unsqueeze(0), s_mask.unsqueeze(0))
        self.seconds, self.losses = seconds, losses
        self._last_depth: tuple[bytes, torch.Tensor] | None = None  # (scan bytes, depth feature)

    @torch.no_grad()
    def logits(self, rgb: torch.Tensor, scan: torch.Tensor) -> torch.Tensor:
        encoder = self.model.encoder
        encoder.check_inputs(rgb, scan)
        q = encoder.fuse(encoder.rgb_features(rgb), scan, self._depth(scan))
        return self.model.head.logits(q, self.support.expand(q.shape[0]))

    def _depth(self, scan: torch.Tensor) -> torch.Tensor | None:
        """The depth feature of a single scan, reused while the same scan comes again.

        A rotating lidar completes a revolution at its own rate (5.5 Hz) while the env steps at
        10 Hz, so about every other step carries the previous step's scan; the depth module is a
        third of a frame's cost. Exact: the adapted model is frozen and a one-scan batch takes
        the same kernels each time, so a reused feature is the bytes it would compute again."""
        depth = self.model.encoder.depth
        if depth is None or scan.shape[0] != 1:
            return None
        # The parameters' in-place version counters join the key: were the adapted model
        # trained further or moved, its old feature would be stale (or on another device).
        key = (scan.detach().cpu().numpy().tobytes(), str(scan.device), tuple(p._version for p in depth.parameters()))
        if self._last_depth is None or self._last_depth[0] != key:
            self._last_depth = (key, depth(scan))
        return self._last_depth[1]

    @property
    def device(self) -> torch.device:
        """Where the adapted model runs (its inputs are moved there)."""
        return model_device(self.model)

    def probabilities(self, rgb: np.ndarray, scan: np.ndarray, batch: int = 64) -> np.ndarray:
        """float32 softmax probabilities [N, 2, H, W] (channel 0 obstacle, 1 freespace) for uint8 images
        [N, H, W, 3] and scans [N, beams]; :meth:`predict`'s class is the channel whose logit is larger."""
        out = []
        for i in range(0, len(rgb), batch):
            r, s, _ = to_tensors(rgb[i : i + batch], scan[i : i + batch], device=self.device)
            out.append(torch.softmax(self.logits(r, s), 1).cpu().numpy())
        return np.concatenate(out) if out else np.zeros((0, 2) + rgb.shape[1:3], np.float32)

    def predict(self, rgb: np.ndarray, scan: np.ndarray, batch: int = 64) -> np.ndarray:
        """uint8 0/1 freespace masks [N, H, W] for uint8 images [N, H, W, 3] and scans [N, beams]."""
        out = []
        for i in range(0, len(rgb), batch):
            r, s, _ = to_tensors(rgb[i : i + batch], scan[i : i + batch], device=self.device)
            lo = self.logits(r, s)
            out.append((lo[:, 1] > lo[:, 0]).to(torch.uint8).cpu().numpy())  # argmax over 2, ~50× faster on CPU
        return np.concatenate(out) if out else np.zeros((0,) + rgb.shape[1:3], np.uint8)


def adapt(
    model: FewShotSegmenter, rgb: np.ndarray, scan: np.ndarray, mask: np.ndarray, config: AdaptConfig = AdaptConfig()
) -> Adapted:
    """Adapt a copy of ``model`` to K support frames (uint8 [K, H, W, 3], [K, beams], [K, H, W]).

    Mask pixels are 1 (freespace), 0 (obstacle) or 255 (ignore: a hand-drawn label's uncertain
    pixels, :mod:`envs.annotation`), which the head's summary and losses count as neither class."""
    if len(rgb) == 0:
        raise ValueError("adaptation needs at least one support frame")
    if not (len(rgb) == len(scan) == len(mask)):
        raise ValueError(f"support sizes differ: {len(rgb)} images, {len(scan)} scans, {len(mask)} masks")
    r, s, m = to_tensors(rgb, scan, mask, device=model_device(model))
    model.check_inputs(r, s)
    if tuple(m.shape[1:]) != tuple(r.shape[2:]):
        raise ValueError(f"support masks {list(m.shape)} do not match images {list(r.shape)}")
    if not bool(((m == 0) | (m == 1) | (m == IGNORE)).all()):
        raise ValueError(f"support masks must hold 0 (obstacle), 1 (freespace) or {IGNORE} (ignore) only")
    start = time.perf_counter()
    net = copy.deepcopy(model)
    net.requires_grad_(False)
    params = [p for mod in net.trainable_modules() for p in mod.parameters()]
    for p in params:
        p.requires_grad_(True)
    with torch.no_grad():
        rgb_feat = net.rgb_features(r)  # frozen: computed once
    losses: list[float] = []
    if params and config.epochs > 0:
        opt = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay, foreach=True)
        sched = WarmUpPolyLR(opt, config.epochs, min(config.warmup_epochs, config.epochs), config.power)
        net.train()
        for _ in range(config.epochs):
            feat = net.fuse(rgb_feat, s)
            loss = net.adaptation_loss(feat, m)
            if loss is None:  # this method does not train on this support (BAM at 1-shot)
                break
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses.append(float(loss.detach()))
            if not math.isfinite(losses[-1]):
                raise ValueError(
                    f"adaptation loss became {losses[-1]} at epoch {len(losses)}; "
                    f"lr {config.lr} is too high for this model"
                )
    with torch.no_grad():
        feat = net.fuse(rgb_feat, s)
    frames = (np.asarray(rgb, np.uint8), np.asarray(scan, np.float32), np.asarray(mask, np.uint8))
    return Adapted(net, feat, m, time.perf_counter() - start, losses, frames)


def rebuild(model: FewShotSegmenter, rgb: np.ndarray, scan: np.ndarray, mask: np.ndarray) -> Adapted:
    """An :class:`Adapted` from an already adapted model and its support frames (no training)."""
    r, s, m = to_tensors(rgb, scan, mask, device=model_device(model))
    model.check_inputs(r, s)
    with torch.no_grad():
        feat = model.fuse(model.rgb_features(r), s)
    frames = (np.asarray(rgb, np.uint8), np.asarray(scan, np.float32), np.asarray(mask, np.uint8))
    return Adapted(model, feat, m, 0.0, [], frames)
