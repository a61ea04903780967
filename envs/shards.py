"""The dataset's on-disk format: compressed shards of frames and a JSON manifest.

A shard is a zip of ``.npy`` arrays (``rgb`` N×H×W×3 uint8, ``scan`` N×B float32,
``scan_class`` N×B uint8, ``labels`` N×H×W uint8, ``freespace`` N×H×W uint8, ``pose`` N×3
float32, ``scan_age`` N float32: seconds since the scan's last beam) plus ``meta.json``, and
optionally (:data:`OPTIONAL`, written only when given, so simulated shards stay byte-identical)
``stamp`` N float64 (the image's header stamp, seconds) and ``velocity`` N×2 float32 (the
recorded (v, ω)) that shards imported from a bag carry. Zip entries carry a fixed timestamp so the same data gives
byte-identical files, and shards are written to a temporary name and renamed into place,
so a shard that exists under its final name is complete — unless something damaged it later
(a truncating copy, a failing disk): :func:`check_shard` and :func:`check_dataset` read every
array to find out.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from envs.config import ConfigError

ARRAYS: tuple[str, ...] = ("rgb", "scan", "scan_class", "labels", "freespace", "pose", "scan_age")
#: Arrays a shard may hold besides :data:`ARRAYS` (recorded data only); read from a shard without
#: them, they read as NaN (unknown), so a reader need not ask which kind of dataset it has.
OPTIONAL: tuple[str, ...] = ("stamp", "velocity")
# Arrays a shard may lack (written before they existed, or optional), with the value they imply.
_IMPLIED = {
    "scan_age": lambda meta: np.zeros(meta["count"], dtype=np.float32),
    "stamp": lambda meta: np.full(meta["count"], np.nan, dtype=np.float64),
    "velocity": lambda meta: np.full((meta["count"], 2), np.nan, dtype=np.float32),
}
MANIFEST = "manifest.json"
_EPOCH = (1980, 1, 1, 0, 0, 0)  # the zip format's earliest date: no wall clock in the bytes


def shard_name(index: int) -> str:
    """File name of shard ``index``."""
    return f"shard-{index:05d}.npz"


def write_shard(path: str | Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Write one shard atomically (temporary file, fsync, rename) and deterministically.

    ``arrays`` holds every array of :data:`ARRAYS` and any of :data:`OPTIONAL`; other keys are ignored."""
    path = Path(path)
    missing = [k for k in ARRAYS if k not in arrays]
    if missing:
        raise ValueError(f"shard is missing arrays {missing}; a shard holds {', '.join(ARRAYS)}")
    names = ARRAYS + tuple(k for k in OPTIONAL if k in arrays)  # fixed order: same data, same bytes
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as fh:
            with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as zf:
                for name in names:
                    buf = io.BytesIO()
                    np.lib.format.write_array(buf, np.ascontiguousarray(arrays[name]), allow_pickle=False)
                    zf.writestr(
                        zipfile.ZipInfo(f"{name}.npy", _EPOCH),
                        buf.getvalue(),
                        compress_type=zipfile.ZIP_DEFLATED,
                        compresslevel=6,
                    )
                zf.writestr(zipfile.ZipInfo("meta.json", _EPOCH), json.dumps(meta, sort_keys=True, indent=1))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def read_shard(path: str | Path, arrays: tuple[str, ...] = ARRAYS) -> tuple[dict[str, np.ndarray], dict]:
    """Read the named arrays (of :data:`ARRAYS` and :data:`OPTIONAL`) and the meta of one shard; an
    optional array the shard lacks reads as NaN of its shape (``stamp`` N, ``velocity`` N×2)."""
    path = Path(path)
    unknown = [a for a in arrays if a not in ARRAYS + OPTIONAL]
    if unknown:
        raise KeyError(f"unknown shard arrays {unknown}; valid: {', '.join(ARRAYS + OPTIONAL)}")
    try:
        with zipfile.ZipFile(path) as zf:
            meta = json.loads(zf.read("meta.json"))
            names = set(zf.namelist())
            out = {
                a: np.load(io.BytesIO(zf.read(f"{a}.npy")), allow_pickle=False)
                if f"{a}.npy" in names or a not in _IMPLIED
                else _IMPLIED[a](meta)
                for a in arrays
            }
    except (zipfile.BadZipFile, zlib.error, EOFError, KeyError, ValueError) as exc:
        raise ConfigError(f"{path} is not a valid ncl-nav shard ({exc}); regenerate it") from None
    return out, meta


def read_meta(path: str | Path) -> dict:
    """Only the meta of a shard (cheap: no arrays are decompressed); a file that is no shard (a
    truncated or foreign one) is a :class:`~envs.config.ConfigError` naming it."""
    try:
        with zipfile.ZipFile(path) as zf:
            return json.loads(zf.read("meta.json"))
    except (zipfile.BadZipFile, KeyError, ValueError) as exc:
        raise ConfigError(f"{path} is not a valid ncl-nav shard ({exc}); regenerate it") from None


