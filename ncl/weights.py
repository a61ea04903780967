"""Saving and loading model weights: safetensors (no pickle) + a provenance JSON beside them.

A weights file carries its own architecture: the :class:`~ncl.models.ModelConfig` is stored
as JSON in the safetensors metadata, so ``load("ncl/weights/ncl.safetensors")`` rebuilds the
exact model. The provenance file (``<name>.json``) records the command, seed, data, date and
figures that produced the weights. Shipped weights live in ``ncl/weights/`` and are found
by method name (``load("ncl")``).

The state dict is the model's: ``encoder.*`` and ``head.*``. The shipped files predate that
split and name the modules at the top level (``rgb.*``, ``decoder.*``, ...); :func:`load`
renames them (:data:`FLAT_KEYS`), so they load unchanged.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from envs.config import ConfigError
from ncl.models import FewShotSegmenter, ModelConfig

SHIPPED = Path(__file__).parent / "weights"

# Top-level module names of the flat state-dict layout → their place in the encoder/head model.
FLAT_KEYS = {
    "rgb": "encoder.rgb",
    "depth": "encoder.depth",
    "fusion": "encoder.fusion",
    "decoder": "head.decoder",
    "transformer": "head.transformer",
    "meta": "head.meta",
    "base": "head.base",
    "ensemble": "head.ensemble",
}


def shipped_path(method: str) -> Path:
    """Where the shipped weights of ``method`` live."""
    return SHIPPED / f"{method}.safetensors"


def save(model: FewShotSegmenter, path: str | Path, provenance: dict | None = None) -> Path:
    """Write ``path`` (.safetensors) and, if given, ``provenance`` as ``path`` with .json."""
    path = Path(path)
    if path.suffix != ".safetensors":
        raise ConfigError(f"weights path {path} must end in .safetensors")
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    save_file(tensors, str(path), metadata={"config": json.dumps(model.config.to_dict()), "format": "ncl-nav/1"})
    if provenance is not None:
        path.with_suffix(".json").write_text(json.dumps(provenance, indent=2) + "\n")
    return path


def save_adapted(adapted, path: str | Path, provenance: dict | None = None) -> Path:
    """Write an adapted model (:class:`ncl.adapt.Adapted`) with its support frames: the model's
    tensors as :func:`save` writes them plus ``support.rgb``, ``support.scan`` and ``support.mask``,
    so :func:`load_adapted` rebuilds the exact segmenter. A few support frames at the model's
    resolution add a few hundred kB."""
    if adapted.frames is None:
        raise ValueError("this Adapted has no support frames to store; build it with ncl.adapt.adapt")
    path = Path(path)
    if path.suffix != ".safetensors":
        raise ConfigError(f"adapted weights path {path} must end in .safetensors")
    path.parent.mkdir(parents=True, exist_ok=True)
    rgb, scan, mask = adapted.frames
    tensors = {k: v.detach().contiguous().clone() for k, v in adapted.model.state_dict().items()}
    tensors.update(
        {
            "support.rgb": torch.from_numpy(np.ascontiguousarray(rgb)),
            "support.scan": torch.from_numpy(np.ascontiguousarray(scan)),
            "support.mask": torch.from_numpy(np.ascontiguousarray(mask)),
        }
    )
    meta = {"config": json.dumps(adapted.model.config.to_dict()), "format": "ncl-nav/1", "kind": "adapted"}
    tmp = path.with_name(f".{path.name}.tmp")
    save_file(tensors, str(tmp), metadata=meta)
    os.replace(tmp, path)
    if provenance is not None:
        path.with_suffix(".json").write_text(json.dumps(provenance, indent=2) + "\n")
    return path


def _read(path: Path) -> tuple[dict, dict]:
    """(metadata, tensors) of a safetensors file; a one-line error if it is not one, or if a
    tensor holds NaN or infinities (a diverged run: such a model calls everything an obstacle)."""
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise ConfigError(f"{path} is not a valid safetensors weights file ({exc})") from None
    check_finite(tensors, path)
    return meta, tensors


def check_finite(tensors: dict[str, torch.Tensor], path: str | Path) -> None:
    """A :class:`~envs.config.ConfigError` naming the first tensor of ``tensors`` (read from
    ``path``) that holds NaN or an infinity, and how many such tensors there are."""
    bad = [k for k, v in tensors.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        more = f" (and {len(bad) - 1} more tensors)" if len(bad) > 1 else ""
        raise ConfigError(f"{path}: tensor {bad[0]!r}{more} holds NaN or infinite values; retrain or restore the file")


def _model_config(meta: dict, path: Path) -> ModelConfig:
    """The :class:`~ncl.models.ModelConfig` stored in a weights file's metadata."""
    try:
        return ModelConfig.from_dict(json.loads(meta["config"]))
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: its model config is not valid JSON ({exc})") from None
    except ConfigError as exc:
        raise ConfigError(f"{path}: bad model config: {exc}") from None


