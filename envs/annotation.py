"""Support labels as people draw them: label models for the masks of few-shot support frames.

The simulator's labels are exact to the pixel; a support mask drawn by hand for a real
building is not. A :class:`LabelModelConfig` names one of :data:`LABEL_MODELS`:

* ``exact`` — today's label: the exact per-pixel freespace mask (:func:`envs.semantics.freespace`).
* ``polygon`` — what an annotator with a polygon tool draws (:func:`annotate`):

  (a) *thin parts are brushed, or missed.* A chair or table leg a pixel or two wide is not a
      polygon: an annotator paints it with a brush stroke ``brush_px`` wide, or overlooks it
      and the floor polygon runs straight across it. Each connected component of a thin class
      (:data:`envs.semantics.THIN_CLASSES`) narrower than ``brush_px`` is missed (drawn as
      floor) with probability ``miss_prob``, and otherwise painted as a brush stroke.
  (b) *the floor is a simplified polygon at the annotator's resolution.* The freespace mask
      (thin parts left out: the polygon runs across them) is downscaled by ``scale`` (an
      annotator zoomed out to see the whole frame), its outlines — with holes, the
      obstacles inside the floor — are simplified to within ``epsilon_px`` annotation pixels
      (Douglas–Peucker, as polygon tools reduce clicks to vertices), filled back and scaled
      up to the image.
  (c) *an ignore band.* Pixels within ``ignore_px`` of a boundary between floor and obstacle
      become :data:`IGNORE` (255), as PASCAL VOC marks its object outlines: there the label
      is least certain, and training skips them.

* ``pseudo`` — a teacher model's labels with its unsure pixels ignored. It needs a model, so it
  lives in :mod:`ncl.labels` (``pseudo_labels``); :func:`annotate` refuses it.

Annotated masks are uint8 with 1 = freespace, 0 = obstacle and 255 = ignore; the few-shot
heads count a 255 pixel as neither class (:mod:`ncl.prototypes`). :func:`label_stats` measures
an annotated mask against the exact labels, with the ignore band reported separately.

Pure numpy + OpenCV (no torch, no PyBullet): the label model is a property of the data.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from envs import semantics
from envs.config import ConfigError, check_bounds

#: The label value of an ignored pixel (PASCAL VOC's convention): neither freespace nor obstacle.
IGNORE = 255
#: The support label models (:class:`LabelModelConfig` ``kind``).
LABEL_MODELS = ("exact", "polygon", "pseudo")


@dataclass(frozen=True)
class LabelModelConfig:
    """How the support frames' masks are labelled (module docstring). ``scale``, ``epsilon_px``,
    ``ignore_px``, ``brush_px`` and ``miss_prob`` are the ``polygon`` model's; ``teacher`` and
    ``confidence`` the ``pseudo`` model's (:func:`ncl.labels.pseudo_labels`)."""

    kind: str = field(default="exact", metadata={"choices": LABEL_MODELS})
    # Annotation resolution relative to the image: an annotator working on a 0.5× downscaled view.
    scale: float = field(default=1.0, metadata={"min": 0.1, "max": 1.0})
    # Polygon simplification tolerance (cv2.approxPolyDP), in annotation pixels.
    epsilon_px: float = field(default=1.5, metadata={"min": 0.0, "max": 20.0})
    # Width of the 255 ignore band on each side of a floor/obstacle boundary, in image pixels (VOC: ~2.5).
    ignore_px: int = field(default=1, metadata={"min": 0, "max": 4})
    # Obstacle parts thinner than this (image pixels) are painted with a brush of this width, or missed.
    brush_px: float = field(default=3.0, metadata={"min": 0.0, "max": 32.0})
    # Probability that a thin part (a chair/table leg component thinner than brush_px) is missed.
    miss_prob: float = field(default=0.5, metadata={"min": 0.0, "max": 1.0})
    # pseudo only: the teacher method (its shipped weights, or one of the evaluated models).
    teacher: str = "ncl"
    # pseudo only: pixels whose teacher probability of its predicted class is below this become 255.
    # Two classes: the predicted class always has probability >= 0.5, so 0.5 ignores nothing.
    confidence: float = field(default=0.8, metadata={"min": 0.5, "max": 1.0})

    def __post_init__(self):
        check_bounds(self)
        if not self.teacher:
            raise ConfigError("teacher must name a method, e.g. ncl")


