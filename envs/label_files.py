"""Support masks drawn by people, read from the files labelling tools write.

A support mask is uint8, 1 = freespace, 0 = obstacle, 255 = ignore (what the few-shot heads
count as neither class, :mod:`envs.annotation`). Three sources are read:

* **LabelMe** JSON (``shapes`` of type polygon, rectangle, circle, line, linestrip, point): shapes
  are painted in file order, so a later shape wins where they overlap — draw the floor first,
  then the obstacles standing on it. Shape labels name the class (:data:`FREE_NAMES`,
  :data:`IGNORE_NAMES`; anything else is an obstacle); pixels no shape covers are ``background``.
* **CVAT "Segmentation mask 1.1"** zips: ``labelmap.txt`` gives each label's colour, and
  ``SegmentationClass/<frame>.png`` paints each pixel with its label's colour. A colour that
  ``labelmap.txt`` does not list is an error (it would be silently mislabelled).
* **PNG** masks: 1 = free, 0 = obstacle, 255 = ignore (any other value is an error).

Each file is matched to a dataset frame by its name: ``frame-000120`` (what
:func:`write_template` writes, also ``frame_120`` or ``120``), or a timestamp in seconds
(``1712.250``) matched to the nearest frame stamp within ``stamp_tolerance``.

Imported masks are written to ``<dataset>/labels/`` as ``frame-NNNNNN.png`` beside an
``index.json`` (frame → source file, format), each file written to a temporary name and renamed,
so an interrupted import leaves whole files only. Pure numpy + OpenCV + the standard library.
"""

from __future__ import annotations

import json
import os
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from envs.config import ConfigError

FREE, OBSTACLE, IGNORE = 1, 0, 255
# Label names are compared lower-case with spaces, hyphens and underscores removed ("Free space",
# "free_space" and "freespace" are one name).
FREE_NAMES = frozenset({"free", "freespace", "floor", "traversable", "ground", "drivable", "drivablearea"})
IGNORE_NAMES = frozenset({"ignore", "unknown", "void", "unlabeled", "unlabelled", "dontcare"})
BACKGROUNDS = ("obstacle", "free", "ignore")
LABELS_DIR = "labels"
INDEX = "index.json"
_FRAME_RE = re.compile(r"^(?:frame[-_]?)?(\d+)$")
_STAMP_RE = re.compile(r"^(\d+\.\d+)$")


def frame_file(index: int) -> str:
    """The file stem a frame's support mask (and its template) is named by."""
    return f"frame-{index:06d}"


def class_of(name: str) -> int:
    """The mask value a label name stands for (:data:`FREE_NAMES`, :data:`IGNORE_NAMES`, else obstacle)."""
    key = re.sub(r"[\s_-]+", "", name.lower())
    if key in FREE_NAMES:
        return FREE
    if key in IGNORE_NAMES:
        return IGNORE
    return OBSTACLE


def _background(background: str) -> int:
    if background not in BACKGROUNDS:
        raise ConfigError(f"background = {background!r}; valid: {', '.join(BACKGROUNDS)}")
    return {"obstacle": OBSTACLE, "free": FREE, "ignore": IGNORE}[background]


def _check_size(mask: np.ndarray, size: tuple[int, int] | None, source: str) -> None:
    if size is not None and mask.shape != (size[1], size[0]):
        raise ConfigError(
            f"{source}: mask is {mask.shape[1]}x{mask.shape[0]}, the dataset's images are {size[0]}x{size[1]}"
        )


