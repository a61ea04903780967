"""Image formation of a real robot camera on top of an ideal render — pure numpy/OpenCV, no PyBullet.

PyBullet's TinyRenderer gives a point-sampled, noise-free, infinitely short exposure: thin
chair legs alias or vanish, nothing blurs when the robot turns, and every frame is exposed
alike. A real USB/GigE robot camera integrates light over each pixel's area and over the
exposure time, meters its exposure with a lag, loses light towards the corners, adds photon
and read noise, quantises to 8 bit and (over ROS) ships JPEG. :class:`Imager` applies these
effects in that physical order to one frame; each step is also a pure function here.

Conventions (as :mod:`envs.specs`): robot base frame x forward, y left, z up; camera frame
OpenCV (x right, y down, z forward); intrinsics in pixel-index coordinates (the centre of the
top-left pixel is (0, 0)); flow ``[..., 0]`` is along columns (u), ``[..., 1]`` along rows (v).
Depth is the z coordinate in the camera frame (what an OpenGL depth buffer encodes), not the
distance along the ray.

Simplification: the renderer's 8-bit values are treated as linear radiance (no gamma), so
blur, vignetting, gain and shot noise act on them directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from envs.config import check_bounds

# Rec. 601 luma weights (R, G, B): what camera auto-exposure metering approximates.
_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float64)
_MAX_CLASSES = 32  # downsample_labels packs class ids into a 32-wide count table


@dataclass(frozen=True)
class ImagingConfig:
    """Switches and parameters of the camera effects; the defaults turn every effect off (the ideal
    point-sampled, noise-free camera the simulator always had)."""

    supersample: int = field(default=1, metadata={"min": 1, "max": 8})  # render at factor× and area-downsample
    # False: supersample columns only (render W·f × H). The thin structures a robot must see — chair
    # and table legs — are vertical, so horizontal integration blends them as a real pixel does at
    # about half the render cost of f×f (benchmarks/bench_sensors.py).
    supersample_vertical: bool = True
    exposure_s: float = field(default=0.0, metadata={"min": 0.0, "max": 0.2})  # motion-blur exposure; 0 = none
    blur_samples: int = field(default=5, metadata={"min": 2, "max": 32})  # taps along the motion path
    auto_exposure: bool = False
    ae_target: float = field(default=0.45, metadata={"min": 0.05, "max": 0.95})  # mean luma, fraction of full scale
    ae_time_constant_s: float = field(default=0.5, metadata={"min": 0.01, "max": 60.0})  # first-order lag of AE
    ae_min_gain: float = field(default=0.25, metadata={"min": 0.01, "max": 1.0})
    ae_max_gain: float = field(default=4.0, metadata={"min": 1.0, "max": 64.0})
    vignetting: float = field(default=0.0, metadata={"min": 0.0, "max": 1.0})  # light lost at the image corner
    full_well: float = field(default=0.0, metadata={"min": 0.0})  # photo-electrons at full scale; 0 = no shot noise
    read_noise: float = field(default=0.0, metadata={"min": 0.0, "max": 64.0})  # std in 8-bit levels
    jpeg_quality: int = field(default=0, metadata={"min": 0, "max": 100})  # JPEG round trip quality; 0 = off

    def __post_init__(self):
        check_bounds(self)

    @property
    def factors(self) -> tuple[int, int]:
        """(horizontal, vertical) supersampling factors."""
        return (self.supersample, self.supersample if self.supersample_vertical else 1)

    @property
    def enabled(self) -> bool:
        """Whether any effect is on (an ideal config makes :class:`Imager` a plain quantiser)."""
        return (
            self.supersample > 1
            or self.exposure_s > 0
            or self.auto_exposure
            or self.vignetting > 0
            or self.full_well > 0
            or self.read_noise > 0
            or self.jpeg_quality > 0
        )


IDEAL = ImagingConfig()
"""Every effect off: the point-sampled, noise-free render as it comes."""

# A typical indoor robot camera (UVC USB / GigE, small-pixel CMOS, ~80° lens, images over ROS):
# - supersample=2, columns only: chosen from benchmarks/bench_sensors.py (docs/results/sensors-bench.md):
#   2× columns blends a leg narrower than a pixel into a partly visible column (instead of the
#   all-or-nothing point sample) at 1.95× the ideal camera's cost, where 2×2 costs 3.4× and would
#   take the env step with NCL in the loop past twice the ideal one (measured 1.86× with columns).
# - exposure_s=0.02: indoor auto-exposure at 300–500 lux settles at 10–33 ms (33 ms is the frame period
#   at 30 fps, the cap most drivers use); 20 ms is mid-range.
# - auto_exposure=True: UVC and GigE cameras (usb_cam, RealSense RGB) ship with auto exposure on.
# - vignetting=0.3: wide lenses lose 20–40 % at the corners after the ISP's lens-shading correction
#   (plain cos^4 at this lens's ~46° corner field angle would lose ~75 %).
# - full_well=4000: small-pixel (1.4–3 µm) sensors hold 4–10 ke- at base gain, and the raised analog gain
#   indoors lowers the electrons per full scale; 4000 e- gives ~4 levels of shot noise at white.
# - read_noise=2.0: effective read + ADC noise at indoor gain, the 2 levels CameraConfig.noise_std used.
# - jpeg_quality=80: the default of ROS compressed_image_transport (jpeg_quality parameter).
REALISTIC = ImagingConfig(
    supersample=2,
    supersample_vertical=False,
    exposure_s=0.02,
    auto_exposure=True,
    vignetting=0.3,
    full_well=4000.0,
    read_noise=2.0,
    jpeg_quality=80,
)
"""The effects of a typical indoor robot camera (the reasoning of each number is in the source)."""


def scale_intrinsics(K: np.ndarray, factor: int) -> np.ndarray:
    """Intrinsics of the same camera at ``factor``× resolution, in pixel-index coordinates (pixel
    centres, so the principal point maps as ``(c + 0.5) * factor - 0.5``)."""
    S = np.array([[factor, 0, 0.5 * (factor - 1)], [0, factor, 0.5 * (factor - 1)], [0, 0, 1]], dtype=np.float64)
    return S @ np.asarray(K, dtype=np.float64)


def _factors(factor: int | tuple[int, int]) -> tuple[int, int]:
    return (factor, factor) if isinstance(factor, (int, np.integer)) else (int(factor[0]), int(factor[1]))


def area_downsample(img: np.ndarray, factor: int | tuple[int, int]) -> np.ndarray:
    """Average each ``factor``×``factor`` block (H·f×W·f[×C] → H×W[×C], cv2.INTER_AREA): a pixel integrates
    the light over its area, so a sub-pixel object shows at partial intensity instead of aliasing.
    ``factor`` may be (horizontal, vertical). uint8 stays uint8 (rounded), float stays float; factor 1
    returns the input itself."""
    fx, fy = _factors(factor)
    if fx == fy == 1:
        return img
    h, w = img.shape[:2]
    if min(fx, fy) < 1 or h % fy or w % fx:
        raise ValueError(f"image {w}x{h} is not a multiple of the supersampling factors {fx}x{fy}")
    out = cv2.resize(img, (w // fx, h // fy), interpolation=cv2.INTER_AREA)
    return out.reshape(h // fy, w // fx, *img.shape[2:])  # cv2 drops a single channel axis


def downsample_labels(
    labels: np.ndarray, factor: int | tuple[int, int], priority: np.ndarray | None = None
) -> np.ndarray:
    """Class-id image H·f×W·f → H×W where each pixel takes the most frequent class of its f×f block
    (``factor`` may be (horizontal, vertical)).

    Labels cannot be averaged, so the majority is the label of the light the pixel mostly saw. Ties go
    to the class with the higher ``priority[class]`` when given (e.g. obstacles over floor, so a thin leg
    is not erased), else to the lower class id; both are deterministic. Class ids must be below 32.
    """
    fx, fy = _factors(factor)
    if fx == fy == 1:
        return labels
    h, w = labels.shape
    if min(fx, fy) < 1 or h % fy or w % fx:
        raise ValueError(f"labels {w}x{h} are not a multiple of the supersampling factors {fx}x{fy}")
    n_cls = _MAX_CLASSES if priority is None else min(len(priority), _MAX_CLASSES)
    if labels.size and int(labels.max()) >= n_cls:
        raise ValueError(f"class id {int(labels.max())} out of range (below {n_cls} supported here)")
    oh, ow = h // fy, w // fx
    blocks = labels.reshape(oh, fy, ow, fx).transpose(0, 2, 1, 3).reshape(oh * ow, fx * fy)
    # One bincount over (pixel, class) pairs counts every block at once — no per-pixel loop.
    keys = np.arange(oh * ow, dtype=np.int64)[:, None] * _MAX_CLASSES + blocks.astype(np.int64)
    counts = np.bincount(keys.ravel(), minlength=oh * ow * _MAX_CLASSES).reshape(oh * ow, _MAX_CLASSES)
    ids = np.arange(_MAX_CLASSES)
    if priority is None:
        rank = _MAX_CLASSES - 1 - ids  # lower id ranks higher
    else:
        pri = np.full(_MAX_CLASSES, -np.inf)
        pri[:n_cls] = np.asarray(priority, dtype=np.float64)[:n_cls]
        order = np.lexsort((-ids, pri))  # ascending priority, then descending id: the winner comes last
        rank = np.empty(_MAX_CLASSES, dtype=np.int64)
        rank[order] = ids
    # Counts dominate (times 32), the rank (< 32) only breaks ties.
    score = counts * _MAX_CLASSES + rank[None, :]
    return score.argmax(axis=1).astype(labels.dtype).reshape(oh, ow)


def linear_depth(zbuffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """Metres (camera-frame z) from an OpenGL depth buffer in [0, 1] (PyBullet ``getCameraImage``'s depth),
    which stores a hyperbolic function of z: 0 at ``near``, 1 at ``far``."""
    d = np.asarray(zbuffer, dtype=np.float64)
    return (far * near / (far - (far - near) * d)).astype(np.float32)


def _base_motion(v: float, omega: float, dt: float) -> np.ndarray:
    """4×4 pose of the base frame after ``dt`` in the base frame before: a unicycle on a circular arc
    (exact for constant v and omega, any yaw)."""
    th = omega * dt
    if abs(th) < 1e-9:
        dx, dy = v * dt, 0.0
    else:
        r = v / omega
        dx, dy = r * math.sin(th), r * (1.0 - math.cos(th))
    c, s = math.cos(th), math.sin(th)
    M = np.eye(4)
    M[:2, :2] = [[c, -s], [s, c]]
    M[:2, 3] = dx, dy
    return M


def ego_flow(
    depth_m: np.ndarray, K: np.ndarray, cam_to_base: np.ndarray, v: float, omega: float, dt: float
) -> np.ndarray:
    """Pixel displacement (H×W×2: du, dv) of static scene points over ``dt`` seconds while the robot drives
    at ``v`` m/s along base x and turns at ``omega`` rad/s about base z (counter-clockwise = left).

    Each pixel is back-projected with its depth (camera-frame z, metres), moved rigidly by the inverse of
    the robot's motion (a static point moves by -(v + ω×P) relative to the robot, integrated exactly along
    the arc), and re-projected, so large yaw steps stay correct. Infinite depth gives the pure rotational
    flow; pixels with non-positive/NaN depth, or whose point ends behind the camera, get zero flow.
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    h, w = depth.shape
    K = np.asarray(K, dtype=np.float64)
    C = np.asarray(cam_to_base, dtype=np.float64)
    # Camera coordinates after the motion: P_c' = C^-1 M^-1 C P_c.
    A = np.linalg.inv(C) @ np.linalg.inv(_base_motion(v, omega, dt)) @ C
    u, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([u, vv, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T  # z = 1 rays
    valid = (np.isfinite(depth) & (depth > 0)) | np.isposinf(depth)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_d = np.where(valid, 1.0 / depth, 0.0)  # 1/inf = 0: a point at infinity only rotates
    # Divide P_c' by depth (projection is scale-free): A_R·ray + A_t/depth, finite even at infinity.
    q = rays @ A[:3, :3].T + inv_d[..., None] * A[:3, 3]
    z = q[..., 2]
    ok = valid & (z > 1e-9)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (q @ K.T)[..., :2] / z[..., None]
    flow = np.where(ok[..., None], uv - np.stack([u, vv], axis=-1), 0.0)
    return flow.astype(np.float32)


def motion_blur(img: np.ndarray, flow: np.ndarray, samples: int) -> np.ndarray:
    """Average of ``samples`` copies of ``img`` displaced by s·flow, with s at the midpoints of ``samples``
    equal steps across [-0.5, 0.5]: the box integral of the exposure, centred on the frame time (midpoints
    are the exact-weight quadrature of a box). ``flow`` is the displacement over the whole exposure.
    float32 in and out; the border replicates."""
    img = np.asarray(img, dtype=np.float32)
    h, w = img.shape[:2]
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    fx, fy = flow[..., 0].astype(np.float32), flow[..., 1].astype(np.float32)
    acc = np.zeros_like(img)
    for k in range(samples):
        s = (k + 0.5) / samples - 0.5
        if s == 0.0:
            acc += img
            continue
        # At time s the point seen at x in the frame sits at x + s·flow, so the image then is img(x - s·flow).
        acc += cv2.remap(img, gx - s * fx, gy - s * fy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return acc / np.float32(samples)


def vignette_mask(height: int, width: int, strength: float) -> np.ndarray:
    """Relative illumination H×W (float32): 1 - strength·r², r = 1 at the corner pixel centres — a smooth
    radial fall-off (the leading term of cos^4 and lens shading) losing ``strength`` at the corners."""
    cy, cx = (height - 1) / 2, (width - 1) / 2
    y, x = np.ogrid[:height, :width]
    r2 = ((x - cx) ** 2 + (y - cy) ** 2) / max(cx**2 + cy**2, 1e-12)
    return (1.0 - strength * r2).astype(np.float32)


def vignette(img: np.ndarray, strength: float) -> np.ndarray:
    """``img`` (float, H×W[×C]) darkened towards the corners by :func:`vignette_mask`; strength 0 returns it."""
    if strength == 0:
        return img
    m = vignette_mask(img.shape[0], img.shape[1], strength)
    return img * (m[..., None] if img.ndim == 3 else m)


def mean_luminance(img: np.ndarray) -> float:
    """Mean Rec. 601 luma of an RGB (H×W×3) or grey (H×W) image, in the image's units."""
    if img.ndim == 3:
        return float(img.reshape(-1, img.shape[-1]).mean(axis=0, dtype=np.float64) @ _LUMA)
    return float(img.mean(dtype=np.float64))


class AutoExposure:
    """Camera auto exposure as a gain with a first-order lag.

    The camera meters each frame it exposes, but that frame is already exposed with the previous setting:
    :meth:`update` returns the gain from before the update, then moves it toward the target with
    alpha = 1 - exp(-dt / tau). Walking from a dark corridor into a bright room thus over-exposes the first
    frames, decaying with time constant tau — the transient real cameras show.
    """

    def __init__(
        self,
        target: float = 0.45,
        time_constant_s: float = 0.5,
        min_gain: float = 0.25,
        max_gain: float = 4.0,
        full_scale: float = 1.0,
    ):
        """``target`` is the mean luma aimed at, as a fraction of ``full_scale`` (1 for 0..1 images, 255 for
        8-bit levels); the gain stays within [min_gain, max_gain]."""
        self.target = target
        self.time_constant_s = time_constant_s
        self.min_gain = min_gain
        self.max_gain = max_gain
        self.full_scale = full_scale
        self.gain = 1.0
        self._settle = False

    @classmethod
    def from_config(cls, cfg: ImagingConfig, full_scale: float = 1.0) -> AutoExposure:
        """The auto exposure that ``cfg`` describes."""
        return cls(cfg.ae_target, cfg.ae_time_constant_s, cfg.ae_min_gain, cfg.ae_max_gain, full_scale)

    def reset(self, gain: float | None = 1.0) -> None:
        """Start over at ``gain``; None settles on the next frame (a camera that has been running before the
        episode starts is already converged, so an episode does not open with an artificial transient)."""
        self._settle = gain is None
        self.gain = 1.0 if gain is None else float(gain)

    def gain_for(self, img: np.ndarray) -> float:
        """The gain that brings the *ungained* image's mean luma to the target, clipped to the gain range."""
        lum = mean_luminance(img) / self.full_scale
        return float(np.clip(self.target / max(lum, 1e-3), self.min_gain, self.max_gain))

    def update(self, img: np.ndarray, dt: float) -> float:
        """Meter the ungained ``img`` and return the gain to apply to it (the setting before this update)."""
        target = self.gain_for(img)
        if self._settle:
            self._settle = False
            self.gain = target
            return target
        applied = self.gain
        alpha = 1.0 - math.exp(-max(dt, 0.0) / self.time_constant_s)
        self.gain += alpha * (target - self.gain)
        return applied


def sensor_noise(img: np.ndarray, rng: np.random.Generator | None, full_well: float, read_noise: float) -> np.ndarray:
    """``img`` (float, 0..255 levels) plus photon shot noise and read noise, as one Gaussian draw.

    Shot noise is Poisson in the photo-electrons (signal_e = img/255·full_well); its Gaussian approximation
    has std 255·sqrt(signal_e)/full_well levels, i.e. variance img·255/full_well. Read noise adds variance
    read_noise². A zero parameter turns its part off; with both off (or no ``rng``) nothing is drawn and
    ``img`` comes back as is.
    """
    if rng is None or (full_well <= 0 and read_noise <= 0):
        return img
    var = np.float32(read_noise**2)
    if full_well > 0:
        var = np.maximum(img, 0).astype(np.float32) * np.float32(255.0 / full_well) + var
    std = np.sqrt(var)
    return img + std * rng.standard_normal(img.shape, dtype=np.float32)


def quantise(img: np.ndarray) -> np.ndarray:
    """8-bit levels of a float image: round to nearest, clip to [0, 255]."""
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def jpeg_roundtrip(rgb: np.ndarray, quality: int) -> np.ndarray:
    """``rgb`` (uint8 H×W×3) encoded as JPEG at ``quality`` and decoded again, as a ROS
    compressed_image_transport subscriber sees it; quality 0 returns the input."""
    if quality == 0:
        return rgb
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


class Imager:
    """Forms one camera frame from a supersampled ideal render, in physical order: pixel-area integration
    (area downsample) → motion blur over the exposure → vignetting → auto-exposure gain → saturation (clip)
    → shot + read noise → 8-bit quantisation → JPEG round trip.

    Holds the auto-exposure state across frames; call :meth:`reset` at episode start. Effects that are off
    draw nothing from the generator, so :data:`IDEAL` reproduces the old pipeline bit for bit.
    """

    def __init__(self, config: ImagingConfig, K: np.ndarray, cam_to_base: np.ndarray):
        """``K`` is the intrinsics at the *output* resolution (see :func:`scale_intrinsics` for the render's),
        ``cam_to_base`` the 4×4 camera-to-base transform (``CameraConfig.extrinsics``)."""
        self.config = config
        self.K = np.asarray(K, dtype=np.float64)
        self.cam_to_base = np.asarray(cam_to_base, dtype=np.float64)
        self.ae = AutoExposure.from_config(config, full_scale=255.0)
        self._vignette: np.ndarray | None = None  # cached per output shape: the mask is the same every frame
        self.reset()

    def reset(self) -> None:
        """Episode start: the auto exposure settles on the first frame."""
        self.ae.reset(None)

    @property
    def gain(self) -> float:
        """The auto-exposure gain the next frame starts from (1 when auto exposure is off)."""
        return self.ae.gain if self.config.auto_exposure else 1.0

    def __call__(
        self,
        radiance: np.ndarray,
        depth_m: np.ndarray | None = None,
        v: float = 0.0,
        omega: float = 0.0,
        dt: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """uint8 H×W×3 frame from ``radiance`` (H·f×W·f×3, 0..255 levels) and ``depth_m`` (H·f×W·f camera z,
        metres; needed only for motion blur) while the robot moves at ``v`` m/s and ``omega`` rad/s; ``dt`` is
        the time since the previous frame (drives the auto exposure); ``rng`` None means no sensor noise."""
        c = self.config
        f = c.factors
        img = area_downsample(np.asarray(radiance, dtype=np.float32), f)
        if c.exposure_s > 0 and (v != 0 or omega != 0):
            if depth_m is None:
                raise ValueError("motion blur needs the depth image")
            depth = area_downsample(np.asarray(depth_m, dtype=np.float32), f)
            flow = ego_flow(depth, self.K, self.cam_to_base, v, omega, c.exposure_s)
            img = motion_blur(img, flow, c.blur_samples)
        if c.vignetting > 0:
            if self._vignette is None or self._vignette.shape != img.shape[:2]:
                self._vignette = vignette_mask(img.shape[0], img.shape[1], c.vignetting)
            img = img * self._vignette[..., None]
        if c.auto_exposure:
            img = img * np.float32(self.ae.update(img, dt))
        img = np.clip(img, 0.0, 255.0)  # the pixel saturates before it is read out
        img = sensor_noise(img, rng, c.full_well, c.read_noise)
        return jpeg_roundtrip(quantise(img), c.jpeg_quality)
