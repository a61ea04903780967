"""PyTorch access to ncl-nav datasets: (rgb, scan, mask, labels) per frame.

Reads the shards written by ``ncl-nav dataset generate`` (format in :mod:`envs.shards`).
Frames can be filtered by domain and by shard (one shard = one building), which the
few-shot protocol needs (support and queries from one building). Shards are decompressed lazily and kept in a small LRU
cache, or all at once with ``preload=True`` for small sets.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from envs.config import ConfigError
from envs.shards import load_manifest, read_shard

_ARRAYS = ("rgb", "scan", "labels", "freespace")


class FrameDataset(Dataset):
    """Frames of one dataset directory as tensors.

    Each item is a dict: ``rgb`` float32 3×H×W in [0, 1], ``scan`` float32 [beams] in
    metres, ``mask`` int64 H×W (1 = freespace), ``labels`` int64 H×W class ids, the
    frame's ``domain`` and its ``shard`` (the manifest's shard index: one building each).

    ``domains`` (names, or one comma-separated string) and ``shards`` (shard indices)
    select frames; an unknown name or index is an error listing what the dataset holds.
    """

    def __init__(
        self,
        root: str | Path,
        domains: Iterable[str] | str | None = None,
        shards: Iterable[int] | None = None,
        preload: bool = False,
        cache_shards: int = 4,
    ):
        self.root = Path(root)
        self.manifest = load_manifest(self.root)
        all_shards = self.manifest["shards"]
        if isinstance(domains, str):
            domains = [d.strip() for d in domains.split(",") if d.strip()]
        wanted = set(domains) if domains is not None else None
        available = sorted({s["domain"] for s in all_shards})
        if wanted is not None and not wanted <= set(available):
            raise ConfigError(
                f"domains {sorted(wanted - set(available))} are not in {root}; it holds {', '.join(available)}"
            )
        self.shards = [s for s in all_shards if wanted is None or s["domain"] in wanted]
        if shards is not None:
            keep = set(shards)
            unknown = keep - {s["index"] for s in all_shards}
            if unknown:
                raise ConfigError(f"shards {sorted(unknown)} are not in {root}; it holds 0..{len(all_shards) - 1}")
            self.shards = [s for s in self.shards if s["index"] in keep]
        self.index = [(k, i) for k, s in enumerate(self.shards) for i in range(s["count"])]
        self._cache: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()
        self._cache_size = len(self.shards) if preload else max(1, cache_shards)
        if preload:
            for k in range(len(self.shards)):
                self._shard(k)

    @property
    def num_beams(self) -> int:
        return int(self.manifest["config"]["lidar"]["num_beams"])

    def __len__(self) -> int:
        return len(self.index)

    def _shard(self, k: int) -> dict[str, np.ndarray]:
        if k in self._cache:
            self._cache.move_to_end(k)
            return self._cache[k]
        arrays, _ = read_shard(self.root / self.shards[k]["file"], _ARRAYS)
        self._cache[k] = arrays
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return arrays

    def __getitem__(self, idx: int) -> dict:
        if not -len(self) <= idx < len(self):
            raise IndexError(f"frame {idx} out of range for {len(self)} frames")
        k, i = self.index[idx]
        a = self._shard(k)
        return {
            "rgb": torch.from_numpy(a["rgb"][i]).permute(2, 0, 1).float().div_(255.0),
            "scan": torch.from_numpy(a["scan"][i].astype(np.float32)),
            "mask": torch.from_numpy(a["freespace"][i].astype(np.int64)),
            "labels": torch.from_numpy(a["labels"][i].astype(np.int64)),
            "domain": self.shards[k]["domain"],
            "shard": int(self.shards[k]["index"]),
        }


def mirror_scan(scan: np.ndarray | torch.Tensor, bearings: tuple[float, float] | None = None):
    """The scan of the mirrored scene: beam ``i`` (angle 2πi/N, CCW from forward) becomes beam
    ``-i mod N``, so a horizontally flipped image stays registered with its scan. For another
    beam convention (``bearings`` = (start, step) degrees) each beam takes the beam nearest its
    mirrored bearing.

    (The authors' code flips the image but not the scan, which teaches the depth module a
    registration that is wrong half the time.)
    """
    n = scan.shape[-1]
    if bearings is None:
        idx = (-np.arange(n)) % n
    else:
        start, step = bearings
        step = step or 360.0 / n
        idx = np.rint((-(start + np.arange(n) * step) - start) / step).astype(np.int64)
        # a full circle wraps; a partial scan's edge beams take the nearest beam inside it
        idx = idx % n if abs(abs(step) * n - 360.0) < 1e-6 else np.clip(idx, 0, n - 1)
    if isinstance(scan, torch.Tensor):
        return scan[..., torch.from_numpy(idx).to(scan.device)]
    return scan[..., idx]


def flip_frame(rgb, scan, *masks, bearings: tuple[float, float] | None = None):
    """Horizontal flip of an image ([.., H, W, 3] numpy or [.., 3, H, W] tensor), its masks
    ([.., H, W]) and its scan (beam convention ``bearings``, see :func:`mirror_scan`), consistently."""
    if isinstance(rgb, torch.Tensor):
        return (rgb.flip(-1), mirror_scan(scan, bearings), *[m.flip(-1) for m in masks])
    return (rgb[..., ::-1, :].copy(), mirror_scan(scan, bearings), *[m[..., ::-1].copy() for m in masks])


class FrameArrays:
    """All frames of a dataset (or some of its domains) in memory as uint8/float arrays,
    grouped by building — what episodic training and evaluation sample from.

    ``rgb`` [N, H, W, 3] uint8, ``scan`` [N, beams] float32, ``mask`` [N, H, W] uint8,
    ``labels`` [N, H, W] uint8 (if ``labels``), ``building`` [N] shard index, ``domain`` [N] names.
    """

    def __init__(self, root: str | Path, domains: Iterable[str] | str | None = None, labels: bool = True):
        ds = FrameDataset(root, domains=domains)
        self.root, self.manifest = ds.root, ds.manifest
        names = ("rgb", "scan", "freespace") + (("labels",) if labels else ())
        parts = {n: [] for n in names}
        building, domain = [], []
        for s in ds.shards:
            arrays, _ = read_shard(self.root / s["file"], names)
            for n in names:
                parts[n].append(arrays[n])
            building += [s["index"]] * s["count"]
            domain += [s["domain"]] * s["count"]
        self.rgb = np.concatenate(parts["rgb"])
        self.scan = np.concatenate(parts["scan"]).astype(np.float32)
        self.mask = np.concatenate(parts["freespace"]).astype(np.uint8)
        self.labels = np.concatenate(parts["labels"]).astype(np.uint8) if labels else None
        self.building = np.asarray(building)
        self.domain = np.asarray(domain)
        self.buildings = {int(b): np.flatnonzero(self.building == b) for b in np.unique(self.building)}

    def __len__(self) -> int:
        return len(self.rgb)

    @property
    def resolution(self) -> tuple[int, int]:
        """(width, height) of the images."""
        return int(self.rgb.shape[2]), int(self.rgb.shape[1])

    @property
    def beam_bearings(self) -> tuple[float, float] | None:
        """(start, step) degrees of the scan's beams when not the full-circle convention, else None."""
        lidar = self.manifest["config"].get("lidar", {})
        start, step = lidar.get("angle_min_deg", 0.0), lidar.get("angle_increment_deg", 0.0)
        return (start, step) if (start or step) else None
