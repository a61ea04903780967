"""ROS 1 / ROS 2 bags in and out: recorded robot data as an ncl-nav dataset, and a simulated
dataset as a bag — pure Python, with the ``rosbags`` library (no ROS installation).

**Import** (:func:`import_bags`, ``ncl-nav bag import``) reads ROS 1 ``.bag`` files and ROS 2 bag
directories (sqlite3 or mcap storage) and writes the project's own dataset format
(:mod:`envs.shards`), so :class:`ncl.data.FrameDataset`, ``dataset info`` and ``dataset preview``
read it as they read a generated one:

- images: ``sensor_msgs/msg/Image`` (:data:`RAW_ENCODINGS`; row padding by ``step`` is dropped) or
  ``sensor_msgs/msg/CompressedImage`` (JPEG or PNG, decoded by OpenCV); ``rgb`` is RGB.
- scans: ``sensor_msgs/msg/LaserScan``, resampled to the project's beam convention (:func:`resample_scan`:
  beam ``i`` at bearing 2πi/N counter-clockwise from the base's forward axis, rotated into the base
  frame by the base→laser transform when it is known — ``config["lidar"]["bearings_frame"]`` is then
  ``"base"``, else ``"laser"``, the scanner's own); a scan finer than N beams keeps each beam's nearest
  return, as the simulator does; no return reads ``max_range``, which must be finite (a scanner whose
  ``range_max`` is inf needs ``--max-range``).
- pairing: like ``message_filters.ApproximateTimeSynchronizer`` on ``header.stamp`` (:func:`pair_stamps`):
  each image takes the scan nearest in stamp within ``slop`` seconds (0: equal stamps only, as
  ``message_filters.TimeSynchronizer``'s exact policy pairs), each scan used once, the
  closer pair winning a conflict, pairs never crossing in time; ``scan_age`` = image stamp − scan
  stamp; header stamps must be set (bag receive time is not used). (ROS stamps a scan at its
  first beam, the simulator's ``scan_age`` counts from the last: for a rotating scanner the two differ
  by the sweep, ``scan_time``; the export stamps by ``scan_age`` so that a round trip recovers it.)
- optional: ``sensor_msgs/msg/CameraInfo`` (K), ``tf2_msgs/msg/TFMessage`` on ``/tf_static``
  (base→camera, base→laser; ROS 1's pre-tf2 ``tf/tfMessage``, the same definition, is read too, as
  on an old bag's ``/tf``, where a later transform of a frame replaces an earlier one),
  ``nav_msgs/msg/Odometry`` (``pose`` x, y, yaw and the twist (v, ω), interpolated at the image stamp),
  ``geometry_msgs/msg/Twist`` or ``TwistStamped`` commands (the last one before each frame; a plain
  Twist is timed by the bag's receive time). ``velocity`` is the command where a command topic is
  given, else the odometry's twist, else NaN.
- real data has no ground truth: ``labels`` and ``freespace`` hold 255 (not labelled),
  ``scan_class`` 0 (unknown).

The manifest's ``source`` section records where the data came from::

    {"kind": "rosbag", "importer_version": "1.0",
     "bags": [{"path", "sha256", "format": "ros1"|"ros2", "storage": "ros1"|"sqlite3"|"mcap"}],
     "topics": {"image", "image_type", "image_encoding", "scan", "camera_info", "odom", "cmd_vel",
                "cmd_vel_type", "tf_static"},
     "frames": {"base", "camera", "laser", "odom"},
     "slop": s, "options": {beams, max_range, every, start, end, frames_per_shard, camera_yaml},
     "sync": {"images", "images_in_window", "scans", "pairs", "frames", "dropped_images",
              "unused_scans", "first_stamp", "last_stamp",
              "dt": {"mean", "std", "max_abs", "histogram": {"edges", "counts"}}},
     "geometry": {"camera": G, "lidar": G, "intrinsics": "camera-yaml"|"camera_info"|"none"},
     "velocity": "cmd_vel"|"odom"|"none"}

with G one of ``camera-yaml``, ``tf_static`` or ``none``; ``config["geometry_known"]`` says whether
the camera's K and its mount are both known (what projecting masks onto the floor needs). A ROS 2
bag's ``sha256`` is that of its files' names and digests, in name order.

*The geometry file* (``camera_yaml``; YAML — read with ``ruamel.yaml``, which ``rosbags`` requires
— or ``.json`` / ``.toml``), every key optional::

    width: 640            # checked against the images
    height: 480
    K: [fx, 0, cx, 0, fy, cy, 0, 0, 1]     # 9 numbers or 3x3, pixel-index convention (OpenCV's)
    base_from_camera: [[...], ...]          # 4x4, camera = OpenCV optical frame (x right, y down, z forward)
                                            # or {xyz: [x, y, z], roll_deg, pitch_deg, yaw_deg} of the camera
                                            # body (x forward; pitch > 0 looks down), optical axes implied
    base_from_lidar: [[...], ...]           # 4x4, or {xyz: [x, y, z], roll_deg, pitch_deg, yaw_deg}

A ROS ``camera_calibration`` file (``image_width``, ``image_height``, ``camera_matrix``, ...) is read
too. The file wins over ``/tf_static`` and CameraInfo; without any geometry the dataset is still
written, and says so.

**Export** (:func:`export_bag`, ``ncl-nav dataset export-bag``) writes a dataset (a simulated one, or
an imported one) as a bag (ROS 1 for an ``out`` ending in ``.bag``, else a ROS 2 directory, unless
``format`` says): :data:`EXPORT_TOPICS`, frames stamped at the drive's control rate
(10 Hz × ``frame_every``), each scan at image stamp − ``scan_age`` plus an optional seeded jitter,
and optional decoy scans at their own rate, so that an import can be tested against a known pairing.

Everything is atomic: shards and bags are written under temporary names and renamed; an import
writes nothing before the bags have been read and checked, and resumes (shards under their final
names are complete and kept).
"""

from __future__ import annotations

import bisect
import contextlib
import hashlib
import heapq
import json
import math
import os
import re
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from envs import semantics as sem
from envs.config import ConfigError, check_bounds
from envs.shards import (
    MANIFEST,
    check_shard,
    load_manifest,
    read_meta,
    read_shard,
    shard_name,
    write_json_atomic,
    write_shard,
)

IMPORTER_VERSION = "1.0"
UNLABELLED = 255  # labels/freespace of a frame nobody labelled (the segmenters' ignore index)
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
SCAN = "sensor_msgs/msg/LaserScan"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
TF = "tf2_msgs/msg/TFMessage"
TF_ROS1 = "tf/msg/tfMessage"  # tf's message before tf2 (ROS 1 before Hydro): TF's definition, field for field

#: Raw image encodings read: bytes per pixel and the OpenCV conversion to RGB (None: already RGB).
RAW_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "rgb8": (3, None),
    "bgr8": (3, cv2.COLOR_BGR2RGB),
    "8UC3": (3, cv2.COLOR_BGR2RGB),  # no channel order given: OpenCV's, as cv_bridge assumes
    "rgba8": (4, cv2.COLOR_RGBA2RGB),
    "bgra8": (4, cv2.COLOR_BGRA2RGB),
    "8UC4": (4, cv2.COLOR_BGRA2RGB),
    "mono8": (1, cv2.COLOR_GRAY2RGB),
    "8UC1": (1, cv2.COLOR_GRAY2RGB),
    "yuv422": (2, cv2.COLOR_YUV2RGB_UYVY),  # ROS's yuv422 is UYVY
    "uyvy": (2, cv2.COLOR_YUV2RGB_UYVY),
    "yuv422_yuy2": (2, cv2.COLOR_YUV2RGB_YUYV),
    "yuyv": (2, cv2.COLOR_YUV2RGB_YUYV),
}

#: Topics :func:`export_bag` writes, by role.
EXPORT_TOPICS = {
    "image": "/camera/image_raw",
    "compressed": "/camera/image_raw/compressed",
    "camera_info": "/camera/camera_info",
    "scan": "/scan",
    "odom": "/odom",
    "tf_static": "/tf_static",
}
BASE_FRAME, CAMERA_LINK, CAMERA_OPTICAL, LASER_FRAME, ODOM_FRAME = (
    "base_link",
    "camera_link",
    "camera_optical_frame",
    "laser",
    "odom",
)
SIM_CONTROL_HZ = 10  # envs.world.World's control rate, which dataset generation records at
EXPORT_START_NS = 1_700_000_000 * 10**9  # a plausible epoch for the first exported frame
_DECOY_GUARD_S = 1e-3  # a decoy scan is at least this much farther from every image than its true scan
_LEG_WIDTH_BINS = 12  # envs.dataset.LEG_WIDTH_BINS (importing it would pull in the simulator)
_MIN_RANGE_FLOOR = 1e-3  # a scanner reporting range_min 0: drivers write 0 for "no return"

# The optical frame's axes (x right, y down, z forward) in a camera body frame (x forward, y left, z up).
_BODY_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0, 0, 0, 1.0]])


@dataclass(frozen=True, kw_only=True)
class BagImportConfig:
    """What to read from which bags, and how to turn it into frames (see the module docstring)."""

    bags: tuple[str, ...] = field(
        default=(),
        metadata={"positional": True, "nargs": "+", "help": "ROS 1 .bag files and/or ROS 2 bag directories"},
    )
    image_topic: str = field(
        default="/camera/image_raw", metadata={"help": "sensor_msgs/Image or CompressedImage topic"}
    )
    scan_topic: str = field(default="/scan", metadata={"help": "sensor_msgs/LaserScan topic"})
    camera_info_topic: str | None = field(default=None, metadata={"help": "sensor_msgs/CameraInfo topic (K)"})
    odom_topic: str | None = field(default=None, metadata={"help": "nav_msgs/Odometry topic (pose, twist)"})
    cmd_vel_topic: str | None = field(
        default=None, metadata={"help": "geometry_msgs/Twist or TwistStamped topic (the recorded commands)"}
    )
    tf_static_topic: str = field(default="/tf_static", metadata={"help": "static transforms (used if present)"})
    base_frame: str = field(default="base_link", metadata={"help": "the robot's base frame in /tf_static"})
    camera_yaml: str | None = field(
        default=None, metadata={"help": "camera-lidar geometry file (YAML/JSON/TOML: K, base_from_camera, ...)"}
    )
    beams: int = field(default=360, metadata={"min": 4, "max": 100000, "help": "beams per scan after resampling"})
    max_range: float | None = field(
        default=None, metadata={"min": 0.0, "help": "no-return range in metres (default: the first scan's range_max)"}
    )
    slop: float = field(
        default=0.05,
        metadata={"min": 0.0, "help": "max |image - scan stamp| of a pair, seconds (0: stamps must match exactly)"},
    )
    every: int = field(default=1, metadata={"min": 1, "help": "keep every n-th image-scan pair"})
    start: float | None = field(
        default=None, metadata={"min": 0.0, "help": "seconds after the first image stamp to start at"}
    )
    end: float | None = field(default=None, metadata={"min": 0.0, "help": "seconds after the first image to end at"})
    frames_per_shard: int = field(default=500, metadata={"min": 1, "help": "frames per shard"})

    def __post_init__(self):
        if isinstance(self.bags, str):  # one path given as a string
            object.__setattr__(self, "bags", (self.bags,))
        object.__setattr__(self, "bags", tuple(self.bags))
        check_bounds(self)  # slop >= 0: 0 pairs only equal stamps (message_filters' ExactTime policy)
        if self.max_range is not None and not (math.isfinite(self.max_range) and self.max_range > 0):
            raise ConfigError(
                f"max_range = {self.max_range} must be a positive number of metres (e.g. 5.0, the segmenter's)"
            )
        if self.start is not None and self.end is not None and self.end <= self.start:
            raise ConfigError(f"end = {self.end} must be after start = {self.start} (seconds after the first image)")
        for name in ("image_topic", "scan_topic", "base_frame", "tf_static_topic"):
            if not getattr(self, name):
                raise ConfigError(f"{name} must not be empty")


