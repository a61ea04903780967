"""Real robot data: label support frames, adapt a segmenter to them, segment the whole drive, and
replay what the shield would have done.

The dataset is any ncl-nav dataset directory — one imported from a ROS bag (``ncl-nav bag import``,
no ground truth: its ``freespace`` holds 255) or a simulated one. The steps:

1. ``ncl-nav labels template DIR --frames 0,120`` writes the chosen frames as PNGs with empty
   LabelMe files; a person draws the floor (``labels import`` reads LabelMe, CVAT and PNG masks
   into ``DIR/labels/``, :mod:`envs.label_files`).
2. ``ncl-nav fss adapt --data DIR --support 0,120 --method ncl --out adapted.safetensors``: the
   paper's few-shot adaptation (:func:`ncl.adapt.adapt`) on those frames, at the segmenter's
   resolution (images are resized, masks by nearest neighbour so 255 stays ignore).
3. ``ncl-nav segment --data DIR --adapted adapted.safetensors --out OUT``: a mask for every frame
   at the image's own resolution (PNGs or one ``.npz``), an overlay video (RGB | mask | scan) with
   the support frames marked, mIoU where the dataset has ground truth, and — when the camera and
   lidar geometry and the odometry are known — the shield replay: for each frame, whether the
   mask shield would have vetoed the recorded (v, ω), as a CSV and a timeline image.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from envs.config import ConfigError, check_bounds
from envs.render import caption, polar_plot
from envs.shards import ARRAYS, OPTIONAL, load_manifest, read_shard

# -- frames of a dataset -------------------------------------------------------------------


class Frames:
    """Random access to a dataset's frames by global index (shards in manifest order), with the
    optional per-frame records an imported bag carries (``stamp``, ``velocity``)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.manifest = load_manifest(self.root)
        self.shards = self.manifest["shards"]
        self.offsets = np.cumsum([0] + [int(s["count"]) for s in self.shards])
        self._cache: tuple[int, dict] | None = None

    def __len__(self) -> int:
        return int(self.offsets[-1])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the images."""
        rgb = self.shard(0)["rgb"]
        return int(rgb.shape[2]), int(rgb.shape[1])

    def shard(self, k: int) -> dict:
        """Every array of shard ``k`` (the optional ones where the shard has them)."""
        if self._cache is None or self._cache[0] != k:
            arrays, _ = read_shard(self.root / self.shards[k]["file"], ARRAYS + OPTIONAL)
            self._cache = (k, arrays)
        return self._cache[1]

    def locate(self, index: int) -> tuple[int, int]:
        """(shard, row) of frame ``index``; an error naming the valid range."""
        if not 0 <= index < len(self):
            raise ConfigError(f"frame {index} is not in {self.root}: it holds frames 0..{len(self) - 1}")
        k = int(np.searchsorted(self.offsets, index, side="right") - 1)
        return k, index - int(self.offsets[k])

    def get(self, index: int, name: str):
        k, i = self.locate(index)
        return self.shard(k)[name][i]

    def column(self, name: str) -> np.ndarray:
        """One array over every frame, read from each shard alone (no images decompressed)."""
        return np.concatenate([read_shard(self.root / s["file"], (name,))[0][name] for s in self.shards])

    def stamps(self) -> np.ndarray:
        """Every frame's image stamp (seconds): as recorded (an imported bag), else the clock
        ``dataset export-bag`` gives a simulated drive, so a simulated dataset and the bag exported
        from it name the same frame by the same stamp."""
        from envs.bagfiles import EXPORT_START_NS, SIM_CONTROL_HZ

        out = self.column("stamp").astype(np.float64)
        if np.isfinite(out).all():
            return out
        dt = int(self.manifest.get("config", {}).get("frame_every", 1)) / SIM_CONTROL_HZ
        return EXPORT_START_NS * 1e-9 + np.arange(len(self)) * dt


def _frame_list(text: tuple[int, ...], frames: Frames) -> list[int]:
    if not text:
        raise ConfigError("no frames given; name them as a comma-separated list, e.g. --frames 0,120")
    for f in text:
        frames.locate(f)
    if len(set(text)) != len(text):
        raise ConfigError(f"frames {list(text)} name a frame twice")
    return list(text)


# -- labels ----------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class LabelsTemplateRun:
    """``ncl-nav labels template``: write the chosen frames as PNGs with empty LabelMe files, ready
    to label (open the folder in LabelMe, draw the floor as polygons labelled ``floor``)."""

    data: str = field(metadata={"positional": True, "help": "dataset directory"})
    frames: tuple[int, ...] = field(default=(0,), metadata={"help": "frame indices, comma-separated"})
    out: str = field(metadata={"help": "folder for the PNGs and LabelMe files"})

    def __post_init__(self):
        check_bounds(self)


def labels_template(run: LabelsTemplateRun) -> dict:
    from envs.label_files import write_template

    frames = Frames(run.data)
    chosen = _frame_list(run.frames, frames)
    written = write_template(run.out, {i: frames.get(i, "rgb") for i in chosen})
    return {"command": "labels template", "out": run.out, "frames": chosen, "files": [str(p) for p in written]}


@dataclass(frozen=True, kw_only=True)
class LabelsImportRun:
    """``ncl-nav labels import``: read support masks (LabelMe JSON, CVAT "Segmentation mask 1.1"
    zips, PNG masks with 1 free / 0 obstacle / 255 ignore) and store them with the dataset,
    matched to frames by file name (frame-NNNNNN) or time stamp."""

    sources: tuple[str, ...] = field(
        metadata={"positional": True, "nargs": "+", "help": "label files or folders (.json, .zip, .png)"}
    )
    data: str = field(metadata={"help": "dataset directory the labels belong to"})
    background: str = field(
        default="obstacle",
        metadata={"choices": ("obstacle", "free", "ignore"), "help": "what pixels no LabelMe shape covers are"},
    )
    stamp_tolerance: float = field(default=0.05, metadata={"min": 0.0, "help": "seconds, for stamp-named files"})

    def __post_init__(self):
        check_bounds(self)


def labels_import(run: LabelsImportRun) -> dict:
    from envs.label_files import read_label_sources, write_labels

    frames = Frames(run.data)
    # Everything is read and checked before anything is written: a bad file loses no labels.
    labels = read_label_sources(
        run.sources, len(frames), frames.size, frames.stamps(), run.background, run.stamp_tolerance
    )
    out = write_labels(run.data, labels)
    per = {
        lab.frame: {
            "source": lab.source,
            "format": lab.format,
            "free": float((lab.mask == 1).mean()),
            "ignore": float((lab.mask == 255).mean()),
        }
        for lab in labels
    }
    return {"command": "labels import", "out": str(out), "frames": sorted(per), "labels": per}


@dataclass(frozen=True, kw_only=True)
class LabelsSimulateRun:
    """``ncl-nav labels simulate``: for a simulated dataset, the PNG support masks a person with a
    polygon tool would draw (:mod:`envs.annotation`'s label models), named so that ``labels import``
    matches them — a stand-in for the labelling step in demos and tests."""

    data: str = field(metadata={"positional": True, "help": "simulated dataset directory (with ground truth)"})
    frames: tuple[int, ...] = field(default=(0,), metadata={"help": "frame indices, comma-separated"})
    model: str = field(default="polygon", metadata={"choices": ("exact", "polygon"), "help": "label model"})
    seed: int = field(default=0, metadata={"min": 0, "help": "the annotator's seed"})
    name: str = field(
        default="frame",
        metadata={
            "choices": ("frame", "stamp"),
            "help": "name the files by frame number, or by stamp (to label the bag exported from this dataset)",
        },
    )
    out: str = field(metadata={"help": "folder for the PNG masks"})

    def __post_init__(self):
        check_bounds(self)


def labels_simulate(run: LabelsSimulateRun) -> dict:
    from envs.annotation import LabelModelConfig, annotate
    from envs.label_files import frame_file

    frames = Frames(run.data)
    chosen = _frame_list(run.frames, frames)
    out = Path(run.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(run.seed)
    stamps = frames.stamps()
    for i in chosen:
        labels = frames.get(i, "labels")
        if (labels == 255).all():
            raise ConfigError(f"frame {i} of {run.data} has no ground truth to draw labels from (a real recording?)")
        stem = frame_file(i) if run.name == "frame" else f"{stamps[i]:.3f}"
        cv2.imwrite(str(out / f"{stem}.png"), annotate(labels, LabelModelConfig(run.model), rng))
    return {"command": "labels simulate", "out": str(out), "frames": chosen, "model": run.model}


def labels_lines(result: dict) -> list[str]:
    lines = [f"wrote {len(result['frames'])} support masks to {result['out']}"]
    for f in result["frames"]:
        r = result["labels"][f]
        lines.append(f"  frame {f}: {r['format']} {r['source']} (free {r['free']:.1%}, ignore {r['ignore']:.1%})")
    return lines


# -- adapt -----------------------------------------------------------------------------------


def _to_model(rgb: np.ndarray, size: tuple[int, int], mask: np.ndarray | None = None):
    """An image (and mask) resized to the segmenter's ``size`` = (width, height)."""
    if rgb.shape[1::-1] != size:
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        if mask is not None:
            mask = cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST)
    return rgb, mask


