"""The robot's sensors: a front RGB camera with exact labels, and a 360-beam 1D lidar.

Conventions (also written into every dataset manifest):

- Robot base frame: x forward, y left, z up; origin at the footprint centre on the floor.
- Camera frame: OpenCV (x right, y down, z forward). Intrinsics are in pixel-index
  coordinates (the centre of the top-left pixel is (0, 0)).
- Lidar beam ``i`` points at bearing ``angle_min + i * increment`` counter-clockwise from the
  robot's forward axis (by default ``2π i / num_beams``). No return (or a dropout) reads
  ``max_range`` with hit class ``void``.
- Misregistration: the lidar is physically mounted with a yaw offset and a small
  translation that the data does not tell — the paper's "unregistered" depth.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import importlib.util
import math
import os
import sys
from dataclasses import dataclass

import numpy as np

from envs import semantics as sem
from envs.bullet import p
from envs.camera_effects import Imager, downsample_labels, linear_depth
from envs.config import ConfigError
from envs.specs import CameraConfig, LidarConfig

# Label downsampling ties (supersampled renders): obstacles win over floor, thin legs over all.
_LABEL_PRIORITY = np.ones(32, dtype=np.int64)
_LABEL_PRIORITY[sem.FLOOR] = 0
_LABEL_PRIORITY[list(sem.THIN_CLASSES)] = 2


def supersampled_labels(labels: np.ndarray, factors: tuple[int, int]) -> np.ndarray:
    """Exact labels at the output resolution from a supersampled label render: each pixel takes
    its sub-pixels' majority class, except that a thin class (a chair or table leg) seen by any
    sub-pixel claims the pixel — a leg narrower than a pixel still occupies it, and the
    thin-obstacle metrics must not lose it to the floor around it."""
    out = downsample_labels(labels, factors, _LABEL_PRIORITY)
    fx, fy = factors
    blocks = labels.reshape(out.shape[0], fy, out.shape[1], fx)
    for cls in reversed(sem.THIN_CLASSES):  # the first thin class wins where both are seen
        out[(blocks == cls).any(axis=(1, 3))] = cls
    return out


@dataclass(frozen=True)
class Lighting:
    """Light for one render; ``color`` folds brightness and tint together."""

    direction: tuple[float, float, float] = (0.5, 0.3, 1.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.5
    specular: float = 0.05
    shadows: bool = False


#: PyBullet renderers a camera can use: the CPU TinyRenderer, or OpenGL through the EGL plug-in.
RENDERERS = ("tiny", "egl")


def _flush_libc() -> None:
    """Flush C's stdio buffers: on a pipe, C stdout is fully buffered, and text printed into the
    buffer while fd 1 pointed to /dev/null would otherwise come out later, on the real stdout."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no libc symbols (not Linux/glibc): nothing to flush
        pass


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level stdout (the EGL plug-in prints its GL strings there, which would corrupt a
    command's ``--json`` output)."""
    sys.stdout.flush()
    _flush_libc()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            try:
                yield
            finally:
                _flush_libc()  # what the plug-in printed goes to /dev/null, not to the real stdout later
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def load_egl(client: int) -> bool:
    """Load PyBullet's EGL renderer plug-in (headless OpenGL: a GPU's driver, or Mesa's llvmpipe
    on the CPU) into ``client``; False where it cannot load."""
    spec = importlib.util.find_spec("eglRenderer")
    try:
        with _quiet_stdout():
            if spec is not None and spec.origin:
                plugin = p.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=client)
            else:
                plugin = p.loadPlugin("eglRendererPlugin", physicsClientId=client)
    except Exception:  # noqa: BLE001 - pybullet raises a bare error where the library is missing
        return False
    return plugin >= 0


@functools.cache
def egl_available() -> bool:
    """Whether the EGL plug-in loads on this machine (tried once per process, in a scratch client)."""
    client = p.connect(p.DIRECT)
    try:
        return load_egl(client)
    finally:
        disconnect(client)