@dataclass(frozen=True, kw_only=True)
class BagExportConfig:
    """How to write a dataset as a bag (see :func:`export_bag`)."""

    format: str | None = field(
        default=None,
        metadata={
            "choices": ("ros1", "ros2"),
            "help": "bag format (default: ros1 for an --out ending in .bag, else ros2)",
        },
    )
    storage: str = field(
        default="sqlite3", metadata={"choices": ("sqlite3", "mcap"), "help": "ROS 2 storage plugin (not for ros1)"}
    )
    image_encoding: str = field(
        default="raw", metadata={"choices": ("raw", "jpeg"), "help": "raw rgb8 Image or JPEG CompressedImage"}
    )
    jpeg_quality: int = field(default=95, metadata={"min": 1, "max": 100, "help": "JPEG quality"})
    scan_jitter: float = field(
        default=0.0, metadata={"min": 0.0, "max": 10.0, "help": "uniform +- seconds added to each scan stamp"}
    )
    scan_rate: float = field(
        default=0.0, metadata={"min": 0.0, "max": 1000.0, "help": "decoy scans per second between frames (0: none)"}
    )
    seed: int = field(default=0, metadata={"min": 0, "help": "seed of the scan jitter"})

    def __post_init__(self):
        check_bounds(self)


# -- geometry ------------------------------------------------------------------------------------


def _rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rz(yaw) Ry(pitch) Rx(roll) (radians), ROS's fixed-axis roll-pitch-yaw."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def transform_matrix(translation, quaternion) -> np.ndarray:
    """4×4 transform from a translation (x, y, z) and a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in quaternion)
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = [float(v) for v in translation]
    return T


def quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method: stable for any angle)."""
    m = np.asarray(R, float)[:3, :3]
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2 * math.sqrt(tr + 1)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2 * math.sqrt(1 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2 * math.sqrt(1 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2 * math.sqrt(1 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s)
    return tuple(float(v) for v in q)


def _yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    return math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))


@dataclass(frozen=True)
class Geometry:
    """Camera and lidar geometry from a geometry file (module docstring); None where not given."""

    width: int | None = None
    height: int | None = None
    K: np.ndarray | None = None  # 3×3
    base_from_camera: np.ndarray | None = None  # 4×4, camera = OpenCV optical frame
    base_from_lidar: np.ndarray | None = None  # 4×4
    distortion_model: str | None = None
    distortion: tuple[float, ...] | None = None


_GEOMETRY_KEYS = ("width", "height", "K", "base_from_camera", "base_from_lidar")
_CALIBRATION_KEYS = (
    "image_width",
    "image_height",
    "camera_name",
    "camera_matrix",
    "distortion_model",
    "distortion_coefficients",
    "rectification_matrix",
    "projection_matrix",
)


def _read_document(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"cannot read the geometry file {path}: not UTF-8 text (byte {exc.start} is {exc.object[exc.start]:#04x}); "
            "give a YAML, JSON or TOML file"
        ) from None
    except OSError as exc:
        raise ConfigError(f"cannot read the geometry file {path}: {exc.strerror or exc}") from None
    suffix = path.suffix.lower()
    try:
        if suffix == ".json":
            return json.loads(text)
        if suffix == ".toml":
            try:
                import tomllib
            except ModuleNotFoundError:  # Python 3.10
                import tomli as tomllib
            return tomllib.loads(text)
        from ruamel.yaml import YAML  # a dependency of rosbags

        return YAML(typ="safe", pure=True).load(text)
    except Exception as exc:  # every parser has its own error types; all mean "not a valid file"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(f"cannot parse the geometry file {path}: {first}") from None


def _matrix(value: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=float)
        if m.size != int(np.prod(shape)):
            raise ValueError
        m = m.reshape(shape)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be {'x'.join(map(str, shape))} numbers, got {value!r}") from None
    if not np.isfinite(m).all():
        raise ConfigError(f"{what} must be finite numbers, got {value!r}")
    return m


def _pose_matrix(value: Any, what: str, optical: bool) -> np.ndarray:
    """A 4×4 transform from a 4x4 list or ``{xyz, roll_deg, pitch_deg, yaw_deg}``; ``optical``: the
    angles are the camera body's, and the transform returned is the optical frame's."""
    if isinstance(value, dict):
        allowed = ("xyz", "roll_deg", "pitch_deg", "yaw_deg")
        unknown = sorted(set(value) - set(allowed))
        if unknown:
            raise ConfigError(f"unknown key '{what}.{unknown[0]}'; valid keys here: {', '.join(allowed)}")
        if "xyz" not in value:
            raise ConfigError(f"{what} needs xyz: [x, y, z] (metres in the base frame)")
        T = np.eye(4)
        T[:3, 3] = _matrix(value["xyz"], (3,), f"{what}.xyz")
        angles = []
        for k in ("roll_deg", "pitch_deg", "yaw_deg"):
            v = value.get(k, 0.0)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{what}.{k} = {v!r} must be a number (degrees)")
            angles.append(math.radians(v))
        T[:3, :3] = _rotation(*angles)
        return T @ _BODY_FROM_OPTICAL if optical else T
    T = _matrix(value, (4, 4), what)
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6) or not np.allclose(R @ R.T, np.eye(3), atol=1e-3):
        raise ConfigError(f"{what} is not a rigid transform (a rotation, a translation and a last row 0 0 0 1)")
    if np.linalg.det(R) < 0:
        raise ConfigError(f"{what} mirrors (its rotation has determinant -1); give a proper rotation")
    return T


def load_geometry(path: str | Path) -> Geometry:
    """Read a camera-lidar geometry file (module docstring): YAML, ``.json`` or ``.toml``."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"geometry file {path} does not exist")
    doc = _read_document(path)
    if not isinstance(doc, dict):
        raise ConfigError(f"geometry file {path} must hold a mapping (width, height, K, base_from_camera, ...)")
    unknown = sorted(set(doc) - set(_GEOMETRY_KEYS) - set(_CALIBRATION_KEYS))
    if unknown:
        raise ConfigError(
            f"unknown key '{unknown[0]}' in {path}; valid keys: {', '.join(_GEOMETRY_KEYS)} "
            "(or a ROS camera_calibration file's)"
        )
    width, height = doc.get("width", doc.get("image_width")), doc.get("height", doc.get("image_height"))
    for name, v in (("width", width), ("height", height)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise ConfigError(f"{path}: {name} = {v!r} must be a positive integer (pixels)")
    K = None
    if "K" in doc:
        K = _matrix(doc["K"], (3, 3), f"{path}: K")
    elif isinstance(doc.get("camera_matrix"), dict):
        K = _matrix(doc["camera_matrix"].get("data"), (3, 3), f"{path}: camera_matrix.data")
    if K is not None and (K[0, 0] <= 0 or K[1, 1] <= 0):
        raise ConfigError(f"{path}: K's focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    dist = doc.get("distortion_coefficients")
    dist = tuple(float(v) for v in dist["data"]) if isinstance(dist, dict) and "data" in dist else None
    return Geometry(
        width=width,
        height=height,
        K=K,
        base_from_camera=_pose_matrix(doc["base_from_camera"], f"{path}: base_from_camera", optical=True)
        if "base_from_camera" in doc
        else None,
        base_from_lidar=_pose_matrix(doc["base_from_lidar"], f"{path}: base_from_lidar", optical=False)
        if "base_from_lidar" in doc
        else None,
        distortion_model=doc.get("distortion_model"),
        distortion=dist,
    )


class TransformTree:
    """Static transforms (parent → child), composed along the tree: what ``tf2`` does for
    ``lookupTransform(target, source)`` when every transform is static."""

    def __init__(self):
        self._parent: dict[str, tuple[str, np.ndarray]] = {}

    @staticmethod
    def _name(frame: str) -> str:
        return frame.lstrip("/")  # ROS 1 frames may carry a leading slash

    def add(self, parent: str, child: str, T: np.ndarray) -> None:
        """Record ``parent_from_child``; a later transform of the same child replaces it (as tf2 does)."""
        self._parent[self._name(child)] = (self._name(parent), np.asarray(T, float))

    def _to_root(self, frame: str) -> tuple[str, np.ndarray]:
        frame, T, seen = self._name(frame), np.eye(4), set()
        while frame in self._parent and frame not in seen:
            seen.add(frame)
            parent, P = self._parent[frame]
            T, frame = P @ T, parent
        return frame, T

    def lookup(self, target: str, source: str) -> np.ndarray | None:
        """``target_from_source`` (4×4), or None when the two frames are not connected."""
        if not target or not source:
            return None
        names = set(self._parent) | {p for p, _ in self._parent.values()}
        if self._name(target) not in names or self._name(source) not in names:
            return None
        root_t, T_rt = self._to_root(target)
        root_s, T_rs = self._to_root(source)
        if root_t != root_s:
            return None
        return np.linalg.inv(T_rt) @ T_rs

    def __len__(self) -> int:
        return len(self._parent)


# -- messages to arrays ----------------------------------------------------------------------------


def image_to_rgb(msg: Any) -> np.ndarray:
    """H×W×3 uint8 RGB of a ``sensor_msgs/msg/Image`` (any of :data:`RAW_ENCODINGS`; rows of
    ``step`` bytes, padding dropped)."""
    enc = str(msg.encoding)
    if enc not in RAW_ENCODINGS:
        raise ConfigError(f"image encoding {enc!r} is not supported; supported: {', '.join(RAW_ENCODINGS)}")
    bpp, conversion = RAW_ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h < 1 or w < 1 or step < w * bpp or data.size < step * h:
        raise ConfigError(
            f"image message is malformed: {w}x{h} {enc} needs {w * bpp} bytes a row and {step} x {h} bytes, "
            f"has step {step} and {data.size} bytes"
        )
    rows = data[: step * h].reshape(h, step)[:, : w * bpp]
    if bpp == 2:  # packed YUV 4:2:2: two bytes a pixel
        return cv2.cvtColor(np.ascontiguousarray(rows.reshape(h, w, 2)), conversion)
    img = np.ascontiguousarray(rows.reshape(h, w, bpp))
    return img.copy() if conversion is None else cv2.cvtColor(img, conversion).reshape(h, w, 3)


def compressed_to_rgb(msg: Any) -> np.ndarray:
    """H×W×3 uint8 RGB of a ``sensor_msgs/msg/CompressedImage`` (JPEG or PNG)."""
    fmt = str(msg.format)
    if "compresseddepth" in fmt.lower():
        raise ConfigError(f"compressed image format {fmt!r} is a depth image; give a colour image topic")
    img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ConfigError(f"compressed image ({fmt!r}, {len(msg.data)} bytes) cannot be decoded; JPEG and PNG are read")
    # image_transport compresses colour images as bgr8 ("rgb8; jpeg compressed bgr8"); a publisher that
    # says it compressed rgb8 stored the channels swapped, and OpenCV's BGR decode already undoes that.
    return np.ascontiguousarray(img) if "compressed rgb8" in fmt.lower() else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def compressed_size(data: bytes | np.ndarray) -> tuple[int, int] | None:
    """(width, height) from a JPEG's or PNG's header without decoding it; None if unrecognised."""
    head = bytes(data[:24])  # a PNG's size is in its first 24 bytes
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if head[:2] != b"\xff\xd8":
        return None
    b = bytes(data)  # a JPEG's frame header may follow a large EXIF thumbnail: walk its segments
    i = 2
    while i + 4 <= len(b):
        if b[i] != 0xFF:
            return None
        marker = b[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        length = int.from_bytes(b[i + 2 : i + 4], "big")
        if marker in _JPEG_SOF and i + 9 <= len(b):
            return int.from_bytes(b[i + 7 : i + 9], "big"), int.from_bytes(b[i + 5 : i + 7], "big")
        i += 2 + length
    return None


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _bearings(angle_min: float, angle_increment: float, count: int, base_from_laser: np.ndarray | None) -> np.ndarray:
    """Source beam ``k``'s bearing in the base frame: ``angle_min + k * angle_increment`` in the laser
    frame, rotated by ``base_from_laser`` (a yawed or upside-down scanner)."""
    a = angle_min + np.arange(count) * float(angle_increment)
    if base_from_laser is not None:
        d = np.asarray(base_from_laser, float)[:3, :3] @ np.stack([np.cos(a), np.sin(a), np.zeros_like(a)])
        a = np.arctan2(d[1], d[0])
    return a


def beam_map(
    angle_min: float, angle_increment: float, count: int, beams: int, base_from_laser: np.ndarray | None = None
) -> np.ndarray:
    """Which source beams each of ``beams`` target beams (bearing 2πi/beams CCW from the base's forward
    axis) reads: an int64 table ``[beams, m]``, each row the source beams of one target beam, padded
    with -1 (a row of -1 only: the scan does not cover that beam). :func:`resample_scan` takes the
    smallest valid range of a row.

    Source beam ``k`` points at ``angle_min + k * angle_increment`` in the laser frame, rotated into the
    base frame by ``base_from_laser``. The rule depends on which scan is finer:

    - a source finer than the target (``|angle_increment|`` < 2π/beams): the simulator's
      (:func:`envs.sensors.reported_bins`) — each source beam goes to the target beam nearest its
      bearing, and a target beam holds all of its bin's source beams, so that it reads the nearest
      return among them (a chair leg one source beam wide survives the downsampling);
    - otherwise (as fine or coarser): ``m`` = 1, the source beam nearest in bearing, where one lies
      within half a step of the coarser of the two spacings (so a coarse scan fills every target beam
      it spans, by nearest neighbour)."""
    a = _bearings(angle_min, angle_increment, count, base_from_laser)
    target_step = 2 * math.pi / beams
    if count > 1 and abs(float(angle_increment)) < target_step * (1 - 1e-9):
        k = np.rint(_wrap(a) / target_step).astype(np.int64) % beams  # the target beam of each source beam
        order = np.argsort(k, kind="stable")  # source beams grouped by target, in beam order
        per = np.bincount(k, minlength=beams)
        table = np.full((beams, int(per.max())), -1, dtype=np.int64)
        table[k[order], np.arange(count) - np.repeat(np.cumsum(per) - per, per)] = order
        return table
    out = np.full((beams, 1), -1, dtype=np.int64)
    if count == 0:
        return out
    target = np.arange(beams) * target_step
    step = max(target_step, abs(float(angle_increment)) if count > 1 else 0.0)
    for lo in range(0, beams, 64):  # blocks bound the memory of the beams × count distance table
        dist = np.abs(_wrap(target[lo : lo + 64, None] - a[None, :]))
        best = np.argmin(dist, axis=1)  # ties: the first source beam
        ok = dist[np.arange(len(best)), best] <= step / 2 + 1e-9
        out[lo : lo + 64, 0] = np.where(ok, best, -1)
    return out


def _fill_no_return(ranges, max_range: float) -> np.ndarray:
    """``ranges`` (float32; NaN = no return) with every no return, and every range beyond
    ``max_range``, at ``max_range``: the dataset's convention."""
    r = np.asarray(ranges, dtype=np.float32)
    limit = np.float32(max_range)
    with np.errstate(invalid="ignore"):
        return np.where(np.isnan(r) | (r > limit), limit, r).astype(np.float32)