def read_labelme(path: str | Path, background: str = "obstacle", size: tuple[int, int] | None = None) -> np.ndarray:
    """The support mask a LabelMe JSON file draws (``size``: the image's (width, height), checked
    against the file's ``imageWidth``/``imageHeight``)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        w, h = int(doc["imageWidth"]), int(doc["imageHeight"])
        shapes = doc.get("shapes") or []
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path} is not a LabelMe JSON file ({type(exc).__name__}: {exc})") from None
    if not shapes:
        # An unlabelled template would import as an all-background mask: a wrong support frame.
        raise ConfigError(f"{path} has no shapes (not labelled yet?); label it or leave it out")
    mask = np.full((h, w), _background(background), np.uint8)
    for k, shape in enumerate(shapes):
        kind = shape.get("shape_type") or "polygon"
        try:
            pts = np.asarray(shape["points"], np.float64).reshape(-1, 2)
        except (KeyError, ValueError, TypeError):
            raise ConfigError(f"{path}: shape {k} has no valid points") from None
        value = class_of(str(shape.get("label", "")))
        ipts = np.rint(pts).astype(np.int32)
        if kind == "polygon":
            if len(ipts) < 3:
                raise ConfigError(f"{path}: polygon {k} ({shape.get('label')!r}) has {len(ipts)} points, needs 3")
            cv2.fillPoly(mask, [ipts], int(value))
        elif kind == "rectangle":
            (x0, y0), (x1, y1) = ipts.min(0), ipts.max(0)
            cv2.rectangle(mask, (int(x0), int(y0)), (int(x1), int(y1)), int(value), thickness=-1)
        elif kind == "circle":
            r = int(round(float(np.hypot(*(pts[1] - pts[0])))))
            cv2.circle(mask, (int(ipts[0, 0]), int(ipts[0, 1])), r, int(value), thickness=-1)
        elif kind in ("line", "linestrip"):
            # A brushed stroke: a chair leg marked with a line. 3 px wide, like envs.annotation's brush.
            cv2.polylines(mask, [ipts], False, int(value), thickness=3)
        elif kind == "point":
            for x, y in ipts:
                cv2.circle(mask, (int(x), int(y)), 1, int(value), thickness=-1)
        else:
            raise ConfigError(
                f"{path}: shape {k} has shape_type {kind!r}; valid: polygon, rectangle, circle, line, linestrip, point"
            )
    _check_size(mask, size, str(path))
    return mask


def read_png_mask(path: str | Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """A PNG support mask (1 free, 0 obstacle, 255 ignore)."""
    path = Path(path)
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise ConfigError(f"{path} is not a readable PNG image")
    if mask.ndim != 2 or mask.dtype != np.uint8:
        raise ConfigError(f"{path}: a PNG mask must be one 8-bit channel (1 free, 0 obstacle, 255 ignore)")
    bad = np.setdiff1d(np.unique(mask), [OBSTACLE, FREE, IGNORE])
    if len(bad):
        raise ConfigError(f"{path} holds values {bad[:5].tolist()}; a mask holds 0 (obstacle), 1 (free), 255 (ignore)")
    _check_size(mask, size, str(path))
    return mask


def read_cvat_zip(
    path: str | Path, background: str = "obstacle", size: tuple[int, int] | None = None
) -> dict[str, np.ndarray]:
    """Every mask of a CVAT "Segmentation mask 1.1" zip, by frame name (file stem)."""
    path = Path(path)
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ConfigError(f"{path} is not a CVAT zip ({exc})") from None
    with zf:
        names = zf.namelist()
        if "labelmap.txt" not in names:
            raise ConfigError(f"{path} has no labelmap.txt; export it from CVAT as 'Segmentation mask 1.1'")
        colours: dict[tuple[int, int, int], int] = {}
        try:
            labelmap = zf.read("labelmap.txt").decode("utf-8")
        except (UnicodeDecodeError, zipfile.BadZipFile, OSError) as exc:
            raise ConfigError(f"{path}: labelmap.txt is unreadable ({exc})") from None
        for line in labelmap.splitlines():
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            label, _, rest = line.partition(":")
            rgb = rest.split(":", 1)[0]
            try:
                colour = tuple(int(c) for c in rgb.split(","))
            except ValueError:
                raise ConfigError(f"{path}: labelmap.txt line {line!r} has no R,G,B colour") from None
            if len(colour) != 3:
                raise ConfigError(f"{path}: labelmap.txt line {line!r} has no R,G,B colour")
            name = label.strip()
            colours[colour] = _background(background) if name.lower() == "background" else class_of(name)
        out = {}
        for name in sorted(n for n in names if n.startswith("SegmentationClass/") and n.endswith(".png")):
            try:
                data = zf.read(name)
            except (zipfile.BadZipFile, OSError) as exc:
                raise ConfigError(f"{path}: {name} is unreadable ({exc})") from None
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                raise ConfigError(f"{path}: {name} is not a readable PNG")
            rgb = img[..., ::-1].astype(np.int32)
            code = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
            mask = np.full(code.shape, 254, np.uint8)
            for colour, value in colours.items():
                mask[code == ((colour[0] << 16) | (colour[1] << 8) | colour[2])] = value
            if (mask == 254).any():
                left = np.unique(code[mask == 254])[:3].tolist()
                raise ConfigError(
                    f"{path}: {name} has colours {[((c >> 16) & 255, (c >> 8) & 255, c & 255) for c in left]} "
                    "that labelmap.txt does not list"
                )
            _check_size(mask, size, f"{path}:{name}")
            out[Path(name).stem] = mask
    if not out:
        raise ConfigError(f"{path} holds no SegmentationClass/*.png masks")
    return out


def match_frame(stem: str, count: int, stamps: np.ndarray | None = None, stamp_tolerance: float = 0.05) -> int:
    """The frame a label file's stem names: a frame number (``frame-000120``) or a timestamp."""
    m = _FRAME_RE.match(stem)
    if m:
        index = int(m.group(1))
        if index >= count:
            raise ConfigError(f"label {stem!r} is for frame {index}, the dataset has frames 0..{count - 1}")
        return index
    m = _STAMP_RE.match(stem)
    if m:
        if stamps is None or not len(stamps) or not np.isfinite(stamps).any():
            raise ConfigError(f"label {stem!r} names a time stamp, but the dataset's frames have none")
        t = float(m.group(1))
        d = np.abs(np.nan_to_num(stamps, nan=np.inf) - t)
        index = int(np.argmin(d))
        if d[index] > stamp_tolerance:
            raise ConfigError(
                f"label {stem!r}: no frame within {stamp_tolerance} s of {t} (nearest: frame {index}, {d[index]:.3f} s)"
            )
        return index
    raise ConfigError(f"label file {stem!r} names no frame; name it frame-NNNNNN (frame number) or by its time stamp")