def disconnect(client: int) -> None:
    """Disconnect ``client`` (quietly: the EGL plug-in says goodbye on stdout)."""
    with _quiet_stdout():
        p.disconnect(client)


class Camera:
    """Renders RGB and per-pixel class labels with PyBullet's CPU TinyRenderer, or with OpenGL
    through the EGL plug-in (``renderer="egl"``, loaded into the client by the caller:
    :func:`load_egl`). Both rasterise the same scene; their pixels differ slightly (shading,
    anti-aliasing of edges), so figures are comparable only within one renderer.

    With a supersampling imaging pipeline the render is ``supersample`` times larger and the
    :class:`~envs.camera_effects.Imager` integrates it into the output pixels (a 1-cm leg becomes
    a blended, partly visible column); labels take the majority class of each pixel's sub-pixels.
    """

    def __init__(self, client: int, config: CameraConfig | None = None, renderer: str = "tiny"):
        if renderer not in RENDERERS:
            raise ConfigError(f"renderer = {renderer!r} is not one of: {', '.join(RENDERERS)}")
        self.client, self.renderer = client, renderer
        self._quiet = False  # inside _quiet_stdout already
        self.config = config or CameraConfig()
        c = self.config
        self._proj = p.computeProjectionMatrixFOV(c.vfov_deg, c.width / c.height, c.near, c.far)
        T = c.extrinsics
        self._eye_b, self._fwd_b, self._up_b = T[:3, 3], T[:3, 2], -T[:3, 1]
        self.imager = Imager(c.imaging, c.intrinsics, T) if c.imaging.enabled else None

    def reset(self) -> None:
        """A new drive: the imaging state (auto exposure) starts over."""
        if self.imager is not None:
            self.imager.reset()

    def view_matrix(self, x: float, y: float, yaw: float) -> list[float]:
        """OpenGL view matrix for the robot at planar pose (x, y, yaw)."""
        cy, sy = math.cos(yaw), math.sin(yaw)
        R = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        eye = R @ self._eye_b + np.array([x, y, 0.0])
        return p.computeViewMatrix(eye.tolist(), (eye + R @ self._fwd_b).tolist(), (R @ self._up_b).tolist())

    def render(
        self,
        pose: tuple[float, float, float],
        light: Lighting,
        label_lut: np.ndarray,
        ceiling_rgb: tuple[int, int, int] = (200, 200, 200),
        rng: np.random.Generator | None = None,
        motion: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> tuple[np.ndarray, np.ndarray]:
        """Render (rgb uint8 H×W×3, labels uint8 H×W) from the robot at ``pose``.

        ``label_lut[body, link + 1]`` maps the segmentation buffer to class ids. Pixels that
        hit nothing look at the ceiling (buildings are closed), so they are labelled
        ``ceiling`` and filled with ``ceiling_rgb`` — cheaper than a ceiling body, which
        would also block the shadow light. ``rng`` adds sensor noise; ``motion`` is the robot's
        (v, ω, seconds since the previous frame), for motion blur and auto exposure.
        """
        c = self.config
        if self.imager is not None:
            return self._render_imaged(pose, light, label_lut, ceiling_rgb, rng, motion)
        _, _, rgba, _, seg = self._capture(c.width, c.height, pose, light)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(c.height, c.width, 4)[:, :, :3].copy()
        labels = decode_segmentation(np.asarray(seg).reshape(c.height, c.width), label_lut)
        # A vertical gradient on the ceiling: lit near the lamps, darker towards the walls.
        mask = labels == sem.CEILING
        if mask.any():
            rows = np.linspace(1.0, 0.8, c.height, dtype=np.float32)[:, None, None]
            ceiling = np.clip(np.asarray(ceiling_rgb, np.float32) * rows, 0, 255).astype(np.uint8)
            rgb[mask] = np.broadcast_to(ceiling, rgb.shape)[mask]
        if rng is not None and c.noise_std > 0:
            img = rgb.astype(np.float32)
            img += c.noise_std * rng.standard_normal(img.shape, dtype=np.float32)
            rgb = np.clip(img, 0, 255, out=img).astype(np.uint8)
        return np.ascontiguousarray(rgb), labels

    def _capture(self, width: int, height: int, pose, light: Lighting):
        """PyBullet's (width, height, rgba, depth buffer, segmentation) at this resolution."""
        if self.renderer == "egl" and not self._quiet:  # the plug-in prints its GL vendor now and then
            self._quiet = True
            try:
                with _quiet_stdout():
                    return self._capture(width, height, pose, light)
            finally:
                self._quiet = False
        return p.getCameraImage(
            width,
            height,
            self.view_matrix(*pose),
            self._proj,
            renderer=p.ER_BULLET_HARDWARE_OPENGL if self.renderer == "egl" else p.ER_TINY_RENDERER,
            shadow=int(light.shadows),
            lightDirection=list(light.direction),
            lightColor=list(light.color),
            lightAmbientCoeff=light.ambient,
            lightDiffuseCoeff=light.diffuse,
            lightSpecularCoeff=light.specular,
            flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            physicsClientId=self.client,
        )

    def _render_imaged(self, pose, light, label_lut, ceiling_rgb, rng, motion):
        c, f = self.config, self.config.imaging.factors
        w, h = c.width * f[0], c.height * f[1]
        _, _, rgba, zbuf, seg = self._capture(w, h, pose, light)
        radiance = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].astype(np.float32)
        labels = decode_segmentation(np.asarray(seg).reshape(h, w), label_lut)
        mask = labels == sem.CEILING
        if mask.any():
            rows = np.linspace(1.0, 0.8, h, dtype=np.float32)[:, None, None]
            ceiling = np.asarray(ceiling_rgb, np.float32) * rows
            radiance[mask] = np.broadcast_to(ceiling, radiance.shape)[mask]
        v, omega, dt = motion
        depth = linear_depth(np.asarray(zbuf, dtype=np.float32).reshape(h, w), c.near, c.far)
        rgb = self.imager(radiance, depth_m=depth, v=v, omega=omega, dt=dt, rng=rng)
        return np.ascontiguousarray(rgb), supersampled_labels(labels, f)