def resample_scan(
    ranges,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    beams: int = 360,
    max_range: float | None = None,
    base_from_laser: np.ndarray | None = None,
) -> np.ndarray:
    """A ``LaserScan``'s ranges in the project's convention (:func:`beam_map`), float32: each target
    beam reads the nearest valid return among its source beams. A beam with no return — none measured
    (inf, NaN, outside [``range_min``, ``range_max``], ≤ 0), beyond ``max_range``, or not covered by
    the scan — reads ``max_range`` (default ``range_max``)."""
    table = beam_map(angle_min, angle_increment, len(ranges), beams, base_from_laser)
    out = _resample(np.asarray(ranges, np.float32), table, range_min, range_max)
    return _fill_no_return(out, float(range_max if max_range is None else max_range))


def _resample(ranges: np.ndarray, table: np.ndarray, range_min: float, range_max: float) -> np.ndarray:
    """Target ranges for a :func:`beam_map` table: the smallest valid range of each row; NaN marks a
    no return."""
    r = np.asarray(ranges, dtype=np.float32).reshape(-1)
    lo, hi = float(range_min), float(range_max)
    lo = lo if math.isfinite(lo) else 0.0
    hi = hi if math.isfinite(hi) and hi > 0 else math.inf  # a driver's inf / NaN range_max bounds nothing
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r >= max(lo, 0.0)) & (r <= hi) & (r > 0)
    # index -1 (padding, or a beam the scan does not cover) reads the appended inf
    r = np.append(np.where(valid, r, np.float32(np.inf)), np.float32(np.inf))
    out = r[table].min(axis=1)
    return np.where(np.isfinite(out), out, np.float32(np.nan)).astype(np.float32)


def pair_stamps(image_stamps, scan_stamps, slop: float) -> np.ndarray:
    """For each image the index of its scan, or -1: approximate-time pairing on stamps.

    Every (image, scan) within ``slop`` seconds is a candidate; candidates are taken closest first
    (ties: earlier image, then earlier scan, in stamp order), each image and each scan at most once —
    so a scan two images want goes to the nearer one — and never crossing a pair already taken: the
    pairs keep the order of time (of two images, the later one has the later scan), as
    ``ApproximateTimeSynchronizer``'s do. A candidate that would cross is skipped, and its image may
    still take a farther scan that does not. The result does not depend on the input order (stamps
    that tie are ordered by index)."""
    img = np.asarray(image_stamps, dtype=np.float64).reshape(-1)
    scn = np.asarray(scan_stamps, dtype=np.float64).reshape(-1)
    result = np.full(len(img), -1, dtype=np.int64)
    if len(img) == 0 or len(scn) == 0:
        return result
    img_order = np.argsort(img, kind="stable")  # positions in stamp order, for both streams
    order = np.argsort(scn, kind="stable")
    t, s = img[img_order], scn[order]
    lo = np.searchsorted(s, t - slop, side="left")
    hi = np.searchsorted(s, t + slop, side="right")
    counts = hi - lo
    cand_i = np.repeat(np.arange(len(t)), counts)
    cand_j = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts - lo, counts)
    dt = np.abs(t[cand_i] - s[cand_j])
    keep = dt <= slop
    cand_i, cand_j, dt = cand_i[keep], cand_j[keep], dt[keep]
    partner = np.full(len(t), -1, dtype=np.int64)  # by image position: the scan position taken
    used = np.zeros(len(s), dtype=bool)
    taken: list[int] = []  # image positions paired so far, sorted; their scans are sorted too
    for c in np.lexsort((cand_j, cand_i, dt)):
        i, j = int(cand_i[c]), int(cand_j[c])
        if partner[i] >= 0 or used[j]:
            continue
        at = bisect.bisect_left(taken, i)
        if (at > 0 and partner[taken[at - 1]] > j) or (at < len(taken) and partner[taken[at]] < j):
            continue  # it would cross the pair of an earlier or a later image
        partner[i], used[j] = j, True
        taken.insert(at, i)
    result[img_order] = np.where(partner >= 0, order[np.maximum(partner, 0)], -1)
    return result


def _closest_dt(img: np.ndarray, scn: np.ndarray) -> float:
    """The signed image − scan difference of smallest magnitude over all images."""
    s = np.sort(scn)
    pos = np.searchsorted(s, img)
    left, right = s[np.clip(pos - 1, 0, len(s) - 1)], s[np.clip(pos, 0, len(s) - 1)]
    cands = np.concatenate([img - left, img - right])
    return float(cands[np.argmin(np.abs(cands))])


def sync_stats(dt: np.ndarray, slop: float, bins: int = 10) -> dict:
    """Summary of image − scan stamp differences (seconds): mean, std, max |Δt| and a histogram of
    ``bins`` fixed bins over [-slop, slop] (one bin at 0 for slop 0, where every pair's Δt is 0)."""
    dt = np.asarray(dt, dtype=np.float64)
    if slop > 0:
        counts, edges = np.histogram(np.clip(dt, -slop, slop), bins=bins, range=(-slop, slop))
    else:  # numpy would widen an empty range to [-0.5, 0.5]
        counts, edges = np.array([len(dt)]), np.array([0.0, 0.0])
    return {
        "mean": float(dt.mean()) if len(dt) else None,
        "std": float(dt.std()) if len(dt) else None,
        "max_abs": float(np.abs(dt).max()) if len(dt) else None,
        "histogram": {"edges": [round(float(e), 9) for e in edges], "counts": [int(c) for c in counts]},
    }


# -- reading bags -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Bag:
    given: str  # as the user named it
    path: Path  # what the reader opens: a .bag file or a ROS 2 bag directory
    format: str  # ros1 | ros2
    storage: str  # ros1 | sqlite3 | mcap


def _resolve_bag(text: str) -> _Bag:
    p = Path(text)
    if not p.exists():
        raise ConfigError(f"bag {text} does not exist")
    if p.is_file() and p.suffix in (".db3", ".mcap") and (p.parent / "metadata.yaml").is_file():
        p = p.parent  # a ROS 2 bag's storage file: the bag is its directory
    if p.is_file():
        if p.suffix != ".bag":
            raise ConfigError(f"{text} is not a bag: give a ROS 1 .bag file or a ROS 2 bag directory (metadata.yaml)")
        _check_ros1_version(text, p)
        return _Bag(text, p, "ros1", "ros1")
    if not (p / "metadata.yaml").is_file():
        raise ConfigError(f"{text} is a directory without metadata.yaml, so not a ROS 2 bag")
    names = {f.suffix for f in p.iterdir()}
    storage = "mcap" if ".mcap" in names else "sqlite3" if ".db3" in names else None
    if storage is None:
        raise ConfigError(f"ROS 2 bag {text} holds no .db3 or .mcap file; sqlite3 and mcap storage are read")
    return _Bag(text, p, "ros2", storage)


def _check_ros1_version(text: str, path: Path) -> None:
    """A ROS 1 bag of an older format than 2.0 (which is all ``rosbags`` reads) is refused for what it
    is, not as a damaged file. A first line that is no bag version is left to the reader to judge."""
    try:
        with open(path, "rb") as fh:
            head = fh.readline(64)
    except OSError as exc:
        raise ConfigError(f"cannot read bag {text}: {exc.strerror or exc}") from None
    m = re.match(rb"#(ROSBAG|ROSRECORD|ROSLOG) V(\d+)\.(\d+)\n", head)
    if m is None or (m[2], m[3]) == (b"2", b"0"):
        return
    version = f"{int(m[2])}.{int(m[3])}"
    if version == "1.2":
        # ROS 1's `rosbag reindex` reads a 1.2 bag and writes its messages as a 2.0 bag under the same
        # name (the original kept as NAME.orig.bag); `rosbag fix` writes a 2.0 copy and migrates
        # message types whose definitions changed since the recording.
        raise ConfigError(
            f"bag {text} is a valid ROS 1 bag of the older format 1.2 (#ROSRECORD V1.2, ROS 0.5 to 1.0); only "
            f"format 2.0 is read: migrate it with ROS 1's tools, `rosbag reindex {text}` (rewrites it as 2.0, "
            f"keeping the original as {path.with_suffix('.orig.bag').name}) or, where its message types have "
            f"changed since, `rosbag fix {text} NEW.bag`"
        )
    raise ConfigError(
        f"bag {text} is in the ROS 1 bag format {version} ({m[0].decode('ascii').strip()}); only format 2.0 "
        "(ROS 1.1 and later) is read: rewrite it as a 2.0 bag with ROS 1's tools"
    )