def load_adapted(path: str | Path):
    """The :class:`ncl.adapt.Adapted` segmenter stored by :func:`save_adapted`."""
    from ncl.adapt import rebuild

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"adapted weights file {path} does not exist")
    meta, tensors = _read(path)
    if meta.get("kind") != "adapted" or "config" not in meta:
        raise ConfigError(f"{path} holds no adapted model; write one with `ncl-nav fss adapt`")
    support = {k.removeprefix("support."): tensors.pop(k) for k in [k for k in tensors if k.startswith("support.")]}
    if set(support) != {"rgb", "scan", "mask"}:
        raise ConfigError(f"{path} lacks its support frames (has {sorted(support)})")
    model = FewShotSegmenter.from_config(_model_config(meta, path))
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as exc:
        raise ConfigError(f"{path} does not match its config: {str(exc).splitlines()[-1].strip()}") from None
    model.eval()
    return rebuild(model, support["rgb"].numpy(), support["scan"].numpy(), support["mask"].numpy())


def resolve(name_or_path: str | Path) -> Path:
    """A method name with shipped weights, or a path to a .safetensors file."""
    p = Path(name_or_path)
    if p.suffix == ".safetensors" or p.is_file():  # (a bare "ncl" must not match the ncl/ package dir)
        if not p.is_file():
            raise FileNotFoundError(f"weights file {p} does not exist")
        return p
    shipped = shipped_path(str(name_or_path))
    if shipped.is_file():
        return shipped
    have = sorted(q.stem for q in SHIPPED.glob("*.safetensors"))
    raise FileNotFoundError(
        f"no weights named {str(name_or_path)!r}; shipped: {', '.join(have) or 'none'}, "
        "or pass a path to a .safetensors file"
    )


def load(name_or_path: str | Path) -> FewShotSegmenter:
    """The model stored in a weights file (or the shipped weights of a method), in eval mode."""
    path = resolve(name_or_path)
    meta, tensors = _read(path)
    if "config" not in meta:
        raise ConfigError(f"{path} has no model config in its metadata; it was not written by ncl.weights.save")
    model = FewShotSegmenter.from_config(_model_config(meta, path))
    tensors = nest_flat_keys(tensors)
    try:
        missing, unexpected = model.load_state_dict(tensors, strict=False)
    except RuntimeError as exc:  # tensor shapes disagree with the stored config
        raise ConfigError(f"{path} does not match its config: {str(exc).splitlines()[-1].strip()}") from None
    if missing or unexpected:
        raise ConfigError(f"{path} does not match its config: missing {missing[:3]}, unexpected {unexpected[:3]}")
    return model.eval()


def nest_flat_keys(tensors: dict) -> dict:
    """``tensors`` with the keys of the flat layout (:data:`FLAT_KEYS`) renamed; other keys unchanged."""
    out = {}
    for key, value in tensors.items():
        top, dot, rest = key.partition(".")
        out[f"{FLAT_KEYS[top]}{dot}{rest}" if top in FLAT_KEYS else key] = value
    return out


def provenance(name_or_path: str | Path) -> dict:
    """The provenance record beside a weights file ({} if there is none)."""
    p = resolve(name_or_path).with_suffix(".json")
    return json.loads(p.read_text()) if p.is_file() else {}