@dataclass(frozen=True)
class ImportedLabel:
    """One support mask matched to a frame."""

    frame: int
    mask: np.ndarray
    source: str
    format: str


def read_label_sources(
    paths,
    count: int,
    size: tuple[int, int],
    stamps: np.ndarray | None = None,
    background: str = "obstacle",
    stamp_tolerance: float = 0.05,
) -> list[ImportedLabel]:
    """Read and match every label file (LabelMe ``.json``, CVAT ``.zip``, ``.png``; a directory:
    every such file in it) to frames; nothing is written. Two files for one frame is an error."""
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files += sorted(q for q in p.iterdir() if q.suffix.lower() in (".json", ".zip", ".png"))
        elif p.is_file():
            files.append(p)
        else:
            raise FileNotFoundError(f"label file {p} does not exist")
    # A LabelMe file's own image (what write_template writes beside it) is the photo, not a mask.
    photos = {f.with_suffix(".png") for f in files if f.suffix.lower() == ".json"}
    files = [f for f in files if f not in photos]
    labels: list[ImportedLabel] = []
    for f in files:
        suffix = f.suffix.lower()
        if suffix == ".json":
            mask = read_labelme(f, background, size)
            labels.append(ImportedLabel(match_frame(f.stem, count, stamps, stamp_tolerance), mask, str(f), "labelme"))
        elif suffix == ".zip":
            for stem, mask in read_cvat_zip(f, background, size).items():
                labels.append(
                    ImportedLabel(match_frame(stem, count, stamps, stamp_tolerance), mask, f"{f}:{stem}", "cvat")
                )
        elif suffix == ".png":
            labels.append(
                ImportedLabel(
                    match_frame(f.stem, count, stamps, stamp_tolerance), read_png_mask(f, size), str(f), "png"
                )
            )
        else:
            raise ConfigError(f"label file {f} has suffix {f.suffix!r}; valid: .json (LabelMe), .zip (CVAT), .png")
    seen: dict[int, str] = {}
    for lab in labels:
        if lab.frame in seen:
            raise ConfigError(f"frame {lab.frame} is labelled twice: {seen[lab.frame]} and {lab.source}")
        seen[lab.frame] = lab.source
    if not labels:
        raise ConfigError(f"no label files (.json, .zip, .png) in {', '.join(map(str, paths))}")
    return labels


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_labels(root: str | Path, labels: list[ImportedLabel]) -> Path:
    """Write matched masks to ``root/labels/`` (PNG per frame) and merge them into its index."""
    out = Path(root) / LABELS_DIR
    out.mkdir(exist_ok=True)
    index = load_label_index(root)
    for lab in labels:
        ok, png = cv2.imencode(".png", lab.mask)
        if not ok:  # pragma: no cover - OpenCV encodes any 2-D uint8 array
            raise RuntimeError(f"could not encode the mask of frame {lab.frame}")
        _write_atomic(out / f"{frame_file(lab.frame)}.png", png.tobytes())
        index[str(lab.frame)] = {"source": lab.source, "format": lab.format, "file": f"{frame_file(lab.frame)}.png"}
    _write_atomic(
        out / INDEX, (json.dumps(dict(sorted(index.items(), key=lambda kv: int(kv[0]))), indent=1) + "\n").encode()
    )
    return out