def annotate(labels: np.ndarray, config: LabelModelConfig, rng: np.random.Generator) -> np.ndarray:
    """The support mask a ``config.kind`` annotator draws for one frame: uint8 [H, W] class ids
    (:mod:`envs.semantics`) → uint8 [H, W] with 1 = freespace, 0 = obstacle, 255 = ignore.

    ``exact`` is :func:`envs.semantics.freespace` bit for bit and draws nothing from ``rng``.
    ``polygon`` (module docstring) draws exactly one uniform per thin-class component, in a fixed
    order (:func:`thin_components`), so the same ``rng`` state gives the same annotation and
    the draws of one component do not depend on the others' widths. ``pseudo`` needs a
    teacher model: use :func:`ncl.labels.pseudo_labels`.
    """
    labels = np.asarray(labels)
    if labels.ndim != 2 or not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"annotate needs one H×W integer class-id image, got {labels.dtype} {list(labels.shape)}")
    if config.kind == "exact":
        return semantics.freespace(labels)
    if config.kind == "pseudo":
        raise ConfigError(
            "pseudo labels need a teacher model: use ncl.labels.pseudo_labels (the evaluation does so "
            "when labels.kind = 'pseudo')"
        )
    if config.kind != "polygon":
        raise ConfigError(f"kind = {config.kind!r} is not one of: {', '.join(LABEL_MODELS)}")
    return _polygon(labels, config, rng)


def thin_components(labels: np.ndarray) -> list[tuple[int, np.ndarray, int]]:
    """The connected components (8-connectivity) of each thin class, as ``(class id, pixel mask,
    width)`` in a fixed order: :data:`envs.semantics.THIN_CLASSES` order, then OpenCV's component
    order (raster order of each component's first pixel).

    The width is the component's thickness along its thinner axis: the smaller of its longest
    horizontal run (the width of a standing leg) and its longest vertical run (the height of a
    lying rail) of pixels. It is exact for the upright legs a forward camera sees, and it is
    not inflated by a leg's length or by two legs that touch in the image (a rectangle fitted
    around a "V" of two legs would be wide).
    """
    out = []
    for cid in semantics.THIN_CLASSES:
        part = (labels == cid).astype(np.uint8)
        if not part.any():
            continue
        n, comp, stats, _ = cv2.connectedComponentsWithStats(part, connectivity=8)
        for i in range(1, n):
            x, y, w, h = (int(v) for v in stats[i, :4])
            crop = comp[y : y + h, x : x + w] == i
            mask = np.zeros(labels.shape, bool)
            mask[y : y + h, x : x + w] = crop
            out.append((cid, mask, min(_longest_run(crop), _longest_run(crop.T))))
    return out


def _longest_run(m: np.ndarray) -> int:
    """The longest run of True along the rows of a 2-D boolean array (0 if none)."""
    padded = np.pad(m.astype(np.int8), ((0, 0), (1, 1)))
    d = np.diff(padded, axis=1)
    starts, ends = np.nonzero(d == 1), np.nonzero(d == -1)  # row-major: runs pair up in order
    return int((ends[1] - starts[1]).max()) if len(starts[1]) else 0


def _polygon(labels: np.ndarray, config: LabelModelConfig, rng: np.random.Generator) -> np.ndarray:
    h, w = labels.shape
    floor = labels == semantics.FLOOR
    # (a) Thin parts: one uniform per component whatever its width, so that a different brush
    # or miss probability changes only the components it concerns (coupled draws).
    brushed = np.zeros((h, w), bool)
    for _, part, width in thin_components(labels):
        missed = rng.random() < config.miss_prob
        if width < config.brush_px:
            floor |= part  # the floor polygon runs across every thin part; kept ones are brushed back
            if not missed:
                brushed |= part
    # (b) The floor polygon at the annotator's resolution.
    out = _polygon_fill(floor.astype(np.uint8), config.scale, config.epsilon_px)
    if brushed.any():
        out[_stroke(brushed, config.brush_px)] = 0
    # (c) The ignore band: a (2k+1)² window holding both classes. (OpenCV's morphology border
    # value is neutral, so the image edge is no boundary.)
    if config.ignore_px > 0:
        k = 2 * config.ignore_px + 1
        band = cv2.morphologyEx(out, cv2.MORPH_GRADIENT, np.ones((k, k), np.uint8)) > 0
        out[band] = IGNORE
    return out