def _model_scans(scans: np.ndarray, model) -> np.ndarray:
    """Scans on the segmenter's range scale: a recorded scanner's no-return value (its own
    ``range_max``, e.g. 12 m) and returns beyond the segmenter's processing range read as its
    no return, as the simulated scans it was trained on do."""
    return np.minimum(np.asarray(scans, np.float32), np.float32(model.config.max_range))


def _check_beams(frames: Frames, model) -> None:
    beams = int(frames.get(0, "scan").shape[0])
    if beams != model.config.num_beams:
        raise ConfigError(
            f"the dataset's scans have {beams} beams, the segmenter takes {model.config.num_beams}; "
            f"import the bag with --beams {model.config.num_beams}"
        )


@dataclass(frozen=True, kw_only=True)
class AdaptRun:
    """``ncl-nav fss adapt``: adapt a pretrained segmenter to labelled support frames of a dataset
    (the paper's protocol: its trainable modules, 120 epochs, AdamW) and save it with them."""

    data: str = field(metadata={"help": "dataset directory (labels imported with `ncl-nav labels import`)"})
    support: tuple[int, ...] = field(metadata={"help": "support frame indices, comma-separated"})
    method: str = field(default="ncl", metadata={"help": "method whose shipped weights to adapt"})
    weights: str | None = field(default=None, metadata={"help": "a .safetensors file instead of the shipped weights"})
    epochs: int = field(default=120, metadata={"min": 0, "help": "adaptation epochs"})
    threads: int = field(default=1, metadata={"min": 1, "help": "torch threads"})
    out: str = field(metadata={"help": "output .safetensors (the adapted model and its support frames)"})

    def __post_init__(self):
        check_bounds(self)
        if not self.out.endswith(".safetensors"):
            raise ConfigError(f"--out {self.out!r} must end in .safetensors")