def _bag_errors() -> tuple[type[BaseException], ...]:
    """What the readers raise on a truncated or damaged bag, as found by truncating and corrupting ROS 1,
    sqlite3 and mcap bags, plain and compressed: ``rosbags``' own errors (all that a truncated bag
    raises, with apsw's for a truncated sqlite3 database); zstd's for damaged compressed ROS 2
    messages; bz2's OSError for a damaged compressed ROS 1 chunk (an OSError is also a read that
    failed); and, from the readers' parsing of damaged records, a string that is not UTF-8, a length
    too large to index with, the ROS 1 reader's ``assert`` on its index, and a short ``struct`` unpack
    (the mcap reader unpacks reads it does not check). The lz4 and bz2 failures that arrive as plain
    RuntimeError / ValueError are told apart by :func:`_decompressor_error`; a KeyError, an IndexError
    or any other RuntimeError is a bug and keeps its traceback."""
    import struct

    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError

    errors: tuple[type[BaseException], ...] = (AnyReaderError, Reader1Error, Reader2Error, SerdeError)
    with contextlib.suppress(ImportError):
        import apsw  # rosbags' sqlite3 driver

        errors += (apsw.Error,)
    with contextlib.suppress(ImportError):
        try:
            from compression import zstd  # Python 3.14; rosbags' choice, as here
        except ImportError:
            from backports import zstd
        errors += (zstd.ZstdError,)
    return errors + (OSError, UnicodeDecodeError, OverflowError, AssertionError, struct.error)


def _decompressor_error(exc: BaseException) -> bool:
    """Whether ``exc`` is a compressed ROS 1 chunk that does not decompress: lz4 raises a plain
    RuntimeError ("LZ4F_decompress failed ...", "Frame incomplete. LZ4F_decompress returned ..."), bz2
    a ValueError for a stream cut short. Any other RuntimeError or ValueError is a bug, not the bag."""
    text = str(exc)
    if isinstance(exc, RuntimeError):
        return "LZ4F_" in text
    return isinstance(exc, ValueError) and "end-of-stream marker" in text


@contextlib.contextmanager
def _reading(bag: _Bag) -> Iterator[None]:
    """Turn a reader's failure on ``bag`` into a one-line ConfigError naming the file."""
    try:
        yield
    except ConfigError:
        raise
    except Exception as exc:
        if not isinstance(exc, _bag_errors()) and not _decompressor_error(exc):
            raise
        if bag.format == "ros1" and (check := _ros1_index_check(exc)) is not None:
            raise ConfigError(
                f"cannot read bag {bag.given}: its index is inconsistent (the ROS 1 reader's check `{check}` "
                f"failed); rebuild the index with ROS 1's `rosbag reindex {bag.given}` (it keeps the original "
                f"as {bag.path.with_suffix('.orig.bag').name}) and import again"
            ) from None
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise ConfigError(f"cannot read bag {bag.given} (truncated or damaged?): {text}") from None


def _ros1_index_check(exc: BaseException) -> str | None:
    """The source of the ``assert`` that failed, where ``exc`` is the ROS 1 reader's ``assert`` on a
    bag's index (its records' sizes and counts, an index entry's time against its message's); None
    for any other error. The reader checks its index with bare asserts, without a message."""
    import traceback

    if not isinstance(exc, AssertionError) or exc.__traceback__ is None:
        return None
    where = traceback.extract_tb(exc.__traceback__)[-1]
    line = (where.line or "").strip()
    if Path(where.filename).parent.name != "rosbag1" or where.name not in ("read_index_data", "messages"):
        return None
    if "self.bio" in line:  # the reader used while closed: a bug, not the bag
        return None
    return line.removeprefix("assert ").strip() or "assert"


@contextlib.contextmanager
def _open(bag: _Bag):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    # Bags without embedded definitions (early ROS 2) are read with the distribution's own types.
    store = get_typestore(Stores.ROS1_NOETIC if bag.format == "ros1" else Stores.ROS2_HUMBLE)
    with _reading(bag):
        reader = AnyReader([bag.path], default_typestore=store)
        reader.open()
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):  # closing a damaged bag may fail again; the error is already out
            reader.close()


def _messages(reader, bag: _Bag, topics: set[str]) -> Iterator[tuple[Any, int, Any]]:
    """(connection, receive time ns, message) of ``topics``, in receive order; read errors name the bag."""
    conns = [c for c in reader.connections if c.topic in topics]
    if not conns:  # an empty list would mean every connection to the reader
        return
    it = reader.messages(connections=conns)
    try:
        while True:
            with _reading(bag):
                try:
                    conn, t, raw = next(it)
                except StopIteration:
                    return
                msg = reader.deserialize(raw, conn.msgtype)
            yield conn, t, msg
    finally:
        it.close()  # a caller that stops early releases the reader's cursor before the bag closes