#: Each array's shape, in terms of the frame count N, the image size H×W and the beam count B, and
#: its dtype (``float``: any floating type).
_LAYOUT: dict[str, tuple[tuple[str, ...], str]] = {
    "rgb": (("N", "H", "W", "3"), "uint8"),
    "scan": (("N", "B"), "float"),
    "scan_class": (("N", "B"), "uint8"),
    "labels": (("N", "H", "W"), "uint8"),
    "freespace": (("N", "H", "W"), "uint8"),
    "pose": (("N", "3"), "float"),
    "scan_age": (("N",), "float"),
    "stamp": (("N",), "float"),
    "velocity": (("N", "2"), "float"),
}


def check_shard(
    path: str | Path, count: int | None = None, size: tuple[int, int] | None = None, beams: int | None = None
) -> str | None:
    """What is wrong with the shard at ``path``, in a few words, or None if nothing is.

    The shard must open, hold its meta and every array of :data:`ARRAYS` (``scan_age`` may be
    implied, as for shards written before it existed), and each array must decompress (which
    verifies its checksum) to the shape and dtype the format defines, with the meta's frame
    count. ``count``, ``size`` (width, height) and ``beams`` are what the manifest expects, where
    known. Every array is read: the check costs a full read of the shard."""
    path = Path(path)
    if not path.is_file():
        return "missing"
    try:
        with zipfile.ZipFile(path) as zf:
            meta = json.loads(zf.read("meta.json"))
            names = set(zf.namelist())
            n = meta.get("count") if isinstance(meta, dict) else None
            if not isinstance(n, int) or n < 0:
                return f"meta.json has no frame count (count = {n!r})"
            if count is not None and n != count:
                return f"holds {n} frames, the manifest expects {count}"
            dims = {"N": n, "H": size[1] if size else None, "W": size[0] if size else None, "B": beams}
            for name in ARRAYS + OPTIONAL:
                if f"{name}.npy" not in names:
                    if name in ARRAYS and name not in _IMPLIED:
                        return f"lacks the {name} array"
                    continue
                a = np.load(io.BytesIO(zf.read(f"{name}.npy")), allow_pickle=False)
                want, dtype = _LAYOUT[name]
                shape = tuple(int(d) if d.isdigit() else dims[d] for d in want)
                if len(a.shape) != len(shape) or any(w is not None and w != s for w, s in zip(shape, a.shape)):
                    expect = "×".join(str(w) if w is not None else d for w, d in zip(shape, want))
                    return f"{name} has shape {'×'.join(map(str, a.shape))}, expected {expect}"
                if not (a.dtype == np.uint8 if dtype == "uint8" else a.dtype.kind == "f"):
                    return f"{name} is {a.dtype}, expected {dtype}"
                if dims["B"] is None and "B" in want:  # scan and scan_class must agree on the beams
                    dims["B"] = a.shape[want.index("B")]
                if dims["H"] is None and "H" in want:
                    dims["H"], dims["W"] = a.shape[1], a.shape[2]
    except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, KeyError, ValueError, EOFError, OSError) as exc:
        reason = str(exc) or type(exc).__name__
        return f"unreadable ({reason})"
    return None


def check_dataset(root: str | Path) -> dict[str, str]:
    """Every shard of the (complete) dataset in ``root`` checked against its manifest
    (:func:`check_shard`): shard file → what is wrong, for the bad ones only (empty: all good)."""
    manifest = load_manifest(root)
    cfg = manifest.get("config", {})
    res = cfg.get("resolution")
    size = (int(res[0]), int(res[1])) if isinstance(res, list) and len(res) == 2 else None
    beams = (cfg.get("lidar") or {}).get("num_beams")
    bad = {}
    for entry in manifest.get("shards", []):
        problem = check_shard(Path(root) / entry["file"], entry.get("count"), size, beams)
        if problem is not None:
            bad[entry["file"]] = problem
    return bad


def write_json_atomic(path: str | Path, data: dict) -> None:
    """Write JSON to ``path`` via a temporary file and a rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, sort_keys=True, indent=2) + "\n")
    os.replace(tmp, path)


def load_manifest(root: str | Path) -> dict:
    """The manifest of the dataset in ``root``; a clear error if there is none."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"no dataset in {root}: {MANIFEST} is missing (run `ncl-nav dataset generate`)")
    manifest = json.loads(path.read_text())
    if manifest.get("status") != "complete":
        raise ConfigError(f"dataset in {root} is incomplete; rerun the same `ncl-nav dataset generate` to resume")
    return manifest