def load_label_index(root: str | Path) -> dict:
    """``root/labels/index.json`` ({} if no labels were imported)."""
    p = Path(root) / LABELS_DIR / INDEX
    if not p.is_file():
        return {}
    try:
        index = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p} is corrupt ({exc}); rerun `ncl-nav labels import` for every labelled frame") from None
    if not isinstance(index, dict):
        raise ConfigError(f"{p} is corrupt (not a mapping); rerun `ncl-nav labels import`")
    return index


def load_support_mask(root: str | Path, frame: int) -> np.ndarray:
    """The imported support mask of ``frame``; an error listing the labelled frames if it has none."""
    index = load_label_index(root)
    if str(frame) not in index:
        have = ", ".join(sorted(index, key=int)) or "none"
        raise ConfigError(
            f"frame {frame} has no support label in {Path(root) / LABELS_DIR} (labelled frames: {have}); "
            "run `ncl-nav labels import` first"
        )
    return read_png_mask(Path(root) / LABELS_DIR / index[str(frame)]["file"])


def write_template(out: str | Path, frames: dict[int, np.ndarray]) -> list[Path]:
    """For each frame (index → RGB uint8 H×W×3) write ``frame-NNNNNN.png`` and an empty LabelMe file
    pointing at it, so a person can open the folder in LabelMe and start drawing. Existing LabelMe
    files are kept (they may hold work)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for index, rgb in sorted(frames.items()):
        stem = frame_file(index)
        ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
        if not ok:  # pragma: no cover
            raise RuntimeError(f"could not encode frame {index}")
        _write_atomic(out / f"{stem}.png", png.tobytes())
        doc = out / f"{stem}.json"
        if not doc.exists():
            template = {
                "version": "5.4.1",
                "flags": {},
                "shapes": [],
                "imagePath": f"{stem}.png",
                "imageData": None,
                "imageHeight": int(rgb.shape[0]),
                "imageWidth": int(rgb.shape[1]),
            }
            _write_atomic(doc, (json.dumps(template, indent=2) + "\n").encode())
        written.append(doc)
    return written