def adapt_run(run: AdaptRun) -> dict:
    import torch

    from envs.label_files import load_support_mask
    from ncl.adapt import AdaptConfig, adapt
    from ncl.models import canonical_name
    from ncl.weights import load, save_adapted

    torch.set_num_threads(run.threads)
    frames = Frames(run.data)
    chosen = _frame_list(run.support, frames)
    masks = [load_support_mask(run.data, i) for i in chosen]  # before the model: a missing label fails fast
    model = load(run.weights or canonical_name(run.method))
    _check_beams(frames, model)
    size = (model.config.width, model.config.height)
    rgb, mask = zip(*(_to_model(frames.get(i, "rgb"), size, m) for i, m in zip(chosen, masks)))
    scan = _model_scans(np.stack([frames.get(i, "scan") for i in chosen]), model)
    torch.manual_seed(0)
    adapted = adapt(model, np.stack(rgb), scan, np.stack(mask), AdaptConfig(epochs=run.epochs))
    provenance = {
        "command": "ncl-nav fss adapt",
        "data": str(Path(run.data).resolve()),
        "source": frames.manifest.get("source", {"kind": "simulated"}),
        "support": chosen,
        "method": run.method,
        "weights": run.weights or f"shipped {canonical_name(run.method)}",
        "epochs": run.epochs,
        "final_loss": adapted.losses[-1] if adapted.losses else None,
        "seconds": adapted.seconds,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    save_adapted(adapted, run.out, provenance)
    return {
        "command": "fss adapt",
        "out": run.out,
        **{k: provenance[k] for k in ("support", "method", "epochs")},
        "final_loss": provenance["final_loss"],
        "seconds": adapted.seconds,
    }


# -- segment ---------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class SegmentRun:
    """``ncl-nav segment``: freespace masks for every frame of a dataset with an adapted segmenter,
    an overlay video, mIoU where the dataset has ground truth, and the shield's replay of the
    recorded commands where the sensor geometry and odometry are known."""

    data: str = field(metadata={"help": "dataset directory"})
    adapted: str = field(metadata={"help": "adapted model from `ncl-nav fss adapt`"})
    out: str = field(metadata={"help": "output directory"})
    format: str = field(default="png", metadata={"choices": ("png", "npz"), "help": "masks as PNGs or one .npz"})
    video: bool = field(default=True, metadata={"help": "write overlay.mp4 (RGB | mask | scan)"})
    shield: bool = field(default=True, metadata={"help": "replay the recorded commands through the mask shield"})
    truth: str | None = field(
        default=None,
        metadata={
            "help": "a dataset with ground truth for the same frames (the simulated drive a bag was exported from)"
        },
    )
    batch: int = field(default=32, metadata={"min": 1, "help": "frames per forward pass"})
    threads: int = field(default=1, metadata={"min": 1, "help": "torch threads"})

    def __post_init__(self):
        check_bounds(self)


def _geometry(manifest: dict, size: tuple[int, int]):
    """(camera, lidar, lidar mount yaw) from a dataset's manifest, or a reason why not."""
    from envs.specs import CalibratedCamera, LidarConfig

    cfg = manifest.get("config", {})
    cam = cfg.get("camera") or {}
    lid = cfg.get("lidar") or {}
    K = cam.get("intrinsics")
    T = cam.get("extrinsics_base_from_camera") or cam.get("base_from_camera")
    if K is None or T is None:
        return None, "the camera's intrinsics or its mount on the robot are unknown (give --camera-yaml at import)"
    frame = str(lid.get("bearings_frame", "base"))
    if frame != "base":
        return None, f"the lidar's mount on the robot is unknown (scan bearings are in the frame: {frame})"
    camera = CalibratedCamera.from_matrices(size[0], size[1], K, T)
    names = {f for f in LidarConfig.__dataclass_fields__}
    lidar = LidarConfig(
        **{
            k: (tuple(v) if isinstance(v, list) else v)
            for k, v in lid.items()
            if k in names and not isinstance(v, dict)
        }
    )
    yaw = float(lid.get("mount_yaw_deg", 0.0))
    return (camera, lidar, np.radians(yaw)), None


class Replay:
    """The mask shield fed a recorded drive frame by frame: for each frame, whether it would have
    vetoed the recorded (v, ω). The robot's footprint and limits are the simulated Summit-XL's
    (:class:`~envs.specs.RobotConfig`); the previous frame's recorded velocity stands for the
    measured one the shield starts each sweep with. A frame without a pose (odometry that started
    late or has a gap) is skipped, and the costmap starts afresh after it."""

    def __init__(self, geometry):
        from envs.specs import RobotConfig
        from ncl_nav.nav.shield import Shield, ShieldConfig

        camera, lidar, yaw = geometry
        self.shield = Shield(ShieldConfig("mask"), camera, RobotConfig(), lidar)
        self.shield.set_mount(yaw, lidar.mount_xy)
        self.rows: list[dict] = []
        self.skipped = 0
        self._fresh, self._previous = True, (0.0, 0.0, 0.0)

    def step(self, index: int, mask: np.ndarray, scan: np.ndarray, pose, velocity) -> None:
        pose = tuple(float(v) for v in pose)
        v, w = (float(x) for x in velocity)
        if not np.isfinite(pose).all():
            self.skipped += 1
            self._fresh = True
            return
        if self._fresh:
            self.shield.reset(pose)
            self._fresh = False
        self.shield.observe(mask, scan, pose)
        commanded = bool(np.isfinite([v, w]).all())
        self.shield.velocity = self._previous
        vetoed = commanded and not self.shield.admissible(v, w, pose)
        # The previous command stands for the measured velocity; a recorded (v, ω) has no sideways slide.
        self._previous = (v, w, 0.0) if commanded else (0.0, 0.0, 0.0)
        self.rows.append(
            {"frame": index, "v": v, "omega": w, "vetoed": bool(vetoed), "free": float((mask != 0).mean())}
        )

    def write(self, out: Path) -> dict:
        """``shield.csv`` and ``shield_timeline.png`` under ``out``; the summary."""
        if self.rows:
            with open(out / "shield.csv", "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(self.rows[0]))
                w.writeheader()
                w.writerows(self.rows)
            _timeline(self.rows, out / "shield_timeline.png")
        return {
            "frames": len(self.rows),
            "skipped_no_pose": self.skipped,
            "commanded": int(sum(np.isfinite([r["v"], r["omega"]]).all() for r in self.rows)),
            "vetoed": int(sum(r["vetoed"] for r in self.rows)),
        }


def _timeline(rows: list[dict], path: Path, width: int = 900, height: int = 200) -> None:
    """Recorded v and ω over the drive with the shield's vetoes in red (an image; no plotting library)."""
    img = np.full((height, width, 3), 255, np.uint8)
    n = max(len(rows), 2)
    xs = np.linspace(30, width - 10, n).astype(int)
    for j, (key, colour, lo, hi) in enumerate((("v", (160, 60, 0), -1.5, 1.5), ("omega", (0, 120, 0), -2.0, 2.0))):
        top, bottom = 20 + j * (height // 2), (j + 1) * (height // 2) - 10
        vals = np.array([r[key] for r in rows], float)
        ys = bottom - (np.clip(np.nan_to_num(vals), lo, hi) - lo) / (hi - lo) * (bottom - top)
        cv2.line(img, (30, int((top + bottom) / 2)), (width - 10, int((top + bottom) / 2)), (200, 200, 200), 1)
        pts = np.stack([xs[: len(rows)], ys.astype(int)], 1).reshape(-1, 1, 2)
        cv2.polylines(img, [pts.astype(np.int32)], False, colour, 1, cv2.LINE_AA)
        cv2.putText(img, key, (2, top + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
    for x, r in zip(xs, rows):
        if r["vetoed"]:
            cv2.line(img, (int(x), 0), (int(x), 6), (0, 0, 220), 2)
    cv2.putText(img, "shield veto", (width - 90, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 220), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def _overlay(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    colour = np.where(mask[..., None] != 0, np.array([40, 200, 60], np.float32), np.array([220, 40, 40], np.float32))
    return (0.55 * rgb.astype(np.float32) + 0.45 * colour).astype(np.uint8)


def _truth_index(frames: Frames, truth_dir: str | None) -> tuple[Frames, dict[int, int]]:
    """The dataset holding the ground truth and, per frame, its frame there. A bag import keeps a
    subset of the drive's frames, so frames are matched by image stamp (within 1 ms)."""
    if not truth_dir:
        return frames, {i: i for i in range(len(frames))}
    truth = Frames(truth_dir)
    if truth.size != frames.size:
        raise ConfigError(
            f"--truth {truth_dir} has {truth.size[0]}x{truth.size[1]} images, "
            f"the data {frames.size[0]}x{frames.size[1]}"
        )
    ts, ds = truth.stamps(), frames.stamps()
    right = np.clip(np.searchsorted(ts, ds), 0, len(ts) - 1)
    left = np.clip(right - 1, 0, len(ts) - 1)
    j = np.where(np.abs(ts[left] - ds) <= np.abs(ts[right] - ds), left, right)
    index = {i: int(k) for i, k in enumerate(j) if abs(ts[k] - ds[i]) < 1e-3}
    if not index:
        raise ConfigError(f"no frame of {frames.root} has the stamp of a frame of --truth {truth_dir}")
    return truth, index


class _Video:
    """overlay.mp4: RGB | mask | scan per frame, the support frames marked."""

    def __init__(self, path: Path, max_range: float, hfov_deg: float, height: int = 240):
        self.path, self.max_range, self.hfov, self.h = path, max_range, hfov_deg, height
        self.writer = None

    def add(self, index: int, rgb: np.ndarray, mask: np.ndarray, scan: np.ndarray, support: bool) -> None:
        h = self.h
        panel = cv2.resize(rgb, (int(rgb.shape[1] * h / rgb.shape[0]), h), interpolation=cv2.INTER_AREA)
        masked = _overlay(panel, cv2.resize(mask, panel.shape[1::-1], interpolation=cv2.INTER_NEAREST))
        polar = polar_plot(scan, None, self.max_range, self.hfov, size=h)
        tag = f"frame {index}" + (" SUPPORT" if support else "")
        frame = np.concatenate([caption(panel.copy(), tag), caption(masked, "mask"), polar], 1)
        if self.writer is None:
            self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), 10, frame.shape[1::-1])
        self.writer.write(np.ascontiguousarray(frame[..., ::-1]))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()


def segment_run(run: SegmentRun) -> dict:
    import torch

    from ncl.metrics import SegMetrics
    from ncl.weights import load_adapted, provenance

    torch.set_num_threads(run.threads)
    frames = Frames(run.data)
    adapted = load_adapted(run.adapted)
    _check_beams(frames, adapted.model)
    size = (adapted.model.config.width, adapted.model.config.height)
    native = frames.size
    prov = provenance(run.adapted)
    same_data = Path(prov.get("data", "")) == Path(run.data).resolve()
    support = set(prov.get("support", [])) if same_data else set()
    truth, truth_of = _truth_index(frames, run.truth)
    out = Path(run.out)
    out.mkdir(parents=True, exist_ok=True)
    if run.format == "png":
        (out / "masks").mkdir(exist_ok=True)
    cfg = frames.manifest.get("config", {})
    lidar_cfg = cfg.get("lidar") or {}
    replay, why = None, None
    if run.shield:
        geometry, why = _geometry(frames.manifest, native)
        if geometry is not None and not np.isfinite(frames.column("pose")).any():
            geometry, why = None, "the dataset has no odometry (import the bag with --odom-topic)"
        replay = Replay(geometry) if geometry is not None else None
    video = None
    if run.video:
        hfov = float((cfg.get("camera") or {}).get("hfov_deg") or 0.0)
        video = _Video(out / "overlay.mp4", float(lidar_cfg.get("max_range") or 5.0), hfov)
    # Masks of a long drive do not fit in memory (640x480 x 50k frames is 15 GB): an .npz is
    # filled through a memory-mapped .npy and compressed at the end.
    stack = None
    if run.format == "npz":
        stack = np.lib.format.open_memmap(out / ".masks.npy", "w+", np.uint8, (len(frames), native[1], native[0]))
    metrics, labelled = SegMetrics(), 0
    start = time.perf_counter()
    try:
        for lo in range(0, len(frames), run.batch):
            idx = list(range(lo, min(lo + run.batch, len(frames))))
            rgb = np.stack([frames.get(i, "rgb") for i in idx])
            scan = np.stack([frames.get(i, "scan") for i in idx]).astype(np.float32)
            pred = adapted.predict(np.stack([_to_model(r, size)[0] for r in rgb]), _model_scans(scan, adapted.model))
            for i, r, sc, p in zip(idx, rgb, scan, pred):
                m = p if p.shape[::-1] == native else cv2.resize(p, native, interpolation=cv2.INTER_NEAREST)
                gt = truth.get(truth_of[i], "freespace") if i in truth_of else None
                if gt is not None and (gt != 255).all():  # ground truth (a simulated or fully labelled frame)
                    metrics.update(m, gt, truth.get(truth_of[i], "labels"))
                    labelled += 1
                if stack is not None:
                    stack[i] = m
                else:
                    cv2.imwrite(str(out / "masks" / f"frame-{i:06d}.png"), m)
                if video is not None:
                    video.add(i, r, m, sc, i in support)
                if replay is not None:
                    replay.step(i, m, sc, frames.get(i, "pose"), frames.get(i, "velocity"))
    finally:
        if video is not None:
            video.close()
    seconds = time.perf_counter() - start
    if stack is not None:
        stack.flush()
        np.savez_compressed(out / "masks.npz", masks=stack)
        del stack
        (out / ".masks.npy").unlink()
    result = {
        "command": "segment",
        "out": str(out),
        "frames": len(frames),
        "seconds": seconds,
        "frames_per_s": len(frames) / seconds if seconds > 0 else float("nan"),
        "support": sorted(support),
        "labelled_frames": labelled,
        "miou": float(metrics.result()["miou"]) if labelled else None,
        "shield": None if not run.shield else (replay.write(out) if replay is not None else {"disabled": why}),
    }
    (out / "segment.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def segment_lines(result: dict) -> list[str]:
    lines = [
        f"segmented {result['frames']} frames in {result['seconds']:.1f} s ({result['frames_per_s']:.1f} frames/s)"
        f" -> {result['out']}"
    ]
    if result["miou"] is not None:
        lines.append(f"mIoU on the {result['labelled_frames']} frames with ground truth: {result['miou']:.2f}")
    sh = result["shield"]
    if sh and "disabled" in sh:
        lines.append(f"shield replay disabled: {sh['disabled']}")
    elif sh:
        lines.append(f"shield replay: {sh['vetoed']} of {sh['commanded']} recorded commands vetoed (shield.csv)")
        if sh["skipped_no_pose"]:
            lines.append(f"  {sh['skipped_no_pose']} frames without odometry were not replayed")
    return lines
