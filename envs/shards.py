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
array to find out. The manifest is checked where it is read (:func:`load_manifest`): every
field readers rely on, typed and bounded (:class:`Manifest`), and its counts agree.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from envs.config import ConfigError, from_record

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


def check_dataset(root: str | Path, manifest: Manifest | None = None) -> dict[str, str]:
    """Every shard of the (complete) dataset in ``root`` checked against its manifest
    (:func:`check_shard`): shard file → what is wrong, for the bad ones only (empty: all good).
    ``manifest`` is ``root``'s, validated, where the caller has it (else it is read here)."""
    m = manifest if manifest is not None else validate_manifest(load_manifest(root))
    size, beams = m.config.resolution, m.config.lidar.num_beams
    bad = {}
    for entry in m.shards:
        problem = check_shard(Path(root) / entry.file, entry.count, size, beams)
        if problem is not None:
            bad[entry.file] = problem
    return bad


_COUNT = {"min": 0}
_FRACTION = {"min": 0.0, "max": 1.0}


@dataclass(frozen=True)
class ManifestLidar:
    """What a manifest's ``config.lidar`` record must tell readers (it holds the whole lidar config)."""

    num_beams: int = field(metadata={"min": 1})
    max_range: float | None = field(default=None, metadata={"min": 0.0})


@dataclass(frozen=True)
class ManifestCamera:
    """What a manifest's ``config.camera`` record must tell readers (it holds the whole camera config)."""

    width: int | None = field(default=None, metadata={"min": 1})
    height: int | None = field(default=None, metadata={"min": 1})
    hfov_deg: float | None = field(default=None, metadata={"min": 0.0, "max": 360.0})


@dataclass(frozen=True)
class ManifestConfig:
    """A manifest's ``config``: what was generated or imported (the parts readers rely on)."""

    generator_version: str
    domains: tuple[str, ...] = field(metadata={"nonempty": True})
    resolution: tuple[int, int] = field(metadata={"min": 1})
    lidar: ManifestLidar
    camera: ManifestCamera | None = None
    seed: int | None = field(default=None, metadata={"min": 0})  # None: recorded, not generated
    samples: int | None = field(default=None, metadata={"min": 1})
    samples_per_shard: int | None = field(default=None, metadata={"min": 1})
    frame_every: int | None = field(default=None, metadata={"min": 1})
    sensors: str | None = None


@dataclass(frozen=True)
class ManifestShard:
    """One entry of a manifest's ``shards``: the file, its frame count and where they come from."""

    file: str
    index: int = field(metadata={"min": 0})
    domain: str
    count: int = field(metadata={"min": 1})
    building: int | None = field(default=None, metadata={"min": 0})
    distance_m: float | None = field(default=None, metadata={"min": 0.0})
    contacts: int | None = field(default=None, metadata=_COUNT)

    def __post_init__(self):
        if Path(self.file).name != self.file or self.file in ("", ".", ".."):
            raise ConfigError(f"file = {self.file!r} must be the name of a file in the dataset directory")


@dataclass(frozen=True)
class ManifestDomainStats:
    """One domain's entry of a manifest's ``stats.per_domain``."""

    samples: int = field(metadata=_COUNT)
    buildings: int = field(metadata=_COUNT)
    freespace_fraction: float = field(metadata=_FRACTION)
    chair_leg_pixel_fraction: float = field(metadata=_FRACTION)
    contacts: int = field(metadata=_COUNT)
    distance_m: float = field(metadata={"min": 0.0})
    chair_leg_widths: tuple[int, ...] = field(default=(), metadata={"items": _COUNT})


@dataclass(frozen=True)
class ManifestStats:
    """A manifest's ``stats``: per-domain and overall statistics of the frames."""

    per_domain: dict[str, ManifestDomainStats]
    chair_leg_widths: tuple[int, ...] = field(metadata={"items": _COUNT})
    contacts: int = field(metadata=_COUNT)
    chair_leg_width_median_px: float | None = field(default=None, metadata={"min": 0.0})


@dataclass(frozen=True)
class Manifest:
    """A complete dataset's ``manifest.json``, validated: :func:`validate_manifest` builds it.

    The fields are what the project's readers rely on, each with its type and bounds; other keys
    (the full camera, lidar and drive records, the domain specs, a bag's ``source``) are
    provenance and pass as written. Beyond each field, the counts must agree: ``total_samples``
    is the shards' frames, no two shards share a file or an index, and every shard's domain is
    one of ``config.domains``.
    """

    status: str = field(metadata={"choices": ("complete",)})
    config: ManifestConfig
    shards: tuple[ManifestShard, ...] = field(metadata={"nonempty": True})
    total_samples: int = field(metadata={"min": 1})
    stats: ManifestStats
    domain_sources: tuple[str, ...] = ()

    def __post_init__(self):
        frames = sum(s.count for s in self.shards)
        if self.total_samples != frames:
            raise ConfigError(
                f"total_samples = {self.total_samples} but the {len(self.shards)} shards hold {frames} frames"
            )
        for key in ("file", "index"):
            seen: set = set()
            for i, s in enumerate(self.shards):
                if getattr(s, key) in seen:
                    raise ConfigError(f"shards[{i}].{key} = {getattr(s, key)!r} is also an earlier shard's")
                seen.add(getattr(s, key))
        for i, s in enumerate(self.shards):
            if s.domain not in self.config.domains:
                raise ConfigError(
                    f"shards[{i}].domain = {s.domain!r} is not one of config.domains: {', '.join(self.config.domains)}"
                )


def validate_manifest(data: Any, where: str = "manifest") -> Manifest:
    """The complete manifest ``data`` (as read from JSON) checked and typed (:class:`Manifest`); a
    bad one is a one-line :class:`~envs.config.ConfigError` naming ``where``, the field and the value."""
    try:
        return from_record(Manifest, data)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def write_json_atomic(path: str | Path, data: dict) -> None:
    """Write JSON to ``path`` via a temporary file and a rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, sort_keys=True, indent=2) + "\n")
    os.replace(tmp, path)


def read_manifest_document(path: str | Path) -> dict:
    """The JSON object in the manifest file ``path``, complete or not, unchecked beyond being one;
    a file that is no JSON object is a :class:`~envs.config.ConfigError` naming it."""
    path = Path(path)
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path} is not a readable manifest (not UTF-8 text: byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path} is not a readable manifest ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path} is not a manifest (a JSON {type(data).__name__}, not an object)")
    return data


def load_manifest(root: str | Path) -> dict:
    """The manifest of the complete dataset in ``root``, validated (:func:`validate_manifest`) and
    returned as read. No directory, no manifest, an unreadable or incomplete one, or one with a bad
    field is an error of one line that says which and what to do."""
    root = Path(root)
    hint = "write one with `ncl-nav dataset generate` or `ncl-nav bag import`"
    if not root.exists():
        raise FileNotFoundError(
            f"no dataset at {root}: the directory does not exist (a dataset is a directory of shards and "
            f"{MANIFEST}; {hint})"
        )
    if not root.is_dir():
        raise ConfigError(f"{root} is a file, not a dataset directory (one of shards and {MANIFEST})")
    path = root / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"no dataset in {root}: {MANIFEST} is missing ({hint})")
    manifest = read_manifest_document(path)
    if manifest.get("status") != "complete":
        raise ConfigError(
            f"dataset in {root} is incomplete; rerun the same `ncl-nav dataset generate` (or `bag import`) to resume"
        )
    validate_manifest(manifest, str(path))
    return manifest