def _polygon_fill(mask: np.ndarray, scale: float, epsilon: float) -> np.ndarray:
    """The 0/1 mask redrawn from its simplified outlines at ``scale`` × the image resolution."""
    h, w = mask.shape
    small = mask
    if scale < 1.0:
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        # INTER_AREA averages the pixels an annotation pixel covers; a tie (half floor) goes to
        # obstacle, the conservative reading of a pixel half covered by an obstacle.
        small = (cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.5).astype(np.uint8)
    # RETR_CCOMP: outer outlines of floor regions and their holes (obstacles inside the floor),
    # two levels; an island of floor inside a hole is again an outer outline. Filled together
    # with fillPoly's even-odd rule, holes stay obstacle at any nesting. Without simplification
    # this redraws the mask exactly (outlines run through the boundary pixels, which fillPoly
    # includes).
    contours, _ = cv2.findContours(small, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if epsilon > 0:
        contours = [cv2.approxPolyDP(c, epsilon, True) for c in contours]
    drawn = np.zeros_like(small)
    if contours:
        cv2.fillPoly(drawn, list(contours), 1)
    if drawn.shape != (h, w):
        drawn = cv2.resize(drawn, (w, h), interpolation=cv2.INTER_NEAREST)
    return drawn


def _stroke(part: np.ndarray, brush_px: float) -> np.ndarray:
    """The pixels a brush ``brush_px`` wide paints along ``part``: within (brush_px − 1) / 2 of it,
    so a 1-px leg becomes a ``brush_px``-wide stroke centred on it (never narrower than the part).

    Wider than the leg on purpose: that is how a brush covers it, and the stroke's centre then
    survives a 1-px ignore band (a bare 1-px leg would be all band)."""
    radius = (brush_px - 1.0) / 2.0
    if radius <= 0:
        return part
    dist = cv2.distanceTransform((~part).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist <= radius + 1e-6


def label_stats(annotated: np.ndarray, labels: np.ndarray) -> dict:
    """How an annotated mask (0/1/255, any shape) differs from the exact labels (class ids, same shape).

    * ``ignore_fraction`` — share of all pixels that are 255 (the ignore band, reported apart);
    * ``error_fraction`` — share of the other pixels whose label differs from the exact freespace
      mask (NaN if every pixel is ignored);
    * ``thin_missed_fraction`` — share of the exact thin-class pixels labelled 1, i.e. drawn as
      floor (NaN if the labels hold no thin pixel).

    The counts behind them come too (``pixels``, ``ignored``, ``errors``, ``thin``, ``thin_missed``),
    so figures over many frames can be pooled pixel-weighted.
    """
    annotated, labels = np.asarray(annotated), np.asarray(labels)
    if annotated.shape != labels.shape:
        raise ValueError(f"annotated {list(annotated.shape)} and labels {list(labels.shape)} differ in shape")
    exact = semantics.freespace(labels)
    ignored = annotated == IGNORE
    thin = np.isin(labels, semantics.THIN_CLASSES)
    counts = {
        "pixels": int(annotated.size),
        "ignored": int(ignored.sum()),
        "errors": int(((annotated != exact) & ~ignored).sum()),
        "thin": int(thin.sum()),
        "thin_missed": int((thin & (annotated == 1)).sum()),
    }
    return {**fractions(counts), **counts}


def fractions(counts: dict) -> dict:
    """``ignore_fraction``, ``error_fraction`` and ``thin_missed_fraction`` of :func:`label_stats`'
    counts (summed over frames, or of one frame)."""
    nan = float("nan")
    labelled = counts["pixels"] - counts["ignored"]
    return {
        "ignore_fraction": counts["ignored"] / counts["pixels"] if counts["pixels"] else nan,
        "error_fraction": counts["errors"] / labelled if labelled else nan,
        "thin_missed_fraction": counts["thin_missed"] / counts["thin"] if counts["thin"] else nan,
    }