def lookup_class(label_lut: np.ndarray, body: np.ndarray, link1: np.ndarray) -> np.ndarray:
    """``label_lut[body, link + 1]``, with ids outside the table reading ``void``."""
    known = (body >= 0) & (body < label_lut.shape[0]) & (link1 >= 0) & (link1 < label_lut.shape[1])
    out = np.full(np.shape(body), sem.VOID, dtype=np.uint8)
    out[known] = label_lut[body[known], link1[known]]
    return out


def decode_segmentation(seg: np.ndarray, label_lut: np.ndarray) -> np.ndarray:
    """Class ids from PyBullet's object+link segmentation buffer (background → ceiling)."""
    background = seg < 0
    safe = np.where(background, 0, seg)
    labels = lookup_class(label_lut, safe & ((1 << 24) - 1), safe >> 24)  # >> 24: link index + 1
    labels[background] = sem.CEILING
    return labels


def footprint_exit_distance(
    angles: np.ndarray, origin: tuple[float, float], half_length: float, half_width: float
) -> np.ndarray:
    """Distance along each beam from ``origin`` to the edge of the robot's footprint box.

    Rays start just beyond it so the lidar never sees its own chassis or mast.
    """
    dx, dy = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(np.abs(dx) > 1e-9, (np.sign(dx) * half_length - origin[0]) / dx, np.inf)
        ty = np.where(np.abs(dy) > 1e-9, (np.sign(dy) * half_width - origin[1]) / dy, np.inf)
    return np.minimum(tx, ty)


def reported_bins(native_deg: np.ndarray, config: LidarConfig) -> np.ndarray:
    """The reported beam each native bearing (degrees, nominal mount) falls into; -1 outside the scan."""
    inc = config.increment_deg
    k = np.rint((native_deg - config.angle_min_deg) / inc).astype(np.int64)
    if config.full_circle:
        return k % config.num_beams
    return np.where((k >= 0) & (k < config.num_beams), k, -1)


