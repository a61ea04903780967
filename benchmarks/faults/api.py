"""Each Python-API fault of issue 17 tried: what it raises now (type and first line), as Markdown rows.

    .venv/bin/python benchmarks/faults/api.py

The table in docs/results/faults.md came from this script; each fault also has a test.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import safetensors
import torch
from safetensors.torch import load_file, save_file

import ncl_nav
from ncl.weights import load, shipped_path
from ncl_nav.nav.perception.learned import LearnedPerception
from ncl_nav.rl.policy import load_policy

POLICY = Path(ncl_nav.__file__).parent / "policies" / "oracle-mask.safetensors"


def make(**kwargs):
    return gym.make("NCLIndoorNav-v0", config="fast", **kwargs)


def trial(rows: list, label: str, fn) -> None:
    """Run ``fn``; record what it raised (warnings count as errors) or that it did not."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            result = fn()
        rows.append((label, "no error", repr(result)[:80]))
    except Exception as e:  # noqa: BLE001 - what it raises is the figure
        rows.append((label, type(e).__name__, str(e).splitlines()[0][:170] if str(e) else ""))


def nan_all(tensors: dict) -> dict:
    return {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v for k, v in tensors.items()}


def drop_first(tensors: dict) -> dict:
    return dict(list(tensors.items())[1:])


def grow_first_matrix(tensors: dict) -> dict:
    k = next(k for k, v in tensors.items() if v.dim() == 2)
    return {**tensors, k: torch.zeros(tensors[k].shape[0] + 1, tensors[k].shape[1])}


def edited_copy(src: Path, dst: Path, edit_tensors=None, edit_meta=None) -> Path:
    """``src`` (a safetensors file) written to ``dst`` with its tensors and/or metadata edited."""
    with safetensors.safe_open(src, "pt") as f:
        meta = dict(f.metadata() or {})
    tensors = load_file(src)
    if edit_tensors:
        tensors = edit_tensors(tensors)
    if edit_meta:
        edit_meta(meta)
    save_file(tensors, dst, metadata=meta)
    if src.with_suffix(".json").exists():
        shutil.copy(src.with_suffix(".json"), dst.with_suffix(".json"))
    return dst


def unknown_config_field(meta: dict) -> None:
    for k, v in meta.items():
        try:
            config = json.loads(v)
        except ValueError:
            continue
        if isinstance(config, dict) and ("perception" in config or "shield" in config):
            meta[k] = json.dumps({**config, "warp_drive": True})
            return


def first_action(path: Path):
    policy = load_policy(str(path))
    env = make(sensors=policy.config.sensors)
    obs, _ = env.reset(seed=0)
    return policy.act(obs, env.observation_space, env.action_space)


def step_after_termination():
    env = make(terminate_on_collision=True, shield="none")
    env.reset(seed=0)
    for _ in range(400):
        *_, terminated, _, _ = env.step(np.array([1.0, 0.0], np.float32))
        if terminated:
            return env.step(np.array([1.0, 0.0], np.float32))
    return "never terminated"


def main() -> None:
    rows: list = []
    t = lambda label, fn: trial(rows, label, fn)  # noqa: E731
    t("success_radius=nan", lambda: make(success_radius=float("nan")))
    t("shield_horizon=nan", lambda: make(shield_horizon=float("nan")))
    t("episodes_per_building=1.5", lambda: make(episodes_per_building=1.5))
    t("max_episode_steps=inf", lambda: make(max_episode_steps=float("inf")))
    t("resolution=(80, 60, 3)", lambda: make(resolution=(80, 60, 3)))
    t("mask_size=(0, 0)", lambda: make(mask_size=(0, 0)))
    t("scan_bins=0", lambda: make(scan_bins=0))
    t("config=5", lambda: gym.make("NCLIndoorNav-v0", config=5))
    env = make()
    env.reset(seed=0)
    t('reset(options="garbage")', lambda: env.reset(options="garbage"))
    t('reset(options={"domain": None})', lambda: env.reset(options={"domain": None}))
    t("complex action", lambda: env.step(np.array([0.5 + 1j, 0.0])))
    t("NaN action", lambda: env.step(np.array([np.nan, 0.0], np.float32)))
    t("step after termination", step_after_termination)
    env.close()
    t("step after close", lambda: env.step(np.zeros(2, np.float32)))
    tmp = Path(tempfile.mkdtemp())
    bad = tmp / "bad.toml"
    bad.write_bytes(b'name = "x\xff\xfe"\nextends = "office"\n')
    t("domain file with bad UTF-8", lambda: make(domains=str(bad)))

    ncl = Path(shipped_path("ncl"))
    t("segmenter weights all NaN", lambda: load(str(edited_copy(ncl, tmp / "nan.safetensors", nan_all))))
    t("segmenter weights: a tensor missing", lambda: load(str(edited_copy(ncl, tmp / "miss.safetensors", drop_first))))
    t(
        "segmenter weights: a wrong shape",
        lambda: load(str(edited_copy(ncl, tmp / "shape.safetensors", grow_first_matrix))),
    )
    t(
        'LearnedPerception("ncl", weights=<vision file>)',
        lambda: LearnedPerception("ncl", weights=str(shipped_path("vision"))),
    )
    t(
        "policy: unknown config field",
        lambda: load_policy(str(edited_copy(POLICY, tmp / "p-unknown.safetensors", edit_meta=unknown_config_field))),
    )
    t("policy: a tensor missing", lambda: load_policy(str(edited_copy(POLICY, tmp / "p-miss.safetensors", drop_first))))
    t(
        "policy: a wrong shape (first act)",
        lambda: first_action(edited_copy(POLICY, tmp / "p-shape.safetensors", grow_first_matrix)),
    )
    t("policy: NaN weights", lambda: load_policy(str(edited_copy(POLICY, tmp / "p-nan.safetensors", nan_all))))
    for label, raised, message in rows:
        print(f"| {label} | {raised} | {message} |")


if __name__ == "__main__":
    main()