def _first(reader, bag: _Bag, topic: str) -> Any:
    """The first message on ``topic`` (None if it has none)."""
    gen = _messages(reader, bag, {topic})
    try:
        return next(gen, (None, None, None))[2]
    finally:
        gen.close()


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _sha256(bag: _Bag) -> str:
    def file_digest(p: Path) -> str:
        h = hashlib.sha256()
        with open(p, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        return h.hexdigest()

    if bag.path.is_file():
        return file_digest(bag.path)
    h = hashlib.sha256()
    for p in sorted(bag.path.iterdir()):
        if p.is_file() and not p.name.startswith("."):
            h.update(f"{p.name}\0{file_digest(p)}\n".encode())
    return h.hexdigest()


def _topic_table(bags: list[_Bag]) -> dict[str, set[str]]:
    table: dict[str, set[str]] = {}
    for bag in bags:
        with _open(bag) as reader:
            for c in reader.connections:
                table.setdefault(c.topic, set()).add(c.msgtype)
    return table


def _check_topic(
    table: dict[str, set[str]], topic: str | None, expected: tuple[str, ...], what: str, bags: list[_Bag], required=True
) -> str | None:
    """The message type of ``topic`` (one of ``expected``); errors list what the bags hold."""
    if topic is None:
        return None
    where = bags[0].given if len(bags) == 1 else f"any of {', '.join(b.given for b in bags)}"
    if topic not in table:
        if not required:
            return None
        holds = ", ".join(f"{t} ({', '.join(sorted(ts))})" for t, ts in sorted(table.items())) or "no topics"
        raise ConfigError(f"{what} topic {topic} is not in {where}; it holds: {holds}")
    types = sorted(table[topic])
    wrong = [t for t in types if t not in expected]
    if wrong or len(types) > 1:
        raise ConfigError(
            f"{what} topic {topic} is of type {', '.join(wrong or types)}; expected {' or '.join(expected)}"
        )
    return types[0]


@dataclass
class _Streams:
    """What the first reading pass keeps: stamps and small arrays, no images."""

    image_ns: list[int] = field(default_factory=list)
    image_key: list[tuple[int, int]] = field(default_factory=list)  # (bag, ordinal on the image topic)
    image_size: list[tuple[int, int]] = field(default_factory=list)
    image_encoding: str | None = None
    scan_ns: list[int] = field(default_factory=list)
    scans: list[np.ndarray] = field(default_factory=list)  # resampled, NaN = no return
    scan_info: dict | None = None  # the first scan's geometry
    odom: list[tuple[int, float, float, float, float, float]] = field(default_factory=list)
    odom_frames: tuple[str, str] | None = None
    cmd: list[tuple[int, float, float]] = field(default_factory=list)


def _survey(bags: list[_Bag], config: BagImportConfig, tf_type: str | None, info_type: str | None) -> dict:
    """Static transforms, the first CameraInfo and the frames of the first image and scan."""
    tree, info, camera_frame, laser_frame = TransformTree(), None, None, None
    for bag in bags:
        with _open(bag) as reader:
            if tf_type:
                for _, _, msg in _messages(reader, bag, {config.tf_static_topic}):
                    for t in msg.transforms:
                        tr, q = t.transform.translation, t.transform.rotation
                        tree.add(
                            t.header.frame_id,
                            t.child_frame_id,
                            transform_matrix((tr.x, tr.y, tr.z), (q.x, q.y, q.z, q.w)),
                        )
            if info_type and info is None:
                info = _first(reader, bag, config.camera_info_topic)
            if camera_frame is None and (msg := _first(reader, bag, config.image_topic)) is not None:
                camera_frame = str(msg.header.frame_id)
            if laser_frame is None and (msg := _first(reader, bag, config.scan_topic)) is not None:
                laser_frame = str(msg.header.frame_id)
    return {"tree": tree, "info": info, "camera_frame": camera_frame, "laser_frame": laser_frame}


def _field(msg: Any, name: str):
    """A message field by its ROS 2 name or its ROS 1 spelling (CameraInfo's ``k`` / ``K``)."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


def _resolve_geometry(config: BagImportConfig, survey: dict, file: Geometry | None) -> dict:
    """Intrinsics, camera and lidar mounts with where each came from."""
    base = config.base_frame
    tree: TransformTree = survey["tree"]
    K, k_src, dist_model, dist = None, "none", None, None
    info = survey["info"]
    if file is not None and file.K is not None:
        K, k_src, dist_model, dist = file.K, "camera-yaml", file.distortion_model, file.distortion
    elif info is not None:
        k = np.asarray(_field(info, "k"), float).reshape(3, 3)
        if k[0, 0] > 0 and k[1, 1] > 0:
            K, k_src = k, "camera_info"
            dist_model, dist = str(info.distortion_model), tuple(float(v) for v in _field(info, "d"))
    cam, cam_src = None, "none"
    if file is not None and file.base_from_camera is not None:
        cam, cam_src = file.base_from_camera, "camera-yaml"
    elif (T := tree.lookup(base, survey["camera_frame"] or "")) is not None:
        cam, cam_src = T, "tf_static"
    lid, lid_src = None, "none"
    if file is not None and file.base_from_lidar is not None:
        lid, lid_src = file.base_from_lidar, "camera-yaml"
    elif (T := tree.lookup(base, survey["laser_frame"] or "")) is not None:
        lid, lid_src = T, "tf_static"
    return {
        "K": K,
        "base_from_camera": cam,
        "base_from_lidar": lid,
        "distortion_model": dist_model,
        "distortion": dist,
        "source": {"camera": cam_src, "lidar": lid_src, "intrinsics": k_src},
    }


def _read_streams(bags: list[_Bag], config: BagImportConfig, types: dict, geometry: dict) -> _Streams:
    """First pass: image stamps and sizes, resampled scans, odometry and commands."""
    s = _Streams()
    maps: dict[tuple[float, float, int], np.ndarray] = {}  # beam maps by scan geometry
    topics = {t for t in (config.image_topic, config.scan_topic, config.odom_topic, config.cmd_vel_topic) if t}
    R = geometry["base_from_lidar"]
    for b, bag in enumerate(bags):
        ordinal = 0
        with _open(bag) as reader:
            for conn, t, msg in _messages(reader, bag, topics):
                topic = conn.topic
                if topic == config.image_topic:
                    if types["image"] == IMAGE:
                        enc = str(msg.encoding)
                        if enc not in RAW_ENCODINGS:
                            raise ConfigError(
                                f"image topic {topic} in {bag.given} has encoding {enc!r}; "
                                f"supported: {', '.join(RAW_ENCODINGS)}"
                            )
                        size = (int(msg.width), int(msg.height))
                    else:
                        enc = str(msg.format)
                        size = compressed_size(msg.data)
                        if size is None:  # not a JPEG/PNG header we know: decode to learn the size
                            img = compressed_to_rgb(msg)
                            size = (img.shape[1], img.shape[0])
                    s.image_encoding = s.image_encoding or enc
                    s.image_ns.append(_stamp_ns(msg.header))
                    s.image_key.append((b, ordinal))
                    s.image_size.append(size)
                    ordinal += 1
                elif topic == config.scan_topic:
                    key = (float(msg.angle_min), float(msg.angle_increment), len(msg.ranges))
                    if key not in maps:
                        maps[key] = beam_map(*key, config.beams, R)
                    if s.scan_info is None:
                        s.scan_info = {
                            "frame_id": str(msg.header.frame_id),
                            "beams": len(msg.ranges),
                            "angle_min": float(msg.angle_min),
                            "angle_increment": float(msg.angle_increment),
                            "range_min": float(msg.range_min),
                            "range_max": float(msg.range_max),
                        }
                    s.scan_ns.append(_stamp_ns(msg.header))
                    s.scans.append(_resample(np.asarray(msg.ranges), maps[key], msg.range_min, msg.range_max))
                elif topic == config.odom_topic:
                    p, q = msg.pose.pose.position, msg.pose.pose.orientation
                    tw = msg.twist.twist
                    s.odom.append(
                        (_stamp_ns(msg.header), p.x, p.y, _yaw(q.x, q.y, q.z, q.w), tw.linear.x, tw.angular.z)
                    )
                    s.odom_frames = s.odom_frames or (str(msg.header.frame_id), str(msg.child_frame_id))
                elif topic == config.cmd_vel_topic:
                    tw = msg if types["cmd_vel"] == TWIST else msg.twist
                    when = t if types["cmd_vel"] == TWIST else _stamp_ns(msg.header)
                    s.cmd.append((when, float(tw.linear.x), float(tw.angular.z)))
    return s


def _interp_odom(t_ns: np.ndarray, odom: list, slop_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """(x, y, yaw) and (v, ω) interpolated at ``t_ns``; NaN farther than ``slop`` outside the odometry."""
    n = len(t_ns)
    if not odom:
        return np.full((n, 3), np.nan), np.full((n, 2), np.nan)
    o = np.array(sorted(odom), dtype=np.float64)
    ot = (o[:, 0] - o[0, 0]) * 1e-9  # relative seconds: ns in float64 would lose precision
    t = (t_ns.astype(np.float64) - o[0, 0]) * 1e-9
    yaw = np.unwrap(o[:, 3])
    pose = np.stack([np.interp(t, ot, o[:, 1]), np.interp(t, ot, o[:, 2]), _wrap(np.interp(t, ot, yaw))], axis=1)
    twist = np.stack([np.interp(t, ot, o[:, 4]), np.interp(t, ot, o[:, 5])], axis=1)
    outside = (t < ot[0] - slop_ns * 1e-9) | (t > ot[-1] + slop_ns * 1e-9)
    pose[outside], twist[outside] = np.nan, np.nan
    return pose, twist


def _last_command(t_ns: np.ndarray, cmd: list) -> np.ndarray:
    """(v, ω) of the last command at or before each stamp; NaN before the first."""
    if not cmd:
        return np.full((len(t_ns), 2), np.nan)
    c = sorted(cmd, key=lambda r: r[0])
    ct = np.array([r[0] for r in c], dtype=np.int64)
    vw = np.array([(r[1], r[2]) for r in c], dtype=np.float64)
    idx = np.searchsorted(ct, t_ns, side="right") - 1
    out = vw[np.maximum(idx, 0)]
    out[idx < 0] = np.nan
    return out


def _comparable(source: dict) -> dict:
    """The source record without what may differ between two runs over the same data (paths)."""
    s = json.loads(json.dumps(source))
    for b in s.get("bags", []):
        b.pop("path", None)
    s.get("options", {}).pop("camera_yaml", None)
    return s


def _check_out(out: Path, record: dict, source: dict) -> bool:
    """Whether ``out`` resumes the same import (True), is new (False), or holds something else (error).
    (That ``out`` is not a file :func:`_check_out_path` has said before the bags were read.)"""
    if not out.exists():
        return False
    manifest = out / MANIFEST
    if not manifest.is_file():
        if any(out.iterdir()):
            raise ConfigError(f"--out {out} is not empty and holds no ncl-nav dataset; choose a new or empty directory")
        return False
    try:
        previous = json.loads(manifest.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        why = f"{exc.msg} at line {exc.lineno}" if isinstance(exc, json.JSONDecodeError) else type(exc).__name__
        raise ConfigError(
            f"{manifest} is not a readable manifest ({why}); delete {out} and import again, or choose a new --out"
        ) from None
    if not isinstance(previous, dict):
        raise ConfigError(
            f"{manifest} is not a manifest (a JSON {type(previous).__name__}, not an object); "
            f"delete {out} and import again, or choose a new --out"
        )
    old_cfg = previous.get("config") if isinstance(previous.get("config"), dict) else {}
    old_src = _comparable(previous["source"] if isinstance(previous.get("source"), dict) else {})
    new_src = _comparable(source)
    changed = [k for k in sorted(set(record) | set(old_cfg)) if old_cfg.get(k) != record.get(k)]
    changed += [f"source.{k}" for k in sorted(set(new_src) | set(old_src)) if old_src.get(k) != new_src.get(k)]
    if changed:
        what = "a generated dataset" if "source" not in previous else "a dataset imported with different settings"
        raise ConfigError(
            f"{out} already holds {what} (differs in {', '.join(changed[:6])}); "
            "choose a new --out directory or delete the old one"
        )
    return True


def _check_out_path(out: Path) -> None:
    """``out`` must be a directory or not exist (said before any bag is read)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file; give a directory for the dataset")


@dataclass
class _Read:
    """What the reading pass learnt: the bags, their topics' types, the geometry and the streams."""

    bags: list[_Bag]
    file: Geometry | None  # the geometry file's, if given
    types: dict[str, str | None]  # message type by role
    survey: dict
    geometry: dict
    streams: _Streams


@dataclass
class _Pairing:
    """Images in the window paired with scans, and the frames kept (every ``every``-th pair)."""

    img_ns: np.ndarray  # every image's stamp (ns), in reading order
    scan_ns: np.ndarray  # every scan's stamp (ns), in reading order
    in_window: np.ndarray  # the images in the window, indices into img_ns, in stamp order
    partner: np.ndarray  # for each of in_window: its scan's index into scan_ns, or -1
    paired: np.ndarray  # positions in in_window of the images that have a scan
    frames_img: np.ndarray  # each frame's image (index into img_ns)
    frames_scan: np.ndarray  # each frame's scan (index into scan_ns)


@dataclass
class _Plan:
    """What the import writes: the manifest's config and source, the frames' small arrays, the shards."""

    record: dict
    source: dict
    domain: str
    frames: dict[str, np.ndarray]  # scan, pose, scan_age, stamp, velocity: one row per frame
    shards: list[tuple[int, int, int]]  # (index, first frame, end frame)
    metas: list[dict]


def import_bags(config: BagImportConfig, out: str | Path, progress: Callable[[int], None] | None = None) -> dict:
    """Import ``config.bags`` as a dataset in ``out`` (or resume an interrupted import); returns the
    manifest. ``progress`` is called first with 0, once the bags' topics have been checked and their
    messages are about to be read (a caller may open its progress bar then, so that input refused
    before shows none), then with the number of frames of each shard as it is done.

    Nothing is written until the bags have been read and checked: a missing topic, a topic of the
    wrong type, an unreadable bag, a ROS 1 bag of a format older than 2.0, a bag given twice (by
    path, or a copy: the same sha256), unset header stamps, no image-scan pair within ``slop``, images
    of differing sizes, a no-return range that is not a positive number and an ``out`` that holds
    another dataset are each a one-line :class:`ConfigError`."""
    if not config.bags:
        raise ConfigError("no bags given; name ROS 1 .bag files or ROS 2 bag directories")
    bags = [_resolve_bag(b) for b in config.bags]
    _check_distinct(bags)
    out = Path(out)
    _check_out_path(out)
    read = _read_bags(bags, config, progress)
    pairing = _pair(read.streams, config)
    plan = _plan(read, pairing, config)
    resumed = _check_out(out, plan.record, plan.source)
    _write(read, pairing, plan, config, out, resumed, progress)
    return load_manifest(out)


def _check_distinct(bags: list[_Bag]) -> None:
    """Each bag once: read twice, a bag's every image would be paired and written twice. The same
    file or directory under two names (a symlink, a hard link, a storage file and its directory)
    counts as the same bag."""
    seen: dict[tuple[int, int], _Bag] = {}
    for bag in bags:
        st = bag.path.stat()
        first = seen.setdefault((st.st_dev, st.st_ino), bag)
        if first is not bag:
            also = "" if first.given == bag.given else f" (as {first.given} and as {bag.given})"
            raise ConfigError(f"bag {first.given} is given twice{also}; name each bag once")


def _read_bags(bags: list[_Bag], config: BagImportConfig, progress: Callable[[int], None] | None = None) -> _Read:
    """Check the topics, survey the geometry and read every stream but the images' pixels; ``progress``
    (0) says the topics checked out and the reading starts."""
    file = load_geometry(config.camera_yaml) if config.camera_yaml else None
    table = _topic_table(bags)
    types = {
        "image": _check_topic(table, config.image_topic, (IMAGE, COMPRESSED), "image", bags),
        "scan": _check_topic(table, config.scan_topic, (SCAN,), "scan", bags),
        "camera_info": _check_topic(table, config.camera_info_topic, (CAMERA_INFO,), "camera info", bags),
        "odom": _check_topic(table, config.odom_topic, (ODOMETRY,), "odometry", bags),
        "cmd_vel": _check_topic(table, config.cmd_vel_topic, (TWIST, TWIST_STAMPED), "command", bags),
        "tf_static": _check_topic(
            table, config.tf_static_topic, (TF, TF_ROS1), "static transform", bags, required=False
        ),
    }
    if progress:
        progress(0)
    survey = _survey(bags, config, types["tf_static"], types["camera_info"])
    geometry = _resolve_geometry(config, survey, file)
    streams = _read_streams(bags, config, types, geometry)
    where = bags[0].given if len(bags) == 1 else ", ".join(b.given for b in bags)
    for what, topic, stamps in (
        ("image", config.image_topic, streams.image_ns),
        ("scan", config.scan_topic, streams.scan_ns),
    ):
        if not stamps:
            raise ConfigError(f"{what} topic {topic} has no messages in {where}")
        if not any(stamps):
            raise ConfigError(
                f"{what} topic {topic} in {where}: every header stamp is 0 (unset by the driver); pairing "
                "images and scans needs their header stamps (pairing on bag receive time is not supported)"
            )
    return _Read(bags, file, types, survey, geometry, streams)


def _pair(streams: _Streams, config: BagImportConfig) -> _Pairing:
    """Images in stamp order (ties: bag order), cut to the window, paired with scans (:func:`pair_stamps`)."""
    img_ns = np.asarray(streams.image_ns, dtype=np.int64)
    img_order = np.lexsort((np.arange(len(img_ns)), img_ns))
    t_first = int(img_ns[img_order[0]])
    rel_ns = img_ns[img_order] - t_first
    # The window in integer nanoseconds: 0.3 s is 300_000_000 ns, where (ns * 1e-9) may be 0.30000000000000004.
    window = np.ones(len(rel_ns), dtype=bool)
    if config.start is not None:
        window &= rel_ns >= int(round(config.start * 1e9))
    if config.end is not None:
        window &= rel_ns <= int(round(config.end * 1e9))
    in_window = img_order[window]
    if len(in_window) == 0:
        raise ConfigError(
            f"no image between start = {config.start} and end = {config.end} s; "
            f"the images span {rel_ns[-1] * 1e-9:.3f} s after the first"
        )
    scan_ns = np.asarray(streams.scan_ns, dtype=np.int64)
    # Pair on seconds relative to the first image: absolute epoch seconds in float64 keep only ~0.2 µs.
    img_rel = (img_ns[in_window] - t_first) * 1e-9
    scan_rel = (scan_ns - t_first) * 1e-9
    partner = pair_stamps(img_rel, scan_rel, config.slop)
    if not (partner >= 0).any():
        closest = _closest_dt(img_rel, scan_rel)
        # a difference under a millisecond (what an exact-match slop of 0 misses) in a unit that shows it
        shown = f"{closest:+.3f} s" if abs(closest) >= 5e-4 else f"{closest * 1e6:+.1f} µs"
        raise ConfigError(
            f"no image has a scan within slop = {config.slop} s; the closest image - scan stamp difference is "
            f"{shown} (raise --slop, or check the two sensors' clocks)"
        )
    paired = np.flatnonzero(partner >= 0)
    kept = paired[:: config.every]
    return _Pairing(img_ns, scan_ns, in_window, partner, paired, in_window[kept], partner[kept])


def _image_size(read: _Read, pairing: _Pairing, config: BagImportConfig) -> tuple[int, int]:
    """(width, height) of the frames' images: one size, and the one the geometry is for."""
    streams, frames_img = read.streams, pairing.frames_img
    sizes = sorted({streams.image_size[i] for i in frames_img})
    if len(sizes) > 1:
        first = next(i for i in frames_img if streams.image_size[i] != streams.image_size[frames_img[0]])
        raise ConfigError(
            f"images of differing sizes on {config.image_topic}: {sizes[0][0]}x{sizes[0][1]} and "
            f"{sizes[1][0]}x{sizes[1][1]} (e.g. at stamp {pairing.img_ns[first] * 1e-9:.3f}); cut with --start/--end"
        )
    width, height = sizes[0]
    _check_sizes(width, height, read.file, read.survey["info"], read.geometry, config)
    return width, height


def _ranges(config: BagImportConfig, info: dict) -> tuple[float, float]:
    """(min_range, max_range): the scanner's range_min (at least :data:`_MIN_RANGE_FLOOR`) and the
    no-return range, ``--max-range`` or the first scan's range_max, which must be a positive number."""
    given = config.max_range is not None
    max_range = float(config.max_range if given else info["range_max"])
    if not (math.isfinite(max_range) and max_range > 0):
        where = "--max-range" if given else f"the scan topic {config.scan_topic}'s range_max"
        raise ConfigError(
            f"{where} is {max_range}: the no-return range must be a positive number of metres; "
            "pass --max-range (e.g. 5.0, the segmenter's)"
        )
    range_min = float(info["range_min"])
    min_range = max(range_min if math.isfinite(range_min) else 0.0, _MIN_RANGE_FLOOR)
    if not min_range < max_range:
        raise ConfigError(f"max_range = {max_range} must be above the scanner's range_min {min_range}")
    return min_range, max_range


def _plan(read: _Read, pairing: _Pairing, config: BagImportConfig) -> _Plan:
    """The frames' arrays (all but the images), the manifest's config and source, and the shards."""
    streams, geometry, survey, bags = read.streams, read.geometry, read.survey, read.bags
    width, height = _image_size(read, pairing, config)
    img_ns, scan_ns, frames_scan = pairing.img_ns, pairing.scan_ns, pairing.frames_scan
    t_frames = img_ns[pairing.frames_img]
    pose, twist = _interp_odom(t_frames, streams.odom, int(config.slop * 1e9))
    if config.cmd_vel_topic:
        velocity, vel_src = _last_command(t_frames, streams.cmd), "cmd_vel"
    elif config.odom_topic:
        velocity, vel_src = twist, "odom"
    else:
        velocity, vel_src = np.full((len(t_frames), 2), np.nan), "none"
    info = streams.scan_info
    min_range, max_range = _ranges(config, info)
    domain = f"bag:{Path(bags[0].given.rstrip('/')).stem}"
    recorded = {k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in info.items()}
    record = _record(
        config, domain, width, height, geometry, survey, {**recorded, "rate_hz": _rate(scan_ns)}, min_range, max_range
    )
    paired = pairing.paired
    dt = (img_ns[pairing.in_window[paired]] - scan_ns[pairing.partner[paired]]) * 1e-9
    digests = [_sha256(b) for b in bags]
    for j, digest in enumerate(digests):
        if (i := digests.index(digest)) < j:  # a copy: its stamps would pair every image twice
            raise ConfigError(
                f"bags {bags[i].given} and {bags[j].given} are the same recording (identical sha256); name it once"
            )
    source = {
        "kind": "rosbag",
        "importer_version": IMPORTER_VERSION,
        "bags": [
            {"path": b.given, "sha256": d, "format": b.format, "storage": b.storage} for b, d in zip(bags, digests)
        ],
        "topics": {
            "image": config.image_topic,
            "image_type": read.types["image"],
            "image_encoding": streams.image_encoding,
            "scan": config.scan_topic,
            "camera_info": config.camera_info_topic,
            "odom": config.odom_topic,
            "cmd_vel": config.cmd_vel_topic,
            "cmd_vel_type": read.types["cmd_vel"],
            "tf_static": config.tf_static_topic if read.types["tf_static"] else None,
        },
        "frames": {
            "base": config.base_frame,
            "camera": survey["camera_frame"],
            "laser": survey["laser_frame"],
            "odom": list(streams.odom_frames) if streams.odom_frames else None,
        },
        "slop": config.slop,
        "options": {
            "beams": config.beams,
            "max_range": config.max_range,
            "every": config.every,
            "start": config.start,
            "end": config.end,
            "frames_per_shard": config.frames_per_shard,
            "camera_yaml": config.camera_yaml,
        },
        "sync": {
            "images": int(len(img_ns)),
            "images_in_window": int(len(pairing.in_window)),
            "scans": int(len(scan_ns)),
            "pairs": int(len(paired)),
            "frames": int(len(t_frames)),
            "dropped_images": int(len(pairing.in_window) - len(paired)),
            "unused_scans": int(len(scan_ns) - len(paired)),
            "first_stamp": t_frames[0] * 1e-9,
            "last_stamp": t_frames[-1] * 1e-9,
            "dt": sync_stats(dt, config.slop),
        },
        "geometry": geometry["source"],
        "velocity": vel_src,
    }
    frames = {
        "scan": _fill_no_return(np.stack([streams.scans[j] for j in frames_scan]), max_range),
        "pose": pose.astype(np.float32),
        "scan_age": ((t_frames - scan_ns[frames_scan]) * 1e-9).astype(np.float32),
        "stamp": t_frames * 1e-9,
        "velocity": velocity.astype(np.float32),
    }
    # Frames in shards of frames_per_shard, in stamp order.
    n, fps = len(t_frames), config.frames_per_shard
    shards = [(k, k * fps, min(n, (k + 1) * fps)) for k in range(math.ceil(n / fps))]
    metas = [_shard_meta(k, a, b, domain, frames) for k, a, b in shards]
    # as they read back from disk, to compare with a previous run's
    return _Plan(json.loads(json.dumps(record)), json.loads(json.dumps(source)), domain, frames, shards, metas)


def _write(
    read: _Read,
    pairing: _Pairing,
    plan: _Plan,
    config: BagImportConfig,
    out: Path,
    resumed: bool,
    progress: Callable[[int], None] | None,
) -> None:
    """Everything checked: write the shards not yet written (a rerun keeps the complete ones), then the
    manifest."""
    made = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    if not resumed:
        write_json_atomic(out / MANIFEST, {"status": "incomplete", "config": plan.record, "source": plan.source})
    for stale in out.glob(".shard-*.tmp"):  # left by a killed run; never a complete shard
        stale.unlink()
    done = set()
    for k, a, b in plan.shards:
        path = out / shard_name(k)
        if path.exists() and check_shard(path, b - a) is None:  # a damaged one is written again
            if read_meta(path) != json.loads(json.dumps(plan.metas[k])):
                raise ConfigError(f"{path} does not belong to this import; delete {out} and import again")
            done.add(k)
    if progress:
        progress(sum(b - a for k, a, b in plan.shards if k in done))
    todo = [p for p in plan.shards if p[0] not in done]
    try:
        if todo:
            _write_shards(
                read.bags,
                config,
                read.types["image"],
                read.streams,
                pairing.frames_img,
                plan.frames,
                todo,
                plan.metas,
                out,
                progress,
            )
    except ConfigError:
        # Bad data met while decoding (an image that does not decode): a rerun would meet it again, so
        # a fresh import leaves nothing behind. An interruption (Ctrl-C, a full disk) keeps what is
        # written, for the rerun to resume.
        if not resumed:
            for k, _, _ in todo:
                (out / shard_name(k)).unlink(missing_ok=True)
            (out / MANIFEST).unlink(missing_ok=True)
            if made:
                with contextlib.suppress(OSError):
                    out.rmdir()
        raise
    manifest = {
        "status": "complete",
        "config": plan.record,
        "source": plan.source,
        "domain_sources": [" ".join(b.given for b in read.bags)],
        "shards": [{"file": shard_name(m["index"]), **m} for m in plan.metas],
        "total_samples": len(plan.frames["stamp"]),
        "stats": _stats(plan.domain, plan.metas),
    }
    write_json_atomic(out / MANIFEST, manifest)


def _check_sizes(width: int, height: int, file: Geometry | None, info: Any, geometry: dict, config) -> None:
    """The geometry file and the CameraInfo whose K is used must describe images of this size."""
    if file is not None and (file.width or width, file.height or height) != (width, height):
        raise ConfigError(
            f"the geometry file {config.camera_yaml} is for {file.width}x{file.height} images; "
            f"{config.image_topic} has {width}x{height}"
        )
    if geometry["source"]["intrinsics"] == "camera_info" and (int(info.width), int(info.height)) != (width, height):
        if int(info.width) and int(info.height):  # 0x0: an uncalibrated driver's placeholder
            raise ConfigError(
                f"camera info {config.camera_info_topic} is for {info.width}x{info.height} images; "
                f"{config.image_topic} has {width}x{height} (give --camera-yaml with K for these images)"
            )


def _rate(ns: np.ndarray) -> float | None:
    d = np.diff(np.sort(ns)) * 1e-9
    d = d[d > 0]
    return float(1.0 / np.median(d)) if len(d) else None


def _record(config, domain, width, height, geometry, survey, info, min_range, max_range) -> dict:
    """The manifest's ``config``: the structure ``dataset generate`` writes, with what a bag tells."""
    K, T, L = geometry["K"], geometry["base_from_camera"], geometry["base_from_lidar"]
    camera: dict[str, Any] = {
        "width": width,
        "height": height,
        "intrinsics": K.tolist() if K is not None else None,
        "extrinsics_base_from_camera": T.tolist() if T is not None else None,
        # 0: unknown (the preview then draws no field-of-view wedge)
        "hfov_deg": math.degrees(2 * math.atan(width / (2 * K[0, 0]))) if K is not None else 0.0,
        "vfov_deg": math.degrees(2 * math.atan(height / (2 * K[1, 1]))) if K is not None else 0.0,
        "frame_id": survey["camera_frame"],
        "distortion_model": geometry["distortion_model"],
        "distortion": list(geometry["distortion"]) if geometry["distortion"] is not None else None,
        "rectified": None,  # a bag does not say; K describes the images as recorded
    }
    if T is not None:
        camera["mount_xyz"] = [float(v) for v in T[:3, 3]]
    lidar: dict[str, Any] = {
        "num_beams": config.beams,
        "angle_min_deg": 0.0,
        "angle_increment_deg": 0.0,
        "min_range": min_range,
        "max_range": max_range,
        # bearings are in the base frame where base_from_lidar is known (rotated by it: no mount yaw left);
        # else they are the scanner's own, and whatever needs the base frame (the shield replay) is off
        "mount_yaw_deg": 0.0,
        "beam_angle_convention": "beam i at 2*pi*i/num_beams CCW from forward",
        "bearings_frame": "base" if L is not None else "laser",
        "recorded": dict(info),
    }
    if L is not None:  # only what is known: a LidarConfig built from this record keeps its defaults otherwise
        lidar["height"] = float(L[2, 3])
        lidar["mount_xy"] = [float(L[0, 3]), float(L[1, 3])]
        lidar["base_from_lidar"] = L.tolist()
    return {
        "generator_version": f"bag-import-{IMPORTER_VERSION}",
        "domains": [domain],
        "resolution": [width, height],
        "seed": None,
        "samples_per_shard": config.frames_per_shard,
        "sensors": "recorded",
        "camera": camera,
        "lidar": lidar,
        "geometry_known": K is not None and T is not None,
        "labels": f"none: labels and freespace hold {UNLABELLED} (not labelled), scan_class 0",
        "classes": [{"id": c.id, "name": c.name} for c in sem.CLASSES],
    }


def _shard_meta(k: int, a: int, b: int, domain: str, frames: dict) -> dict:
    xy = frames["pose"][a:b, :2].astype(np.float64)
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    return {
        "index": k,
        "domain": domain,
        "building": k,  # a stretch of the recording; the previews title frames with it
        "count": b - a,
        "first_stamp": float(frames["stamp"][a]),
        "last_stamp": float(frames["stamp"][b - 1]),
        "distance_m": float(np.nansum(steps)),
        "contacts": 0,
        "odometry": bool(np.isfinite(xy).all()),
    }


def _stats(domain: str, metas: list[dict]) -> dict:
    """``stats`` as ``dataset generate`` writes them; fractions of labelled pixels are 0 (none are)."""
    n = sum(m["count"] for m in metas)
    zeros = [0] * _LEG_WIDTH_BINS
    return {
        "per_domain": {
            domain: {
                "samples": n,
                "buildings": len(metas),
                "freespace_fraction": 0.0,
                "chair_leg_pixel_fraction": 0.0,
                "chair_leg_widths": zeros,
                "contacts": 0,
                "distance_m": sum(m["distance_m"] for m in metas),
                "labelled_frames": 0,
            }
        },
        "chair_leg_widths": zeros,
        "chair_leg_width_median_px": None,
        "contacts": 0,
    }


def _write_shards(bags, config, image_type, streams, frames_img, frames, todo, metas, out, progress) -> None:
    """Second pass: decode the images of the shards still to write, and write each as it fills."""
    where: dict[tuple[int, int], tuple[int, int, int]] = {}  # (bag, ordinal) -> (shard, row, stamp ns)
    for k, a, b in todo:
        for row, f in enumerate(range(a, b)):
            where[streams.image_key[frames_img[f]]] = (k, row, streams.image_ns[frames_img[f]])
    width, height = streams.image_size[frames_img[0]]
    spans = {k: (a, b) for k, a, b in todo}
    buffers: dict[int, list] = {}
    decode = image_to_rgb if image_type == IMAGE else compressed_to_rgb
    for bi, bag in enumerate(bags):
        if not any(key[0] == bi for key in where):
            continue
        ordinal = 0
        with _open(bag) as reader:
            for _, _, msg in _messages(reader, bag, {config.image_topic}):
                slot = where.get((bi, ordinal))
                ordinal += 1
                if slot is None:
                    continue
                k, row, stamp = slot
                a, b = spans[k]
                buf = buffers.setdefault(k, [None] * (b - a))
                where_msg = f"{bag.given}, {config.image_topic} at stamp {_stamp_ns(msg.header) * 1e-9:.3f}"
                if _stamp_ns(msg.header) != stamp:  # the first pass saw another message here
                    raise ConfigError(f"{where_msg}: the bag changed while it was being imported; import again")
                try:
                    buf[row] = decode(msg)
                except ConfigError as exc:
                    raise ConfigError(f"{where_msg}: {exc}") from None
                if buf[row].shape[:2] != (height, width):  # a compressed image whose header lied
                    raise ConfigError(
                        f"{where_msg}: decodes to {buf[row].shape[1]}x{buf[row].shape[0]}, not {width}x{height}"
                    )
                if all(x is not None for x in buf):
                    _write_one(out, k, a, b, np.stack(buf), frames, metas[k])
                    del buffers[k]
                    if progress:
                        progress(b - a)
    if buffers:  # a bag changed between the passes
        raise ConfigError(f"images of shards {sorted(buffers)} were not found again; were the bags modified?")


def _write_one(out: Path, k: int, a: int, b: int, rgb: np.ndarray, frames: dict, meta: dict) -> None:
    n, h, w = rgb.shape[0], rgb.shape[1], rgb.shape[2]
    arrays = {
        "rgb": rgb.astype(np.uint8),
        "scan": frames["scan"][a:b],
        "scan_class": np.zeros(frames["scan"][a:b].shape, dtype=np.uint8),  # 0: unknown class
        "labels": np.full((n, h, w), UNLABELLED, dtype=np.uint8),
        "freespace": np.full((n, h, w), UNLABELLED, dtype=np.uint8),
        "pose": frames["pose"][a:b],
        "scan_age": frames["scan_age"][a:b],
        "stamp": frames["stamp"][a:b].astype(np.float64),
        "velocity": frames["velocity"][a:b],
    }
    write_shard(out / shard_name(k), arrays, meta)


# -- writing bags -----------------------------------------------------------------------------------


def _dtype(name: str):
    return {
        "bool": np.bool_,
        "byte": np.uint8,
        "char": np.uint8,
        "octet": np.uint8,
        "int8": np.int8,
        "uint8": np.uint8,
        "int16": np.int16,
        "uint16": np.uint16,
        "int32": np.int32,
        "uint32": np.uint32,
        "int64": np.int64,
        "uint64": np.uint64,
        "float32": np.float32,
        "float64": np.float64,
    }.get(name)


def build_message(typestore, msgtype: str, fields: dict | None = None) -> Any:
    """A message of ``msgtype`` from a dict, every field not given at its zero value.

    Keys match field names case-insensitively (CameraInfo's ``k`` is ROS 1's ``K``), so one call builds
    the message of either distribution; a dict builds a nested message, a ``Time`` may be given as
    integer nanoseconds, and ROS 1's ``Header.seq`` defaults to 0."""
    from rosbags.interfaces import Nodetype

    fields = dict(fields or {})
    if msgtype == "builtin_interfaces/msg/Time" and isinstance(fields.get("ns"), (int, np.integer)):
        ns = int(fields.pop("ns"))
        fields = {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}
    defs = typestore.fielddefs[msgtype][1]
    lower = {name.lower(): name for name, _ in defs}
    given = {}
    for key, value in fields.items():
        if key.lower() not in lower:
            raise KeyError(f"{msgtype} has no field {key!r}; fields: {', '.join(lower.values())}")
        given[lower[key.lower()]] = value

    def value_of(node, value, present: bool):
        kind, detail = node
        if kind == Nodetype.BASE:
            typ = detail[0]
            if not present:
                return "" if typ == "string" else False if typ == "bool" else 0.0 if typ.startswith("float") else 0
            return str(value) if typ == "string" else value
        if kind == Nodetype.NAME:
            if present and not isinstance(value, dict):
                if detail == "builtin_interfaces/msg/Time" and isinstance(value, (int, np.integer)):
                    return build_message(typestore, detail, {"ns": int(value)})
                return value  # already a message
            return build_message(typestore, detail, value if present else {})
        sub, n = detail
        base = _dtype(sub[1][0]) if sub[0] == Nodetype.BASE else None
        if base is not None:
            arr = np.asarray(value if present else np.zeros(n if kind == Nodetype.ARRAY else 0), dtype=base)
            return arr.reshape(-1)
        items = list(value) if present else ([None] * n if kind == Nodetype.ARRAY else [])
        return [value_of(sub, v, v is not None) for v in items]

    kwargs = {name: value_of(node, given.get(name), name in given) for name, node in defs}
    return typestore.types[msgtype](**kwargs)


class BagWriter:
    """A ROS 1 ``.bag`` or a ROS 2 bag directory (sqlite3 or mcap), written under a temporary name
    and renamed into place on a clean exit, so a bag under its final name is complete.

    Use as a context manager; :meth:`write` adds a message built from a dict (:func:`build_message`)
    to a topic, creating the connection on first use."""

    def __init__(self, out: str | Path, format: str = "ros2", storage: str = "sqlite3"):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        if format not in ("ros1", "ros2"):
            raise ConfigError(f"format = {format!r} is not one of: ros1, ros2")
        if storage not in ("sqlite3", "mcap"):
            raise ConfigError(f"storage = {storage!r} is not one of: sqlite3, mcap")
        self.out, self.format, self.storage = Path(out), format, storage
        if format == "ros1" and self.out.suffix != ".bag":
            raise ConfigError(f"--out {out}: a ROS 1 bag is a file whose name ends in .bag")
        if format == "ros2" and self.out.suffix == ".bag":
            raise ConfigError(f"--out {out}: a ROS 2 bag is a directory; drop the .bag (or use --format ros1)")
        if self.out.exists():
            raise ConfigError(f"--out {out} exists; choose a new path or delete it")
        self.typestore = get_typestore(Stores.ROS1_NOETIC if format == "ros1" else Stores.ROS2_HUMBLE)
        if format == "ros1" and TF not in self.typestore.fielddefs:  # Noetic's store lacks tf2_msgs
            self.typestore.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
        self._tmp = self.out.parent / f".{self.out.name}.tmp"
        self._writer = None
        self._connections: dict[tuple[str, str], Any] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        if self._tmp.exists():  # left by a killed run
            shutil.rmtree(self._tmp)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self._tmp.mkdir()
        path = self._tmp / self.out.name
        if self.format == "ros1":
            self._writer = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer2(path, version=Writer2.VERSION_LATEST, storage_plugin=plugin)
        self._writer.open()
        return self

    def message(self, msgtype: str, **fields) -> Any:
        """A message of ``msgtype`` in this bag's distribution (:func:`build_message`)."""
        return build_message(self.typestore, msgtype, fields)

    def write(self, topic: str, msgtype: str, stamp_ns: int, msg: Any, latched: bool = False) -> None:
        """Add ``msg`` (a message or a dict of fields) at receive time ``stamp_ns``."""
        if isinstance(msg, dict):
            msg = self.message(msgtype, **msg)
        key = (topic, msgtype)
        if key not in self._connections:
            self._connections[key] = self._connect(topic, msgtype, latched)
        ts = self.typestore
        data = ts.serialize_ros1(msg, msgtype) if self.format == "ros1" else ts.serialize_cdr(msg, msgtype)
        self._writer.write(self._connections[key], int(stamp_ns), data)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _connect(self, topic: str, msgtype: str, latched: bool):
        if self.format == "ros1":
            return self._writer.add_connection(topic, msgtype, typestore=self.typestore, latching=int(latched))
        qos = ()
        if latched:  # what tf2's static broadcaster offers: a late subscriber still gets the transforms
            from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

            zero = QosTime(0, 0)
            qos = (
                Qos(
                    QosHistory.KEEP_LAST,
                    1,
                    QosReliability.RELIABLE,
                    QosDurability.TRANSIENT_LOCAL,
                    zero,
                    zero,
                    QosLiveliness.AUTOMATIC,
                    zero,
                    False,
                ),
            )
        return self._writer.add_connection(topic, msgtype, typestore=self.typestore, offered_qos_profiles=qos)

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self._writer.close()
                os.replace(self._tmp / self.out.name, self.out)
        finally:
            if exc_type is not None:
                with contextlib.suppress(Exception):
                    self._writer.close()
            shutil.rmtree(self._tmp, ignore_errors=True)


def _odom_twist(pose: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(v, ω) by finite differences of a drive's poses (v along the heading)."""
    n = len(pose)
    if n < 2:
        return np.zeros((n, 2))
    x, y, yaw = pose[:, 0].astype(float), pose[:, 1].astype(float), np.unwrap(pose[:, 2].astype(float))
    vx, vy, w = np.gradient(x, t), np.gradient(y, t), np.gradient(yaw, t)
    v = vx * np.cos(yaw) + vy * np.sin(yaw)
    return np.stack([v, w], axis=1)


def _decoys(stamps: np.ndarray, offsets: np.ndarray, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Decoy scan times (relative seconds) every 1/rate s over the drive, and the frame each copies (the
    nearest): only those farther from every image than that image's true scan (plus a guard)."""
    if rate <= 0 or len(stamps) == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    times = stamps[0] + np.arange(int(math.floor((stamps[-1] - stamps[0]) * rate)) + 1) / rate
    reach = float(np.abs(offsets).max()) + _DECOY_GUARD_S
    keep, nearest = [], []
    for d in times:
        lo, hi = np.searchsorted(stamps, d - reach), np.searchsorted(stamps, d + reach, side="right")
        near = np.abs(d - stamps[lo:hi])
        if np.any(near <= np.abs(offsets[lo:hi]) + _DECOY_GUARD_S):
            continue  # it would be nearer to some image than that image's own scan
        keep.append(d)
        nearest.append(int(np.argmin(np.abs(stamps - d))))
    return np.asarray(keep), np.asarray(nearest, dtype=np.int64)


def export_bag(
    root: str | Path,
    out: str | Path,
    config: BagExportConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Write the dataset in ``root`` as a bag at ``out``; returns a summary.

    Topics :data:`EXPORT_TOPICS`: the image (rgb8 ``Image``, or ``CompressedImage`` JPEG), its
    ``CameraInfo``, the ``LaserScan`` (the dataset's beam convention; no return → ``inf``), ``Odometry``
    from ``pose`` (twist by finite differences, or the recorded ``velocity``) and ``/tf_static``
    (base_link → camera_link → camera_optical_frame from the camera extrinsics, base_link → laser from
    the lidar mount). Frames are 0.1 s × ``frame_every`` apart (their recorded ``stamp`` for an
    imported dataset); a scan is stamped ``scan_age`` before its image, plus ``scan_jitter`` (frames
    that share one revolution of a scanner slower than the camera publish it once); decoy
    scans (``scan_rate``) copy the nearest frame's scan and are never nearer to an image than its own
    scan. The summary's ``true_scan_offsets`` (image − scan, seconds, per frame) is the ground truth an
    import should recover."""
    config = config or BagExportConfig()
    root = Path(root)
    manifest = load_manifest(root)
    cfg = manifest["config"]
    fmt = config.format or ("ros1" if Path(out).suffix == ".bag" else "ros2")
    writer = BagWriter(out, fmt, config.storage)  # checks the path before any work
    cam, lidar = cfg.get("camera") or {}, cfg.get("lidar") or {}
    shards = manifest["shards"]
    dt = int(cfg.get("frame_every", 1)) / SIM_CONTROL_HZ

    # Pass A: every frame's stamp and scan offset (small arrays only), then the decoys.
    counts, recorded, ages = [], [], []
    for s in shards:
        a, _ = read_shard(root / s["file"], ("scan_age", "stamp"))
        counts.append(int(s["count"]))
        recorded.append(a["stamp"])
        ages.append(a["scan_age"].astype(np.float64))
    n = sum(counts)
    rec = np.concatenate(recorded) if recorded else np.zeros(0)
    if n and np.isfinite(rec).all():  # an imported dataset: its own clock, relative to the first frame
        start_ns = int(round(rec[0] * 1e9))
        rel = rec - rec[0]
    else:
        start_ns, rel = EXPORT_START_NS, np.arange(n) * dt
    rng = np.random.default_rng(config.seed)
    age = np.concatenate(ages) if ages else np.zeros(0)
    # A scanner slower than the camera (the A1 turns at 5.5 Hz, frames come at 10 Hz) hands
    # consecutive frames the same revolution: it is one scan, published once, as a driver would.
    repeat = np.r_[False, np.abs(np.diff(rel - age)) < 1e-6] if n else np.zeros(0, bool)
    scan_id = np.cumsum(~repeat) - 1
    n_scans = int(scan_id[-1]) + 1 if n else 0
    jitter = (
        rng.uniform(-config.scan_jitter, config.scan_jitter, n_scans) if config.scan_jitter > 0 else np.zeros(n_scans)
    )
    offsets = age - jitter[scan_id] if n else np.zeros(0)  # image − scan stamp, per frame
    decoy_t, decoy_frame = _decoys(rel, offsets, config.scan_rate)

    def ns(t: float) -> int:
        return start_ns + int(round(t * 1e9))

    width, height = int(cfg["resolution"][0]), int(cfg["resolution"][1])
    K = np.asarray(cam["intrinsics"], float).reshape(3, 3) if cam.get("intrinsics") is not None else None
    T = cam.get("extrinsics_base_from_camera")
    num_beams = int(lidar.get("num_beams", 360))
    inc_deg = float(lidar.get("angle_increment_deg") or 0.0) or 360.0 / num_beams
    angle_min = math.radians(float(lidar.get("angle_min_deg") or 0.0))
    inc = math.radians(inc_deg)
    max_range, min_range = float(lidar.get("max_range", 5.0)), float(lidar.get("min_range", 0.0))
    rate_hz = float(lidar.get("rate_hz") or 0.0)
    compressed = config.image_encoding == "jpeg"
    image_topic = EXPORT_TOPICS["compressed" if compressed else "image"]
    first_ns = ns(
        min(float(rel.min(initial=0.0)), float((rel - offsets).min(initial=0.0)), float(decoy_t.min(initial=0.0)))
    )

    def header(t_ns: int, frame: str) -> dict:
        return {"stamp": t_ns, "frame_id": frame}

    def scan_msg(t_ns: int, ranges: np.ndarray) -> dict:
        r = ranges.astype(np.float32)
        r = np.where(r >= np.float32(max_range) * np.float32(1 - 1e-6), np.float32(np.inf), r)  # no return
        return {
            "header": header(t_ns, LASER_FRAME),
            "angle_min": angle_min,
            "angle_max": angle_min + (num_beams - 1) * inc,
            "angle_increment": inc,
            "time_increment": 0.0,
            "scan_time": 1.0 / rate_hz if rate_hz > 0 else 0.0,
            "range_min": min_range,
            "range_max": max_range,
            "ranges": r,
        }

    # Each shard's earliest message, so that messages can be written in time order across shards.
    bounds = np.cumsum([0] + counts)
    shard_min = []
    for k in range(len(shards)):
        a, b = bounds[k], bounds[k + 1]
        mine = decoy_t[(decoy_frame >= a) & (decoy_frame < b)]
        lo = min(float(rel[a:b].min(initial=np.inf)), float((rel[a:b] - offsets[a:b]).min(initial=np.inf)))
        shard_min.append(ns(min(lo, float(mine.min(initial=np.inf)))) if b > a else None)
    later = [min([m for m in shard_min[k + 1 :] if m is not None], default=None) for k in range(len(shards))]

    heap: list = []
    seq = 0

    def push(t_ns: int, topic: str, msgtype: str, msg: dict, latched: bool = False) -> None:
        nonlocal seq
        heapq.heappush(heap, (t_ns, seq, topic, msgtype, msg, latched))
        seq += 1

    with writer:
        tf = _static_transforms(T, lidar, first_ns)
        if tf:
            writer.write(EXPORT_TOPICS["tf_static"], TF, first_ns, {"transforms": tf}, latched=True)
        for k, s in enumerate(shards):
            a, b = bounds[k], bounds[k + 1]
            arrays, _ = read_shard(root / s["file"], ("rgb", "scan", "pose", "velocity"))
            t_rel = rel[a:b]
            twist = arrays["velocity"].astype(np.float64)
            if not np.isfinite(twist).all():  # a simulated drive records no velocity: differentiate its poses
                twist = np.where(np.isfinite(twist), twist, _odom_twist(arrays["pose"], t_rel))
            for i in range(b - a):
                f = a + i
                t_img = ns(t_rel[i])
                rgb = arrays["rgb"][i]
                if compressed:
                    ok, buf = cv2.imencode(
                        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality]
                    )
                    img = {"header": header(t_img, CAMERA_OPTICAL), "format": "rgb8; jpeg compressed bgr8", "data": buf}
                    push(t_img, image_topic, COMPRESSED, img)
                else:
                    img = {
                        "header": header(t_img, CAMERA_OPTICAL),
                        "height": height,
                        "width": width,
                        "encoding": "rgb8",
                        "is_bigendian": 0,
                        "step": width * 3,
                        "data": rgb.reshape(-1),
                    }
                    push(t_img, image_topic, IMAGE, img)
                if K is not None:
                    P = np.c_[K, np.zeros(3)]
                    info = {
                        "header": header(t_img, CAMERA_OPTICAL),
                        "height": height,
                        "width": width,
                        "distortion_model": "plumb_bob",
                        "d": np.zeros(5),
                        "k": K.reshape(-1),
                        "r": np.eye(3).reshape(-1),
                        "p": P.reshape(-1),
                    }
                    push(t_img, EXPORT_TOPICS["camera_info"], CAMERA_INFO, info)
                if not repeat[f]:
                    push(
                        ns(t_rel[i] - offsets[f]),
                        EXPORT_TOPICS["scan"],
                        SCAN,
                        scan_msg(ns(t_rel[i] - offsets[f]), arrays["scan"][i]),
                    )
                pose = arrays["pose"][i].astype(np.float64)
                if np.isfinite(pose).all():
                    qx, qy, qz, qw = quaternion(_rotation(0.0, 0.0, pose[2]))
                    odom = {
                        "header": header(t_img, ODOM_FRAME),
                        "child_frame_id": BASE_FRAME,
                        "pose": {
                            "pose": {
                                "position": {"x": pose[0], "y": pose[1], "z": 0.0},
                                "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
                            }
                        },
                        "twist": {"twist": {"linear": {"x": float(twist[i, 0])}, "angular": {"z": float(twist[i, 1])}}},
                    }
                    push(t_img, EXPORT_TOPICS["odom"], ODOMETRY, odom)
            for d, f in zip(decoy_t, decoy_frame):
                if a <= f < b:
                    push(ns(d), EXPORT_TOPICS["scan"], SCAN, scan_msg(ns(d), arrays["scan"][f - a]))
            while heap and (later[k] is None or heap[0][0] < later[k]):
                t_ns, _, topic, msgtype, msg, latched = heapq.heappop(heap)
                writer.write(topic, msgtype, t_ns, msg, latched)
            if progress:
                progress(b - a)
        while heap:
            t_ns, _, topic, msgtype, msg, latched = heapq.heappop(heap)
            writer.write(topic, msgtype, t_ns, msg, latched)
    return {
        "command": "dataset export-bag",
        "dir": str(root),
        "out": str(out),
        "format": fmt,
        "storage": config.storage if fmt == "ros2" else "ros1",
        "image_encoding": config.image_encoding,
        "frames": n,
        "scans": n_scans + len(decoy_t),
        "shared_scans": int(repeat.sum()),  # frames whose scan is an earlier frame's revolution
        "decoy_scans": int(len(decoy_t)),
        "topics": dict(sorted(writer.counts.items())),
        "duration_s": float(rel[-1] - rel[0]) if n else 0.0,
        "true_scan_offsets": [float(v) for v in offsets],
    }


def _static_transforms(base_from_camera, lidar: dict, t_ns: int) -> list[dict]:
    """/tf_static: base → camera_link → camera_optical_frame, base → laser (what is known)."""
    out = []

    def tf(parent: str, child: str, T: np.ndarray) -> dict:
        qx, qy, qz, qw = quaternion(T[:3, :3])
        x, y, z = (float(v) for v in T[:3, 3])
        return {
            "header": {"stamp": t_ns, "frame_id": parent},
            "child_frame_id": child,
            "transform": {"translation": {"x": x, "y": y, "z": z}, "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}},
        }

    if base_from_camera is not None:
        T = np.asarray(base_from_camera, float).reshape(4, 4)
        # The body frame (x forward) at the camera, and the optical frame below it, as REP 103 has it.
        out.append(tf(BASE_FRAME, CAMERA_LINK, T @ np.linalg.inv(_BODY_FROM_OPTICAL)))
        out.append(tf(CAMERA_LINK, CAMERA_OPTICAL, _BODY_FROM_OPTICAL))
    if "base_from_lidar" in lidar:
        L = np.asarray(lidar["base_from_lidar"], float)
    else:
        mx, my = lidar.get("mount_xy", (0.0, 0.0))
        L = np.eye(4)
        L[:3, 3] = (float(mx), float(my), float(lidar.get("height", 0.0)))
    if "base_from_lidar" in lidar or "height" in lidar:
        # An imported scan is already in the base frame: its laser frame keeps the base's axes.
        L = L.copy()
        L[:3, :3] = np.eye(3)
        out.append(tf(BASE_FRAME, LASER_FRAME, L))
    return out