def return_probability(
    ranges: np.ndarray, classes: np.ndarray, cos_incidence: np.ndarray, rated_range_m: float
) -> np.ndarray:
    """Probability that a beam hitting class ``classes`` at ``ranges`` m, with the cosine of the
    angle between the beam and the surface normal ``cos_incidence``, returns an echo.

    Received power is the surface's diffuse reflectivity times cos θ plus its mirror lobe
    (cos²⁰ θ: only near normal incidence), over the squared range, relative to a white (0.9)
    target at the datasheet's ``rated_range_m``. Detection rises steeply around it,
    ``1 / (1 + (2P)⁻⁴)``: 94 % at the rated power, 50 % at half of it — so dark legs drop out
    far away and every surface at grazing incidence.
    """
    r = np.maximum(np.where(np.isfinite(ranges), ranges, rated_range_m), 1e-3)
    cos = np.clip(cos_incidence, 0.0, 1.0)
    echo = sem.LIDAR_REFLECTIVITY[classes] * cos + sem.LIDAR_SPECULAR[classes] * cos**20
    power = echo / 0.9 * (rated_range_m / r) ** 2
    with np.errstate(divide="ignore"):
        return 1.0 / (1.0 + (2.0 * power) ** -4.0)


class Lidar:
    """Casts the scanner's beams in one horizontal plane with ``rayTestBatch``.

    :meth:`scan` is an instantaneous scan from one pose; :meth:`revolution` is a full model of a
    rotating scanner (:class:`~envs.specs.LidarConfig`): native beams at their own time and pose, a
    random phase per revolution, a beam footprint of several sub-rays, mixed pixels at edges,
    surface- and incidence-dependent returns, range noise, resampled to the reported beams.
    An ``ideal`` config takes the simple path of :meth:`scan` unchanged.
    """

    def __init__(
        self, client: int, config: LidarConfig | None = None, footprint_half: tuple[float, float] = (0.35, 0.30)
    ):
        self.client = client
        self.config = config or LidarConfig()
        self.footprint_half = footprint_half
        self.yaw_offset = 0.0
        self.offset_xy = (0.0, 0.0)
        self._update_geometry()

    def set_misregistration(self, yaw_offset_rad: float, offset_xy: tuple[float, float]) -> None:
        """Set the true mount error (unknown to the data consumer)."""
        self.yaw_offset, self.offset_xy = float(yaw_offset_rad), (float(offset_xy[0]), float(offset_xy[1]))
        self._update_geometry()

    def _update_geometry(self) -> None:
        c = self.config
        self._origin_b = np.array([c.mount_xy[0] + self.offset_xy[0], c.mount_xy[1] + self.offset_xy[1]])
        self._angles_b = c.angles + self.yaw_offset
        self._start = self._starts(self._angles_b)
        # The native scanner: bearings (degrees, nominal mount) over its field of view, swept
        # counter-clockwise from behind (-180°, or -fov/2), so the front is mid-revolution.
        self._native_deg = -c.fov_deg / 2 + np.arange(c.native_beams) * c.native_step_deg
        self._native_step = c.native_step_deg

    def _starts(self, angles_b: np.ndarray) -> np.ndarray:
        start = footprint_exit_distance(angles_b, tuple(self._origin_b), *self.footprint_half) + 0.01
        return np.maximum(start, self.config.min_range)

    @property
    def native_beams(self) -> int:
        """Beams per revolution of the scanner (before resampling to the reported beams)."""
        return len(self._native_deg)

    def scan(
        self, pose: tuple[float, float, float], label_lut: np.ndarray, rng: np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(ranges float32 [num_beams], hit classes uint8 [num_beams]) from the robot at ``pose``.

        An ``ideal`` config casts one thin ray per reported beam; any other is one revolution
        taken at rest at ``pose`` (:meth:`revolution`).
        """
        c = self.config
        if not c.ideal:
            n = self.native_beams
            poses = np.broadcast_to(np.asarray(pose, dtype=np.float64), (n, 3))
            return self.revolution(poses, label_lut, rng)
        x, y, yaw = pose
        cy, sy = math.cos(yaw), math.sin(yaw)
        ox = x + cy * self._origin_b[0] - sy * self._origin_b[1]
        oy = y + sy * self._origin_b[0] + cy * self._origin_b[1]
        a = self._angles_b + yaw
        d = np.stack([np.cos(a), np.sin(a)], axis=1)
        origin = np.array([ox, oy])
        starts = origin + d * self._start[:, None]
        ends = origin + d * c.max_range
        z = np.full((c.num_beams, 1), c.height)
        hits = p.rayTestBatch(
            np.hstack([starts, z]).tolist(), np.hstack([ends, z]).tolist(), numThreads=1, physicsClientId=self.client
        )
        body = np.array([h[0] for h in hits])
        link = np.array([h[1] for h in hits])
        frac = np.array([h[2] for h in hits])
        hit = body >= 0
        ranges = np.where(hit, self._start + frac * (c.max_range - self._start), c.max_range)
        classes = np.full(c.num_beams, sem.VOID, dtype=np.uint8)
        if hit.any():
            classes[hit] = lookup_class(label_lut, body[hit], link[hit] + 1)
        if rng is not None:
            if c.noise_std > 0:
                ranges = ranges + np.where(hit, rng.normal(0.0, c.noise_std, c.num_beams), 0.0)
            if c.dropout > 0:
                drop = rng.random(c.num_beams) < c.dropout
                ranges = np.where(drop, c.max_range, ranges)
                classes[drop] = sem.VOID
        return np.clip(ranges, c.min_range, c.max_range).astype(np.float32), classes

    def beam_times(self, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(native bearings in degrees, each beam's share of the revolution in [0, 1)) of one
        revolution, with its random phase (``phase_jitter``, drawn from ``rng``)."""
        c = self.config
        phase = float(rng.uniform(0.0, self._native_step)) if (rng is not None and c.phase_jitter) else 0.0
        bearings = self._native_deg + phase
        return bearings, (bearings + c.fov_deg / 2) / 360.0

    def revolution(
        self,
        poses: np.ndarray,
        label_lut: np.ndarray,
        rng: np.random.Generator | None = None,
        bearings_deg: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One revolution: native beam ``j`` fired from ``poses[j]`` (x, y, yaw), reported as
        (ranges float32 [num_beams], hit classes uint8 [num_beams]).

        ``bearings_deg`` are the native bearings (from :meth:`beam_times`; default: this
        revolution's, drawn now). Without ``rng`` there is no noise, no dropout and no phase.
        """
        c = self.config
        if bearings_deg is None:
            bearings_deg, _ = self.beam_times(rng)
        n, s = len(bearings_deg), c.sub_rays
        poses = np.asarray(poses, dtype=np.float64)
        # Sub-rays across the beam's divergence cone, centred on the beam.
        spread = (np.arange(s) - (s - 1) / 2) * (c.divergence_mrad * 1e-3 / max(s - 1, 1)) if s > 1 else np.zeros(1)
        beam_b = np.radians(bearings_deg) + self.yaw_offset  # physical bearing in the base frame
        angles_b = (beam_b[:, None] + spread[None, :]).ravel()
        start = self._starts(angles_b)
        pose = np.repeat(poses, s, axis=0)
        cy, sy = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        origin = np.stack(
            [
                pose[:, 0] + cy * self._origin_b[0] - sy * self._origin_b[1],
                pose[:, 1] + sy * self._origin_b[0] + cy * self._origin_b[1],
            ],
            axis=1,
        )
        a = angles_b + pose[:, 2]
        d = np.stack([np.cos(a), np.sin(a)], axis=1)
        z = np.full((len(a), 1), c.height)
        hits = p.rayTestBatch(
            np.hstack([origin + d * start[:, None], z]).tolist(),
            np.hstack([origin + d * c.max_range, z]).tolist(),
            numThreads=1,
            physicsClientId=self.client,
        )
        body = np.fromiter((h[0] for h in hits), np.int64, len(hits))
        link = np.fromiter((h[1] for h in hits), np.int64, len(hits))
        frac = np.fromiter((h[2] for h in hits), np.float64, len(hits))
        normal = np.array([h[4][:2] for h in hits], dtype=np.float64).reshape(-1, 2)
        hit = body >= 0
        rng_sub = np.where(hit, start + frac * (c.max_range - start), np.inf)
        cls = np.full(len(hits), sem.VOID, dtype=np.uint8)
        if hit.any():
            cls[hit] = lookup_class(label_lut, body[hit], link[hit] + 1)
        if c.surface_returns:
            p_detect = return_probability(rng_sub, cls, np.abs(np.sum(d * normal, axis=1)), c.rated_range_m)
            u = rng.random(len(hits)) if rng is not None else np.full(len(hits), 0.5)  # no rng: the likely outcome
            hit &= u < p_detect
            rng_sub = np.where(hit, rng_sub, np.inf)
        ranges, classes = self._combine(rng_sub.reshape(n, s), cls.reshape(n, s))
        if rng is not None:
            got = np.isfinite(ranges)
            sigma = c.noise_std + c.noise_rel * np.where(got, ranges, 0.0)
            if c.noise_std > 0 or c.noise_rel > 0:
                ranges = ranges + np.where(got, rng.standard_normal(n) * sigma, 0.0)
            if c.dropout > 0:
                drop = rng.random(n) < c.dropout
                ranges = np.where(drop, np.inf, ranges)
        return self._resample(bearings_deg, ranges, classes)

    def _combine(self, ranges: np.ndarray, classes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One range per beam from its sub-rays ([n, s], inf = no return): mixed pixels at edges."""
        c = self.config
        got = np.isfinite(ranges)
        any_hit = got.any(axis=1)
        near = np.where(any_hit, np.min(ranges, axis=1), np.inf)
        far = np.where(any_hit, np.max(np.where(got, ranges, -np.inf), axis=1), np.inf)
        # Sub-rays without a return carry no energy; the beam's range is the mean of those that
        # returned unless they straddle an edge (spread over mixed_gap_m).
        mean = np.where(any_hit, np.sum(np.where(got, ranges, 0.0), axis=1) / np.maximum(got.sum(axis=1), 1), np.inf)
        spread = np.zeros(len(ranges))
        spread[any_hit] = far[any_hit] - near[any_hit]
        edge = spread > c.mixed_gap_m
        if c.mixed_pixels == "none":
            out = np.where(edge, near, mean)
        elif c.mixed_pixels == "drop":
            out = np.where(edge, np.inf, mean)
        else:  # blend: the phantom point between the surfaces
            out = mean
        # The class of the sub-ray nearest the reported range (a blended point between a leg and
        # the wall takes the nearer surface's class).
        pick = np.argmin(np.abs(np.where(got, ranges, np.inf) - np.where(np.isfinite(out), out, 0.0)[:, None]), axis=1)
        cls = np.where(np.isfinite(out), classes[np.arange(len(out)), pick], sem.VOID).astype(np.uint8)
        return out, cls

    def _resample(self, bearings_deg: np.ndarray, ranges: np.ndarray, classes: np.ndarray):
        """Native beams → reported beams: each reported bin keeps its nearest return."""
        c = self.config
        k = reported_bins(bearings_deg, c)
        keep = (k >= 0) & np.isfinite(ranges)
        out = np.full(c.num_beams, np.inf)
        cls = np.full(c.num_beams, sem.VOID, dtype=np.uint8)
        kk, rr, cc = k[keep], ranges[keep], classes[keep]
        np.minimum.at(out, kk, rr)
        # each bin's class: that of a native beam holding the bin's minimum (the first in beam order)
        nearest = rr == out[kk]
        first = np.unique(kk[nearest], return_index=True)[1]
        cls[kk[nearest][first]] = cc[nearest][first]
        beyond = ~np.isfinite(out) | (out >= c.max_range)
        cls[beyond] = sem.VOID
        ranges_out = np.where(beyond, c.max_range, np.clip(out, c.min_range, c.max_range))
        return ranges_out.astype(np.float32), cls
