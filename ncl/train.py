"""Episodic meta-training (pretraining) on the base domains.

There are no ImageNet or NYUDepth weights here, so every module — including the RGB
backbone and the fusion that adaptation later freezes — is trained on our own simulated
buildings. Each step samples ``batch`` episodes; an episode is ``shots`` support frames and
one query frame from the *same building* (as at test time), and the loss is the method's
episode loss (cross-entropy on the query; PANet adds PAR). Every frame is independently
flipped (image, masks and scan together — :func:`ncl.data.flip_frame`) and jittered in
brightness/contrast, because novel buildings differ in lighting and floor colour.

The result is saved with :func:`ncl.weights.save` (safetensors + provenance).
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from envs.config import ConfigError, check_bounds
from ncl.adapt import WarmUpPolyLR
from ncl.data import FrameArrays, flip_frame
from ncl.models import FewShotSegmenter, build_model


@dataclass(frozen=True)
class PretrainConfig:
    """Episodic pretraining hyper-parameters."""

    method: str = "ncl"
    steps: int = field(default=4000, metadata={"min": 1})  # the shipped weights' recipe
    batch: int = field(default=8, metadata={"min": 1})
    shots: int = field(default=1, metadata={"min": 1})
    lr: float = field(default=1e-3, metadata={"min": 0.0})
    weight_decay: float = field(default=0.01, metadata={"min": 0.0})
    warmup: int = field(default=100, metadata={"min": 0})
    flip: float = field(default=0.5, metadata={"min": 0.0, "max": 1.0})
    jitter: float = field(default=0.25, metadata={"min": 0.0, "max": 1.0})
    seed: int = field(default=0, metadata={"min": 0})
    log_every: int = field(default=100, metadata={"min": 1})

    def __post_init__(self):
        check_bounds(self)


class EpisodeSampler:
    """Draws training episodes (K support + 1 query from one building) with augmentation."""

    def __init__(self, data: FrameArrays, shots: int, flip: float, jitter: float, rng: np.random.Generator):
        self.data, self.shots, self.flip, self.jitter, self.rng = data, shots, flip, jitter, rng
        self.bearings = getattr(data, "beam_bearings", None)
        self.buildings = [b for b, idx in data.buildings.items() if len(idx) > shots]
        if not self.buildings:
            raise ConfigError(f"no building in {data.root} has more than {shots} frames; need shots + 1 per episode")

    def _frame(self, i: int):
        d = self.data
        rgb, scan, mask = d.rgb[i], d.scan[i], d.mask[i]
        if self.rng.random() < self.flip:
            rgb, scan, mask = flip_frame(rgb, scan, mask, bearings=self.bearings)
        rgb = rgb.astype(np.float32) / 255.0
        if self.jitter > 0:  # brightness × contrast jitter, per frame
            gain = 1.0 + self.rng.uniform(-self.jitter, self.jitter)
            mean = rgb.mean()
            rgb = np.clip((rgb - mean) * (1.0 + self.rng.uniform(-self.jitter, self.jitter)) + mean * gain, 0, 1)
        return rgb, scan, mask

    def sample(self, batch: int):
        """Tensors: s_rgb [B, K, 3, H, W], s_scan [B, K, beams], s_mask [B, K, H, W], q_* [B, ...]."""
        frames = []
        for b in self.rng.choice(self.buildings, size=batch):
            idx = self.rng.choice(self.data.buildings[int(b)], size=self.shots + 1, replace=False)
            frames.append([self._frame(int(i)) for i in idx])
        rgb = torch.from_numpy(np.stack([[f[0] for f in ep] for ep in frames])).permute(0, 1, 4, 2, 3).contiguous()
        scan = torch.from_numpy(np.stack([[f[1] for f in ep] for ep in frames]).astype(np.float32))
        mask = torch.from_numpy(np.stack([[f[2] for f in ep] for ep in frames]).astype(np.int64))
        k = self.shots
        return rgb[:, :k], scan[:, :k], mask[:, :k], rgb[:, k], scan[:, k], mask[:, k]


def _save_checkpoint(path: Path, state: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)  # a checkpoint under its final name is complete


def pretrain(
    data: FrameArrays,
    config: PretrainConfig = PretrainConfig(),
    log: Callable[[str], None] = print,
    checkpoint: str | Path | None = None,
    checkpoint_every: int = 250,
    **model_changes,
) -> tuple[FewShotSegmenter, dict]:
    """Meta-train a fresh model of ``config.method`` on ``data``; returns (model, figures).

    With ``checkpoint`` the run saves its whole state (model, optimiser, schedule, both random
    generators, the running figures) there every ``checkpoint_every`` steps and resumes from it
    when it exists, so an interrupted pretraining continues where it stopped and ends with the
    same weights as an uninterrupted one. The file is removed when the run completes.
    """
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    w, h = data.resolution
    bearings = getattr(data, "beam_bearings", None)  # a scan convention other than the full circle
    if bearings is not None:
        model_changes = {"beam_start_deg": bearings[0], "beam_step_deg": bearings[1], **model_changes}
    model = build_model(config.method, width=w, height=h, num_beams=data.scan.shape[1], **model_changes)
    sampler = EpisodeSampler(data, config.shots, config.flip, config.jitter, rng)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    sched = WarmUpPolyLR(opt, config.steps, min(config.warmup, config.steps), 0.9)
    history, window = [], []
    inter = union = None
    first, elapsed = 1, 0.0
    ckpt = Path(checkpoint) if checkpoint else None
    if ckpt is not None and ckpt.is_file():
        state = torch.load(ckpt, weights_only=True)
        if state["config"] != dataclasses.asdict(config):
            raise ConfigError(f"{ckpt} is a checkpoint of another pretraining configuration; delete it to start over")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"])
        rng.bit_generator.state = state["numpy_rng"]
        history, window, inter, union = state["history"], state["window"], state["inter"], state["union"]
        first, elapsed = state["step"] + 1, state["seconds"]
        log(f"resuming from {ckpt} at step {state['step']}")
    start = time.perf_counter() - elapsed
    for step in range(first, config.steps + 1):
        s_rgb, s_scan, s_mask, q_rgb, q_scan, q_mask = sampler.sample(config.batch)
        b, k = s_rgb.shape[:2]
        feat = model.features(torch.cat([s_rgb.flatten(0, 1), q_rgb]), torch.cat([s_scan.flatten(0, 1), q_scan]))
        s_feat, q_feat = feat[: b * k].unflatten(0, (b, k)), feat[b * k :]
        loss, logits = model.episode_loss(s_feat, s_mask, q_feat, q_mask)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        window.append(float(loss.detach()))
        with torch.no_grad():  # running training IoU of both classes
            pred = logits[:, 1] > logits[:, 0]
            truth = q_mask.bool()
            i = torch.stack([(~pred & ~truth).sum(), (pred & truth).sum()])
            u = torch.stack([(~pred | ~truth).sum(), (pred | truth).sum()])
            inter, union = (i, u) if inter is None else (inter + i, union + u)
        if step % config.log_every == 0 or step == config.steps:
            miou = float((inter.float() / union.clamp(min=1).float()).mean())
            entry = {
                "step": step,
                "loss": float(np.mean(window)),
                "train_miou": miou,
                "seconds": time.perf_counter() - start,
            }
            history.append(entry)
            log(
                f"step {step}/{config.steps} loss {entry['loss']:.4f} train mIoU {100 * miou:.2f} "
                f"({entry['seconds']:.0f} s)"
            )
            window, inter, union = [], None, None
        if ckpt is not None and (step % checkpoint_every == 0) and step < config.steps:
            state = {
                "config": dataclasses.asdict(config),
                "step": step,
                "seconds": time.perf_counter() - start,
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "scheduler": sched.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "numpy_rng": rng.bit_generator.state,
                "history": history,
                "window": window,
                "inter": inter,
                "union": union,
            }
            _save_checkpoint(ckpt, state)
    if ckpt is not None and ckpt.is_file():
        ckpt.unlink()
    figures = {
        "seconds": time.perf_counter() - start,
        "final_loss": history[-1]["loss"],
        "final_train_miou": history[-1]["train_miou"],
        "history": history,
    }
    return model.eval(), figures
