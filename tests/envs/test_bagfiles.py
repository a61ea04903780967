"""ROS bag import and export: round trips through ROS 1 and ROS 2 bags recover the frames, the scans,
the poses and the true image-scan pairing; scans of other geometries resample onto the right beams;
bad input is a one-line error that leaves nothing behind; imported datasets read like generated ones."""

import io
import json
import math
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from envs import bagfiles
from envs.bagfiles import (
    IMAGE,
    SCAN,
    TF,
    TF_ROS1,
    TWIST,
    BagExportConfig,
    BagImportConfig,
    BagWriter,
    beam_map,
    compressed_size,
    compressed_to_rgb,
    export_bag,
    image_to_rgb,
    import_bags,
    load_geometry,
    pair_stamps,
    resample_scan,
)
from envs.config import ConfigError
from envs.dataset import LEG_WIDTH_BINS, DatasetConfig, generate
from envs.shards import read_shard

# One domain, two 6-frame shards at the smallest resolution; the ideal lidar scans at the frame's
# instant (scan_age 0), so the export's jitter is the whole image - scan offset.
SIM = DatasetConfig(domains="office", samples=12, resolution=(32, 24), seed=5, samples_per_shard=6, sensors="ideal")
T0 = 1_000 * 10**9  # the custom bags' first stamp (ns)


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    root = tmp_path_factory.mktemp("bagsim") / "ds"
    generate(SIM, root)
    return root


def _frames(root: Path, names=("rgb", "scan", "pose", "scan_age", "stamp", "velocity")) -> dict:
    manifest = json.loads((root / "manifest.json").read_text())
    parts = [read_shard(root / s["file"], names)[0] for s in manifest["shards"]]
    return {n: np.concatenate([p[n] for p in parts]) for n in names}


def _bag_path(tmp_path: Path, fmt: str, name: str = "run") -> Path:
    return tmp_path / (f"{name}.bag" if fmt == "ros1" else name)


def _one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text
    return text


def _image(i: int, size=(16, 12)) -> np.ndarray:
    w, h = size
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = np.arange(w)[None, :] * 7 + i
    img[..., 1] = np.arange(h)[:, None] * 11
    img[..., 2] = 200 - i
    return img


def _write_bag(
    path: Path,
    fmt: str = "ros2",
    n: int = 6,
    sizes=None,
    scan_offset_s: float = 0.0,
    beams: int = 720,
    angle_min: float = -math.pi,
    increment: float = 2 * math.pi / 720,
    ranges=None,
    laser_yaw_deg: float | None = None,
    odom: bool = False,
    cmd: bool = False,
    laser_frame: str = "laser",
    t0: int = T0,
    range_max: float = 8.0,
    unstamped: tuple[str, ...] = (),
    tf: tuple[str, str] = ("/tf_static", TF),
) -> Path:
    """A small bag: n rgb8 images at 10 Hz, a LaserScan per image ``scan_offset_s`` after it, and
    optionally /tf_static (base_link -> laser, yawed; ``tf``: on another topic, of another type), 50 Hz
    odometry (x = t, yaw = 0.1 t) and plain Twist commands at 5 Hz (v = command number).
    ``unstamped``: "image" and/or "scan", whose header stamps are left 0 (as a driver that does not set
    them writes)."""
    from rosbags.typesys import get_types_from_msg

    sizes = sizes or [(16, 12)] * n
    ranges = np.full(beams, np.inf, np.float32) if ranges is None else np.asarray(ranges, np.float32)
    with BagWriter(path, fmt) as w:
        if tf[1] not in w.typestore.fielddefs:
            w.typestore.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", tf[1]))
        if laser_yaw_deg is not None:
            qx, qy, qz, qw = bagfiles.quaternion(bagfiles._rotation(0, 0, math.radians(laser_yaw_deg)))
            transform = {
                "header": {"stamp": T0, "frame_id": "base_link"},
                "child_frame_id": laser_frame,
                "transform": {
                    "translation": {"x": 0.1, "y": 0.0, "z": 0.3},
                    "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
                },
            }
            w.write(tf[0], tf[1], T0, {"transforms": [transform]}, latched=True)
        for i in range(n):
            t = t0 + i * 100_000_000
            ww, hh = sizes[i]
            img = _image(i, (ww, hh))
            w.write(
                "/camera/image_raw",
                IMAGE,
                t,
                {
                    "header": {"stamp": 0 if "image" in unstamped else t, "frame_id": "cam"},
                    "height": hh,
                    "width": ww,
                    "encoding": "rgb8",
                    "step": ww * 3,
                    "data": img.reshape(-1),
                },
            )
            ts = t + int(round(scan_offset_s * 1e9))
            scan = {
                "header": {"stamp": 0 if "scan" in unstamped else ts, "frame_id": laser_frame},
                "angle_min": angle_min,
                "angle_max": angle_min + (beams - 1) * increment,
                "angle_increment": increment,
                "range_min": 0.1,
                "range_max": range_max,
                "ranges": ranges,
            }
            w.write("/scan", SCAN, ts, scan)
        if odom:
            for k in range(int(n * 0.1 * 50) + 1):
                t = T0 + k * 20_000_000
                s = k * 0.02
                q = bagfiles.quaternion(bagfiles._rotation(0, 0, 0.1 * s))
                msg = {
                    "header": {"stamp": t, "frame_id": "odom"},
                    "child_frame_id": "base_link",
                    "pose": {"pose": {"position": {"x": s}, "orientation": dict(zip("xyzw", q))}},
                    "twist": {"twist": {"linear": {"x": 1.0}, "angular": {"z": 0.1}}},
                }
                w.write("/odom", bagfiles.ODOMETRY, t, msg)
        if cmd:
            for k in range(4):  # at 0.05, 0.25, 0.45, 0.65 s: receive time is their only clock
                w.write(
                    "/cmd_vel",
                    TWIST,
                    T0 + 50_000_000 + k * 200_000_000,
                    {"linear": {"x": float(k)}, "angular": {"z": -k}},
                )
    return path


# -- round trips ---------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt, storage", [("ros1", "sqlite3"), ("ros2", "sqlite3"), ("ros2", "mcap")])
def test_round_trip_recovers_frames_scans_poses_and_the_true_pairing(sim, tmp_path, fmt, storage):
    bag = _bag_path(tmp_path, fmt)
    config = BagExportConfig(format=fmt, storage=storage, scan_jitter=0.02, scan_rate=7.3, seed=3)
    s = export_bag(sim, bag, config)
    assert s["decoy_scans"] > 0 and s["scans"] == 12 + s["decoy_scans"] and bag.exists()
    assert not list(tmp_path.glob(".*.tmp"))
    out = tmp_path / "ds"
    m = import_bags(
        BagImportConfig(
            bags=(str(bag),), camera_info_topic="/camera/camera_info", odom_topic="/odom", frames_per_shard=5
        ),
        out,
    )
    assert m["total_samples"] == 12 and [x["count"] for x in m["shards"]] == [5, 5, 2]
    got, want = _frames(out), _frames(sim, ("rgb", "scan", "pose"))
    np.testing.assert_array_equal(got["rgb"], want["rgb"])
    assert (want["scan"] == 5.0).any()  # no returns went out as inf and came back as max_range
    np.testing.assert_array_equal(got["scan"], want["scan"])
    # Every image got its own scan, not a decoy: the offsets are the jitter the export drew.
    np.testing.assert_allclose(got["scan_age"], s["true_scan_offsets"], atol=1e-6)
    np.testing.assert_allclose(got["pose"][:, :2], want["pose"][:, :2], atol=1e-5)
    np.testing.assert_allclose(np.angle(np.exp(1j * (got["pose"][:, 2] - want["pose"][:, 2]))), 0, atol=1e-5)
    np.testing.assert_allclose(np.diff(got["stamp"]), 0.1, atol=1e-6)
    assert np.isfinite(got["velocity"]).all()
    sync = m["source"]["sync"]
    assert (sync["images"], sync["pairs"], sync["dropped_images"]) == (12, 12, 0)
    assert sync["unused_scans"] == s["decoy_scans"] and sync["dt"]["max_abs"] <= 0.02
    assert sum(sync["dt"]["histogram"]["counts"]) == 12 and len(sync["dt"]["histogram"]["edges"]) == 11
    assert m["source"]["geometry"] == {"camera": "tf_static", "lidar": "tf_static", "intrinsics": "camera_info"}
    assert m["source"]["bags"][0]["storage"] == (storage if fmt == "ros2" else "ros1")
    assert len(m["source"]["bags"][0]["sha256"]) == 64 and m["source"]["velocity"] == "odom"
    sim_cam = json.loads((sim / "manifest.json").read_text())["config"]["camera"]
    cam, lidar = m["config"]["camera"], m["config"]["lidar"]
    np.testing.assert_allclose(cam["intrinsics"], sim_cam["intrinsics"], atol=1e-9)
    np.testing.assert_allclose(cam["extrinsics_base_from_camera"], sim_cam["extrinsics_base_from_camera"], atol=1e-9)
    assert abs(cam["hfov_deg"] - sim_cam["hfov_deg"]) < 1e-6 and m["config"]["geometry_known"]
    assert (lidar["num_beams"], lidar["max_range"], lidar["height"], lidar["mount_xy"]) == (360, 5.0, 0.35, [0.0, 0.0])


def test_jpeg_round_trip_is_within_jpeg_tolerance_and_imported_arrays_are_unlabelled(sim, tmp_path):
    bag = _bag_path(tmp_path, "ros2")
    export_bag(sim, bag, BagExportConfig(storage="mcap", image_encoding="jpeg"))
    m = import_bags(BagImportConfig(bags=(str(bag),), image_topic="/camera/image_raw/compressed"), tmp_path / "ds")
    a, meta = read_shard(tmp_path / "ds" / m["shards"][0]["file"])
    want = _frames(sim, ("rgb",))["rgb"]
    assert np.abs(_frames(tmp_path / "ds", ("rgb",))["rgb"].astype(int) - want).mean() < 6
    n = meta["count"]
    assert a["rgb"].shape == (n, 24, 32, 3) and a["rgb"].dtype == np.uint8
    assert (a["labels"] == 255).all() and (a["freespace"] == 255).all() and a["labels"].dtype == np.uint8
    assert (a["scan_class"] == 0).all() and a["scan_class"].shape == (n, 360) and a["scan"].dtype == np.float32
    assert m["source"]["topics"]["image_type"] == "sensor_msgs/msg/CompressedImage"
    # no camera info topic given: intrinsics unknown, so the geometry is not complete
    assert m["source"]["geometry"]["intrinsics"] == "none" and not m["config"]["geometry_known"]
    assert m["source"]["velocity"] == "none" and np.isnan(_frames(tmp_path / "ds", ("velocity",))["velocity"]).all()


def test_rerun_resumes_and_changed_settings_are_refused(sim, tmp_path, monkeypatch):
    bag = export_bag(sim, _bag_path(tmp_path, "ros1"), BagExportConfig(format="ros1"))["out"]
    config = BagImportConfig(bags=(bag,), frames_per_shard=4)
    out = tmp_path / "ds"
    first = import_bags(config, out)
    before = {p.name: p.read_bytes() for p in out.glob("shard-*.npz")}
    (out / "shard-00001.npz").unlink()  # as if killed before the second shard
    written = []
    real = bagfiles.write_shard
    monkeypatch.setattr(bagfiles, "write_shard", lambda path, *a: (written.append(Path(path).name), real(path, *a)))
    again = import_bags(config, out)
    assert written == ["shard-00001.npz"] and again == first
    assert {p.name: p.read_bytes() for p in out.glob("shard-*.npz")} == before  # byte-identical
    with pytest.raises(ConfigError, match="different settings.*source.slop") as exc:
        import_bags(BagImportConfig(bags=(bag,), frames_per_shard=4, slop=0.1), out)
    _one_line(exc)
    with pytest.raises(ConfigError, match="already holds a generated dataset"):
        import_bags(config, sim)


# -- scan geometry ---------------------------------------------------------------------------------


def test_a_720_beam_scan_from_minus_pi_lands_walls_on_the_right_beams():
    ranges = np.full(720, np.inf, np.float32)
    ranges[420] = 2.0  # -180 + 420 * 0.5 = +30 degrees: to the left
    ranges[240] = 3.0  # -60 degrees: to the right, beam 300 of 360
    ranges[0] = 1.0  # -180 degrees: behind, beam 180
    out = resample_scan(ranges, -math.pi, 2 * math.pi / 720, 0.1, 8.0)
    assert out.dtype == np.float32 and out.shape == (360,)
    assert (out[30], out[300], out[180]) == (2.0, 3.0, 1.0)
    assert (np.delete(out, [30, 300, 180]) == 8.0).all()  # everything else: no return at range_max


def test_a_270_degree_scan_leaves_the_back_without_returns_and_bad_ranges_are_no_returns():
    n = 1081  # -135 .. +135 degrees at 0.25
    ranges = np.full(n, 4.0, np.float32)
    ranges[180] = 1.5  # -135 + 45 = -90 degrees: beam 270
    # Target beam b takes the source beams within half a degree of b (540 + 4b - 2 .. 540 + 4b + 2): a bin
    # is a no return only when none of them has a valid range.
    ranges[538:543] = np.nan  # straight ahead (beam 0)
    ranges[543:547] = 0.05  # +1 degree, below range_min
    ranges[547:551] = 9.0  # +2 degrees, beyond range_max
    ranges[551:555] = -np.inf  # +3 degrees
    out = resample_scan(ranges, math.radians(-135), math.radians(0.25), 0.1, 8.0, max_range=6.0)
    assert out[270] == 1.5 and out[90] == 4.0 and out[45] == 4.0
    assert (out[136:225] == 6.0).all() and out[135] == 4.0 and out[225] == 4.0  # behind: not covered
    assert (out[0], out[1], out[2], out[3]) == (6.0, 6.0, 6.0, 6.0)
    assert out[359] == 4.0 and out[4] == 4.0  # their neighbours keep the valid returns in their bins
    assert resample_scan(ranges, math.radians(-135), math.radians(0.25), 0.1, 8.0, max_range=3.0)[90] == 3.0


def test_mount_rotations_and_coarse_scans():
    yawed = np.eye(4)
    yawed[:3, :3] = bagfiles._rotation(0, 0, math.pi)  # scanner facing backwards
    upside_down = np.eye(4)
    upside_down[:3, :3] = bagfiles._rotation(math.pi, 0, 0)  # mounted upside down: bearings mirror
    # As fine as the target or coarser: one source beam per target beam (column 0), the nearest.
    idx = beam_map(0.0, math.radians(1), 360, 360, yawed)
    assert idx.shape == (360, 1) and idx[180, 0] == 0 and idx[0, 0] == 180
    idx = beam_map(0.0, math.radians(1), 360, 360, upside_down)[:, 0]
    assert idx[30] == 330 and idx[0] == 0
    coarse = beam_map(0.0, math.radians(2), 180, 360)[:, 0]  # 2 degree scan: every target beam is covered
    assert (coarse >= 0).all() and coarse[1] in (0, 1) and coarse[4] == 2
    clockwise = beam_map(0.0, -math.radians(1), 360, 360)[:, 0]  # a scan sweeping clockwise
    assert clockwise[10] == 350
    # Finer: every source beam in the bin of the target beam nearest its bearing, even through a mount.
    fine = beam_map(0.0, math.radians(0.25), 1440, 360, yawed)
    assert {1439, 0, 1} <= set(fine[180][fine[180] >= 0].tolist()) <= {1438, 1439, 0, 1, 2}  # behind: 0 +- 0.5
    np.testing.assert_array_equal(np.sort(fine[fine >= 0]), np.arange(1440))  # each source beam in one bin


def test_a_finer_scan_keeps_the_nearest_return_of_each_bin_as_the_simulator_does():
    inc = math.radians(0.25)  # 1440 beams onto 360
    ranges = np.full(1440, np.inf, np.float32)
    ranges[41] = 1.0  # 10.25 degrees: in beam 10's bin, but not the source beam nearest its bearing
    out = resample_scan(ranges, 0.0, inc, 0.1, 8.0)
    assert out[10] == 1.0 and out[9] == 8.0 and out[11] == 8.0 and (np.delete(out, 10) == 8.0).all()
    # a thin chair leg, one source beam wide, among far returns survives the downsampling
    far = np.full(1440, 4.0, np.float32)
    far[403] = 0.8  # 100.75 degrees: beam 101
    out = resample_scan(far, -math.pi, inc, 0.1, 8.0)  # from -180: source 403 is at -79.25, beam 281
    assert out[281] == 0.8 and (np.delete(out, 281) == 4.0).all()
    # The simulator's rule (envs.sensors.reported_bins): each native beam to the reported beam nearest
    # its bearing, each reported beam the smallest range among its native beams, else no return.
    from envs.sensors import reported_bins
    from envs.specs import LidarConfig

    rng = np.random.default_rng(0)
    native_deg = 0.1 + 0.25 * np.arange(1440)  # off the bins' edges, so that rounding cannot tie
    r = rng.uniform(0.2, 7.0, 1440).astype(np.float32)
    r[rng.random(1440) < 0.4] = np.inf
    k, got = reported_bins(native_deg, LidarConfig()), np.isfinite(r)
    want = np.full(360, np.inf)
    np.minimum.at(want, k[got], r[got])
    assert np.isinf(want).any()  # some bins have no return at all
    out = resample_scan(r, math.radians(0.1), inc, 0.1, 8.0)
    np.testing.assert_array_equal(out, np.where(np.isinf(want), 8.0, want).astype(np.float32))
    # a 1440-beam scan covering only the front half: the back stays no return
    half = resample_scan(np.full(721, 3.0, np.float32), -math.pi / 2, inc, 0.1, 8.0)
    assert (half[np.r_[0:91, 270:360]] == 3.0).all() and (half[91:270] == 8.0).all()


def test_a_bag_from_a_finer_scanner_keeps_a_thin_leg(tmp_path):
    ranges = np.full(1440, 4.0, np.float32)
    ranges[723] = 0.6  # -180 + 723 * 0.25 = 0.75 degrees: beam 1, a source beam off its bearing
    bag = _write_bag(tmp_path / "b", beams=1440, increment=2 * math.pi / 1440, ranges=ranges)
    import_bags(BagImportConfig(bags=(str(bag),)), tmp_path / "ds")
    scan = _frames(tmp_path / "ds", ("scan",))["scan"]
    assert (scan[:, 1] == np.float32(0.6)).all() and (np.delete(scan, 1, axis=1) == 4.0).all()


@pytest.mark.parametrize("range_max", [math.inf, math.nan])
def test_a_scanner_without_a_finite_range_max_needs_max_range(tmp_path, range_max):
    ranges = np.full(720, np.inf, np.float32)
    ranges[360] = 3.0  # straight ahead
    bag = _write_bag(tmp_path / "b", range_max=range_max, ranges=ranges)
    text = _refused(BagImportConfig(bags=(str(bag),)), tmp_path / "ds", "range_max is (inf|nan)")
    assert "pass --max-range" in text and "5.0" in text
    m = import_bags(BagImportConfig(bags=(str(bag),), max_range=5.0), tmp_path / "ds")
    manifest = (tmp_path / "ds" / "manifest.json").read_text()
    assert "Infinity" not in manifest and "NaN" not in manifest
    scan = _frames(tmp_path / "ds", ("scan",))["scan"]
    assert (scan[:, 0] == 3.0).all() and (scan[:, 1:] == 5.0).all()  # the return kept, no returns at 5 m
    assert m["config"]["lidar"]["max_range"] == 5.0 and m["config"]["lidar"]["recorded"]["range_max"] is None
    for bad in (math.inf, math.nan, 0.0):
        with pytest.raises(ConfigError, match="max_range = .* must be a (finite|positive) number") as exc:
            BagImportConfig(max_range=bad)
        _one_line(exc)


def test_bag_scans_resample_through_the_mount_in_tf_static(tmp_path):
    ranges = np.full(720, np.inf, np.float32)
    ranges[420] = 2.0  # +30 degrees in the laser frame
    bag = _write_bag(tmp_path / "b", ranges=ranges, laser_yaw_deg=90.0)
    m = import_bags(BagImportConfig(bags=(str(bag),)), tmp_path / "ds")
    scan = _frames(tmp_path / "ds", ("scan",))["scan"]
    assert (scan[:, 120] == 2.0).all() and (np.delete(scan, 120, axis=1) == 8.0).all()  # 30 + 90 degrees
    assert m["source"]["geometry"] == {"camera": "none", "lidar": "tf_static", "intrinsics": "none"}
    assert m["config"]["lidar"]["mount_xy"] == [0.1, 0.0] and m["config"]["lidar"]["height"] == 0.3
    assert m["config"]["lidar"]["recorded"]["beams"] == 720


def test_a_ros1_tf_message_before_tf2_is_read_as_tf2s(tmp_path):
    ranges = np.full(720, np.inf, np.float32)
    ranges[420] = 2.0  # +30 degrees in the laser frame
    bag = _write_bag(tmp_path / "old.bag", "ros1", ranges=ranges, laser_yaw_deg=90.0, tf=("/tf", TF_ROS1))
    m = import_bags(BagImportConfig(bags=(str(bag),), tf_static_topic="/tf"), tmp_path / "ds")
    assert m["source"]["geometry"]["lidar"] == "tf_static" and m["source"]["topics"]["tf_static"] == "/tf"
    assert m["config"]["lidar"]["bearings_frame"] == "base" and m["config"]["lidar"]["mount_xy"] == [0.1, 0.0]
    scan = _frames(tmp_path / "ds", ("scan",))["scan"]
    assert (scan[:, 120] == 2.0).all()  # 30 + 90 degrees: rotated by the mount read from tf/tfMessage


def test_the_manifest_says_which_frame_the_bearings_are_in(small_bag, tmp_path):
    mounted = _write_bag(tmp_path / "mounted", laser_yaw_deg=0.0)
    assert import_bags(BagImportConfig(bags=(str(mounted),)), tmp_path / "a")["config"]["lidar"]["bearings_frame"] == (
        "base"
    )
    lidar = import_bags(BagImportConfig(bags=(str(small_bag),)), tmp_path / "b")["config"]["lidar"]
    assert lidar["bearings_frame"] == "laser" and "base_from_lidar" not in lidar  # no /tf_static: mount unknown


# -- pairing, odometry, commands ----------------------------------------------------------------------


def test_pairing_gives_a_contested_scan_to_the_nearer_image_whatever_the_order():
    images, scans = np.array([0.0, 0.05, 0.30]), np.array([0.03, 0.31, 0.5])
    assert pair_stamps(images, scans, 0.05).tolist() == [-1, 0, 1]  # scan 0: 0.02 from image 1, 0.03 from 0
    perm = np.array([2, 0, 1])
    assert pair_stamps(images, scans[perm], 0.05).tolist() == [-1, 1, 2]
    assert pair_stamps(images, [], 0.05).tolist() == [-1, -1, -1]


def test_pairs_never_cross_in_time():
    # closest first, scan 0 goes to image 1; image 0 may not then take scan 1, which is after scan 0
    assert pair_stamps([0, 1], [0.95, 1.1], 1.2).tolist() == [-1, 0]
    assert pair_stamps([1, 0], [1.1, 0.95], 1.2).tolist() == [1, -1]  # the input order does not matter
    # a crossing candidate is skipped, and the image takes a farther scan that keeps the order
    assert pair_stamps([0, 1], [0.95, 1.1, -1.15], 1.2).tolist() == [2, 0]


def test_pairing_on_random_stamps_keeps_time_order_uses_each_scan_once_and_ignores_input_order():
    rng = np.random.default_rng(7)
    images = np.sort(rng.uniform(0, 20, 200))
    scans = rng.uniform(-0.5, 20.5, 260)
    partner = pair_stamps(images, scans, 0.08)
    got = partner >= 0
    assert got.sum() > 100 and len(set(partner[got].tolist())) == got.sum()
    assert (np.abs(images[got] - scans[partner[got]]) <= 0.08).all()
    assert (np.diff(scans[partner[got]]) > 0).all()  # later image, later scan
    pi, ps = rng.permutation(200), rng.permutation(260)
    again = pair_stamps(images[pi], scans[ps], 0.08)
    np.testing.assert_array_equal(np.where(again >= 0, ps[np.maximum(again, 0)], -1), partner[pi])


def test_odometry_is_interpolated_at_the_image_and_commands_are_the_last_before_it(tmp_path):
    bag = _write_bag(tmp_path / "b", odom=True, cmd=True, scan_offset_s=-0.01)
    m = import_bags(BagImportConfig(bags=(str(bag),), odom_topic="/odom", cmd_vel_topic="/cmd_vel"), tmp_path / "ds")
    f = _frames(tmp_path / "ds")
    t = np.arange(6) * 0.1
    np.testing.assert_allclose(f["pose"][:, 0], t, atol=1e-6)
    np.testing.assert_allclose(f["pose"][:, 2], 0.1 * t, atol=1e-6)
    # commands at 0.05, 0.25, 0.45, 0.65 s (v = 0, 1, 2, 3): none before the first frame
    assert np.isnan(f["velocity"][0]).all()
    np.testing.assert_array_equal(f["velocity"][1:, 0], [0, 0, 1, 1, 2])
    np.testing.assert_allclose(f["scan_age"], 0.01, atol=1e-6)
    assert m["source"]["velocity"] == "cmd_vel" and m["source"]["topics"]["cmd_vel_type"] == TWIST
    assert m["source"]["frames"]["odom"] == ["odom", "base_link"]


def test_a_split_ros1_recording_reads_as_one(tmp_path):
    first = _write_bag(tmp_path / "part_0.bag", "ros1", n=4)
    second = _write_bag(tmp_path / "part_1.bag", "ros1", n=3, t0=T0 + 400_000_000)
    m = import_bags(BagImportConfig(bags=(str(second), str(first))), tmp_path / "ds")  # any order: stamps sort
    np.testing.assert_allclose(_frames(tmp_path / "ds", ("stamp",))["stamp"] - 1000, np.arange(7) * 0.1, atol=1e-6)
    assert m["config"]["domains"] == ["bag:part_1"] and [b["format"] for b in m["source"]["bags"]] == ["ros1"] * 2
    rgb = _frames(tmp_path / "ds", ("rgb",))["rgb"]
    np.testing.assert_array_equal(rgb[5], _image(1))  # the second bag's second image


def test_every_start_and_end_cut_the_frames(tmp_path):
    bag = _write_bag(tmp_path / "b", n=10)
    m = import_bags(BagImportConfig(bags=(str(bag),), start=0.15, end=0.85, every=2), tmp_path / "ds")
    np.testing.assert_allclose(_frames(tmp_path / "ds", ("stamp",))["stamp"] - 1000, [0.2, 0.4, 0.6, 0.8], atol=1e-6)
    assert m["source"]["sync"]["images_in_window"] == 7 and m["source"]["sync"]["frames"] == 4


def test_start_and_end_exactly_on_frame_stamps_keep_those_frames(tmp_path):
    bag = _write_bag(tmp_path / "b", n=10)  # images at 0, 0.1, ..., 0.9 s: 300_000_000 ns * 1e-9 > 0.3
    m = import_bags(BagImportConfig(bags=(str(bag),), end=0.3), tmp_path / "ds1")
    np.testing.assert_allclose(_frames(tmp_path / "ds1", ("stamp",))["stamp"] - 1000, [0, 0.1, 0.2, 0.3], atol=1e-6)
    assert m["source"]["sync"]["frames"] == 4
    import_bags(BagImportConfig(bags=(str(bag),), start=0.3, end=0.7), tmp_path / "ds2")
    np.testing.assert_allclose(_frames(tmp_path / "ds2", ("stamp",))["stamp"] - 1000, np.arange(3, 8) / 10, atol=1e-6)
    import_bags(BagImportConfig(bags=(str(bag),), start=0.6, end=0.6000000001), tmp_path / "ds3")
    np.testing.assert_allclose(_frames(tmp_path / "ds3", ("stamp",))["stamp"] - 1000, [0.6], atol=1e-6)


@pytest.mark.parametrize("unstamped", ["image", "scan"])
def test_unset_header_stamps_are_refused(tmp_path, unstamped):
    bag = _write_bag(tmp_path / "b", unstamped=(unstamped,))
    topic = "/camera/image_raw" if unstamped == "image" else "/scan"
    text = _refused(BagImportConfig(bags=(str(bag),)), tmp_path / "ds", f"{unstamped} topic {topic} in .*stamp is 0")
    assert "unset" in text and "bag receive time is not supported" in text


# -- geometry files --------------------------------------------------------------------------------------


def test_a_geometry_file_gives_k_and_the_mounts(tmp_path):
    ranges = np.full(720, np.inf, np.float32)
    ranges[360] = 2.5  # straight ahead in the laser frame
    bag = _write_bag(tmp_path / "b", ranges=ranges)
    yaml = tmp_path / "geometry.yaml"
    yaml.write_text(
        "width: 16\nheight: 12\nK: [20, 0, 7.5, 0, 20, 5.5, 0, 0, 1]\n"
        "base_from_camera: {xyz: [0.3, 0, 0.5], pitch_deg: 20}\n"
        "base_from_lidar: {xyz: [0, 0, 0.35], yaw_deg: -90}\n"
    )
    m = import_bags(BagImportConfig(bags=(str(bag),), camera_yaml=str(yaml)), tmp_path / "ds")
    cam = m["config"]["camera"]
    assert m["source"]["geometry"] == {"camera": "camera-yaml", "lidar": "camera-yaml", "intrinsics": "camera-yaml"}
    assert m["config"]["geometry_known"] and cam["intrinsics"][0] == [20.0, 0.0, 7.5]
    from envs.specs import CameraConfig

    np.testing.assert_allclose(
        cam["extrinsics_base_from_camera"], CameraConfig(mount_xyz=(0.3, 0, 0.5)).extrinsics, atol=1e-12
    )
    scan = _frames(tmp_path / "ds", ("scan",))["scan"]
    assert (scan[:, 270] == 2.5).all()  # forward in the laser frame, which faces right
    same = load_geometry(_write(tmp_path / "g.json", json.dumps({"K": [[20, 0, 7.5], [0, 20, 5.5], [0, 0, 1]]})))
    np.testing.assert_array_equal(same.K, np.array(cam["intrinsics"]))
    toml = load_geometry(_write(tmp_path / "g.toml", "base_from_lidar = [[1,0,0,0],[0,1,0,0],[0,0,1,0.3],[0,0,0,1]]\n"))
    assert toml.base_from_lidar[2, 3] == 0.3 and toml.K is None


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "text, match",
    [
        ("K: [1, 2, 3]\n", r"K must be 3x3 numbers"),
        ("focal: 3\n", r"unknown key 'focal'.*valid keys: width, height, K"),
        ("base_from_lidar: {xyz: [0, 0], yaw_deg: 3}\n", r"base_from_lidar.xyz must be 3 numbers"),
        ("base_from_camera: [[1,0,0,0],[0,1,0,0],[0,0,-1,0],[0,0,0,1]]\n", r"mirrors"),
        ("width: [\n", r"cannot parse the geometry file"),
    ],
)
def test_bad_geometry_files(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match) as exc:
        load_geometry(_write(tmp_path / "g.yaml", text))
    _one_line(exc)


def test_a_binary_geometry_file_is_a_one_line_error(small_bag, tmp_path):
    path = tmp_path / "g.yaml"
    path.write_bytes(b"\x89\xff\x00\x01binary\xfe")
    with pytest.raises(ConfigError, match=r"cannot read the geometry file .*g\.yaml: not UTF-8 text") as exc:
        load_geometry(path)
    _one_line(exc)
    _refused(BagImportConfig(bags=(str(small_bag),), camera_yaml=str(path)), tmp_path / "ds", "g.yaml: not UTF-8")


# -- bad input ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    return _write_bag(tmp_path_factory.mktemp("small") / "small")


def _refused(config: BagImportConfig, out: Path, match: str) -> str:
    with pytest.raises(ConfigError, match=match) as exc:
        import_bags(config, out)
    assert not out.exists() or not any(out.iterdir())  # nothing written
    return _one_line(exc)


def test_a_missing_topic_lists_the_bags_topics(small_bag, tmp_path):
    text = _refused(BagImportConfig(bags=(str(small_bag),), scan_topic="/nope"), tmp_path / "ds", "scan topic /nope")
    assert "/camera/image_raw (sensor_msgs/msg/Image)" in text and "/scan (sensor_msgs/msg/LaserScan)" in text


def test_a_topic_of_the_wrong_type_says_both_types(small_bag, tmp_path):
    text = _refused(BagImportConfig(bags=(str(small_bag),), scan_topic="/camera/image_raw"), tmp_path / "ds", "type")
    assert "sensor_msgs/msg/Image" in text and "expected sensor_msgs/msg/LaserScan" in text
    _refused(
        BagImportConfig(bags=(str(small_bag),), odom_topic="/scan"), tmp_path / "ds", "expected nav_msgs/msg/Odometry"
    )


@pytest.mark.parametrize("fmt, storage", [("ros1", "sqlite3"), ("ros2", "sqlite3"), ("ros2", "mcap")])
def test_a_truncated_bag_is_named(sim, tmp_path, fmt, storage):
    bag = Path(export_bag(sim, _bag_path(tmp_path, fmt), BagExportConfig(format=fmt, storage=storage))["out"])
    data = bag if bag.is_file() else next(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    text = _refused(BagImportConfig(bags=(str(bag),)), tmp_path / "ds", "cannot read bag")
    assert str(bag) in text


def test_a_corrupt_manifest_in_out_is_named_and_left_alone(small_bag, tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    for text in ('{"status": "incomplete", "config": {', "[1, 2]"):
        (out / "manifest.json").write_text(text)
        with pytest.raises(ConfigError, match="manifest.json is not .*manifest") as exc:
            import_bags(BagImportConfig(bags=(str(small_bag),)), out)
        assert str(out / "manifest.json") in _one_line(exc) and "choose a new --out" in str(exc.value)
        assert sorted(p.name for p in out.iterdir()) == ["manifest.json"]
        assert (out / "manifest.json").read_text() == text


@pytest.mark.parametrize("error", [KeyError("conn"), IndexError("list index out of range"), RuntimeError("bug")])
def test_a_bug_while_reading_is_not_called_a_damaged_bag(small_bag, tmp_path, monkeypatch, error):
    from rosbags.highlevel import AnyReader

    def deserialize(self, raw, msgtype):
        raise error

    monkeypatch.setattr(AnyReader, "deserialize", deserialize)
    with pytest.raises(type(error)) as exc:
        import_bags(BagImportConfig(bags=(str(small_bag),)), tmp_path / "ds")
    assert type(exc.value) is type(error)  # not a ConfigError (which is a KeyError too) saying "truncated"


@pytest.mark.parametrize("compression, magic", [("LZ4", b"\x04\x22\x4d\x18"), ("BZ2", b"BZh")])
def test_a_damaged_compressed_ros1_chunk_is_named(tmp_path, monkeypatch, compression, magic):
    from rosbags.rosbag1 import Writer

    opened = Writer.open

    def open_compressed(self):
        self.set_compression(getattr(Writer.CompressionFormat, compression))
        return opened(self)

    monkeypatch.setattr(Writer, "open", open_compressed)
    bag = _write_bag(tmp_path / "c.bag", "ros1")
    monkeypatch.undo()
    data = bytearray(bag.read_bytes())
    at = data.index(magic) + len(magic)  # the chunk's compressed stream
    data[at : at + 8] = b"\x00" * 8  # lz4: a frame header of no known version; bz2: a bad block size
    bag.write_bytes(bytes(data))
    text = _refused(BagImportConfig(bags=(str(bag),)), tmp_path / "ds", "cannot read bag")
    assert str(bag) in text


def _index_record(data: bytes) -> tuple[int, int]:
    """Where the first chunk's first index record of a ROS 1 bag keeps its entry count, and its first
    entry (time sec, nsec, offset)."""
    at = data.index(b"op=\x04")  # IDXDATA: header fields op, ver, conn, count, then the data length
    count = data.index(b"count=", at) + len(b"count=")
    return count, count + 4 + 4


@pytest.mark.parametrize("damage", ["count", "time"])
def test_a_ros1_bag_whose_index_disagrees_with_itself_says_reindex(tmp_path, damage):
    bag = _write_bag(tmp_path / "i.bag", "ros1")
    data = bytearray(bag.read_bytes())
    count, entry = _index_record(data)
    if damage == "count":  # the record says 5 entries and holds 6: rosbags' reader asserts on opening
        data[count] -= 1
    else:  # the first entry's time, a second before its message's: asserted on reading the message
        data[entry] -= 1
    bag.write_bytes(bytes(data))
    text = _refused(BagImportConfig(bags=(str(bag),)), tmp_path / "ds", "its index is inconsistent")
    assert f"`rosbag reindex {bag}`" in text and "i.orig.bag" in text
    assert "AssertionError" not in text and "truncated or damaged" not in text


def test_an_assert_elsewhere_is_still_a_damaged_bag(small_bag, tmp_path, monkeypatch):
    from rosbags.highlevel import AnyReader

    def deserialize(self, raw, msgtype):
        raise AssertionError

    monkeypatch.setattr(AnyReader, "deserialize", deserialize)
    _refused(BagImportConfig(bags=(str(small_bag),)), tmp_path / "ds", "truncated or damaged")


def test_an_older_ros1_bag_format_is_named_with_its_migration(tmp_path):
    old = tmp_path / "2010.bag"
    old.write_bytes(b"#ROSRECORD V1.2\n" + b"\x00" * 64)
    text = _refused(BagImportConfig(bags=(str(old),)), tmp_path / "ds", "valid ROS 1 bag of the older format 1.2")
    assert f"`rosbag reindex {old}`" in text and "2010.orig.bag" in text and f"`rosbag fix {old} NEW.bag`" in text
    assert "damaged" not in text
    older = tmp_path / "2009.bag"
    older.write_bytes(b"#ROSRECORD V1.1\n" + b"\x00" * 64)
    _refused(BagImportConfig(bags=(str(older),)), tmp_path / "ds", "ROS 1 bag format 1.1 .*only format 2.0")


def test_no_pair_within_slop_says_the_closest_offset(tmp_path):
    bag = _write_bag(tmp_path / "late", n=3, scan_offset_s=0.5)  # images 0-0.2 s, scans 0.5-0.7 s
    text = _refused(BagImportConfig(bags=(str(bag),)), tmp_path / "ds", "no image has a scan within slop = 0.05")
    assert "-0.300 s" in text


def test_images_of_differing_sizes_and_bad_paths(tmp_path):
    bag = _write_bag(tmp_path / "mixed", n=4, sizes=[(16, 12), (16, 12), (20, 12), (16, 12)])
    _refused(BagImportConfig(bags=(str(bag),)), tmp_path / "ds", "differing sizes.*16x12 and 20x12")
    _refused(BagImportConfig(bags=(str(tmp_path / "none.bag"),)), tmp_path / "ds", "does not exist")
    (tmp_path / "x.txt").write_text("hi")
    _refused(BagImportConfig(bags=(str(tmp_path / "x.txt"),)), tmp_path / "ds", "not a bag")
    with pytest.raises(ConfigError, match="end = 1.0 must be after start = 2.0"):
        BagImportConfig(start=2.0, end=1.0)


def test_slop_is_at_least_0_and_0_pairs_equal_stamps_only(tmp_path):
    with pytest.raises(ConfigError, match=r"slop = -0.01 must be at least 0.0") as exc:
        BagImportConfig(slop=-0.01)
    _one_line(exc)
    exact = _write_bag(tmp_path / "exact", n=3)  # each scan stamped as its image
    m = import_bags(BagImportConfig(bags=(str(exact),), slop=0.0), tmp_path / "ds")
    sync = m["source"]["sync"]
    assert sync["frames"] == 3 and sync["dt"]["max_abs"] == 0.0 and m["source"]["slop"] == 0.0
    assert sync["dt"]["histogram"] == {"edges": [0.0, 0.0], "counts": [3]}
    late = _write_bag(tmp_path / "late", n=3, scan_offset_s=20e-6)
    text = _refused(BagImportConfig(bags=(str(late),), slop=0.0), tmp_path / "ds2", "no image has a scan within slop")
    assert "-20.0 µs" in text  # not +0.000 s
    assert import_bags(BagImportConfig(bags=(str(late),), slop=1e-4), tmp_path / "ds3")["total_samples"] == 3


def test_a_bag_given_twice_is_refused(tmp_path):
    one = _write_bag(tmp_path / "one.bag", "ros1", n=2)
    _refused(BagImportConfig(bags=(str(one), str(one))), tmp_path / "ds", f"bag {one} is given twice; name each")
    (tmp_path / "link.bag").symlink_to(one)
    text = _refused(BagImportConfig(bags=(str(one), str(tmp_path / "link.bag"))), tmp_path / "ds", "given twice")
    assert f"as {one} and as {tmp_path / 'link.bag'}" in text
    ros2 = _write_bag(tmp_path / "two", n=2)
    storage = next(p for p in ros2.iterdir() if p.suffix == ".db3")
    _refused(BagImportConfig(bags=(str(ros2), str(storage))), tmp_path / "ds", f"bag {ros2} is given twice")
    copy = tmp_path / "copy.bag"
    copy.write_bytes(one.read_bytes())
    text = _refused(BagImportConfig(bags=(str(one), str(copy))), tmp_path / "ds", "same recording")
    assert str(one) in text and str(copy) in text


def test_an_image_that_does_not_decode_leaves_nothing_behind(tmp_path):
    good = cv2.imencode(".png", _image(0))[1].reshape(-1)
    bad = np.r_[good[:33], np.full(50, 7, np.uint8)]  # a PNG header (16x12), then garbage
    with BagWriter(tmp_path / "b") as w:
        for i, data in enumerate([good, bad]):
            t = T0 + i * 100_000_000
            w.write("/img", bagfiles.COMPRESSED, t, {"header": {"stamp": t}, "format": "png", "data": data})
            scan = {"header": {"stamp": t}, "angle_increment": 0.1, "range_max": 5.0, "ranges": np.ones(10)}
            w.write("/scan", SCAN, t, scan)
    text = _refused(
        BagImportConfig(bags=(str(tmp_path / "b"),), image_topic="/img"), tmp_path / "ds", "cannot be decoded"
    )
    assert "at stamp 1000.100" in text and not (tmp_path / "ds").exists()


def test_export_refuses_existing_or_misnamed_outputs(sim, tmp_path):
    with pytest.raises(ConfigError, match="ends in .bag"):
        export_bag(sim, tmp_path / "run", BagExportConfig(format="ros1"))
    with pytest.raises(ConfigError, match="a ROS 2 bag is a directory"):
        export_bag(sim, tmp_path / "run.bag", BagExportConfig(format="ros2"))
    (tmp_path / "taken").mkdir()
    with pytest.raises(ConfigError, match="exists"):
        export_bag(sim, tmp_path / "taken")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]


# -- imported datasets read like generated ones -----------------------------------------------------------


def test_frame_dataset_info_and_preview_read_an_imported_dataset(sim, tmp_path):
    from envs.render import preview_dataset
    from ncl.data import FrameDataset
    from ncl_nav.experiments.datasets import dataset_info

    bag = export_bag(sim, _bag_path(tmp_path, "ros2"), BagExportConfig())["out"]
    out = tmp_path / "ds"
    import_bags(BagImportConfig(bags=(bag,), frames_per_shard=5, odom_topic="/odom"), out)
    ds = FrameDataset(out, domains="bag:run")
    item = ds[7]
    assert len(ds) == 12 and ds.num_beams == 360 and item["rgb"].shape == (3, 24, 32)
    assert item["domain"] == "bag:run" and item["shard"] == 1 and (item["mask"] == 255).all()
    info = dataset_info(str(out))
    assert info["samples"] == 12 and "bag:run" in info["lines"][0] and "12 samples" in info["lines"][1]
    r = preview_dataset(out, tmp_path / "p.png", rows=3)
    assert r["rows"] == 3 and cv2.imread(str(tmp_path / "p.png")) is not None
    # no geometry at all: still a dataset, and the preview draws it without a field of view
    bare = _write_bag(tmp_path / "bare")
    m = import_bags(BagImportConfig(bags=(str(bare),)), tmp_path / "bare_ds")
    assert m["config"]["camera"]["intrinsics"] is None and not m["config"]["geometry_known"]
    assert preview_dataset(tmp_path / "bare_ds", tmp_path / "q.png", rows=1)["rows"] == 1
    assert len(m["stats"]["chair_leg_widths"]) == LEG_WIDTH_BINS


def test_cli_export_then_import(sim, tmp_path, capsys):
    from ncl_nav.cli import Parser, bag, dataset

    p = Parser(prog="ncl-nav")
    sub = p.add_subparsers(dest="command", required=True)
    bag.add_parsers(sub)
    dataset.add_parsers(sub)

    def run(*argv):
        args = p.parse_args(list(argv))
        args.func(args)
        return json.loads(capsys.readouterr().out.strip().splitlines()[-1])

    out_bag = tmp_path / "cli.bag"
    e = run(
        "dataset",
        "export-bag",
        str(sim),
        "--out",
        str(out_bag),
        "--scan-rate",
        "7",  # not 5 or 10: a decoy at an image's own stamp would be nearer than its scan (none is written)
        "--quiet",
        "--json",
    )
    assert e["frames"] == 12 and e["decoy_scans"] > 0 and "true_scan_offsets" not in e
    assert e["format"] == "ros1"  # picked by the .bag suffix
    i = run(
        "bag", "import", str(out_bag), "--out", str(tmp_path / "ds"), "--frames-per-shard", "6", "--quiet", "--json"
    )
    assert i["samples"] == 12 and i["shards"] == 2 and i["sync"]["unused_scans"] == e["decoy_scans"]
    args = p.parse_args(
        ["bag", "import", str(out_bag), "--out", str(tmp_path / "x"), "--scan-topic", "/odom", "--quiet"]
    )
    with pytest.raises(ConfigError, match="scan topic /odom is of type nav_msgs/msg/Odometry"):
        args.func(args)


# -- the pieces ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
def test_raw_images_with_row_padding(encoding):
    rgb = _image(3, (5, 4))
    native = {
        "rgb8": rgb,
        "bgr8": rgb[..., ::-1],
        "rgba8": np.dstack([rgb, np.full((4, 5), 9, np.uint8)]),
        "bgra8": np.dstack([rgb[..., ::-1], np.full((4, 5), 9, np.uint8)]),
        "mono8": rgb[..., :1],
    }[encoding]
    row = native.reshape(4, -1)
    padded = np.hstack([row, np.full((4, 3), 77, np.uint8)])  # 3 bytes of padding a row
    msg = type(
        "Img", (), {"encoding": encoding, "height": 4, "width": 5, "step": row.shape[1] + 3, "data": padded.reshape(-1)}
    )
    want = np.repeat(rgb[..., :1], 3, axis=2) if encoding == "mono8" else rgb
    np.testing.assert_array_equal(image_to_rgb(msg), want)


def test_compressed_images_and_their_sizes():
    rgb = _image(1, (20, 10))
    png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].reshape(-1)
    jpg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].reshape(-1)
    assert compressed_size(png) == (20, 10) and compressed_size(jpg) == (20, 10) and compressed_size(b"nope") is None
    exif = b"\xff\xe1" + (65535).to_bytes(2, "big") + bytes(65533)  # an APP1 segment as long as they come
    big = np.frombuffer(jpg[:2].tobytes() + exif * 2 + jpg[2:].tobytes(), np.uint8)
    assert len(big) > 1 << 17 and compressed_size(big) == (20, 10)  # the frame header is past the first 64 KiB
    msg = type("C", (), {"format": "rgb8; png compressed bgr8", "data": png})
    np.testing.assert_array_equal(compressed_to_rgb(msg), rgb)
    with pytest.raises(ConfigError, match="cannot be decoded"):
        compressed_to_rgb(type("C", (), {"format": "jpeg", "data": np.zeros(10, np.uint8)}))
    with pytest.raises(ConfigError, match="'bayer_rggb8' is not supported; supported: rgb8"):
        image_to_rgb(type("I", (), {"encoding": "bayer_rggb8", "height": 1, "width": 1, "step": 1, "data": b"x"}))


def test_optional_shard_arrays_are_written_only_when_given(sim, tmp_path):
    shard = sim / "shard-00000.npz"
    assert "stamp.npy" not in zipfile.ZipFile(shard).namelist()  # a generated dataset keeps its bytes
    a, meta = read_shard(shard, ("stamp", "velocity"))
    assert a["stamp"].shape == (6,) and np.isnan(a["stamp"]).all() and a["velocity"].shape == (6, 2)
    with pytest.raises(KeyError, match="valid: rgb, .*stamp, velocity"):
        read_shard(shard, ("speed",))
    arrays, _ = read_shard(shard)
    arrays["stamp"] = np.arange(6, dtype=np.float64)
    bagfiles.write_shard(tmp_path / "s.npz", arrays, meta)
    names = zipfile.ZipFile(tmp_path / "s.npz").namelist()
    assert names[-2:] == ["stamp.npy", "meta.json"] and "velocity.npy" not in names
    stamp = np.load(io.BytesIO(zipfile.ZipFile(tmp_path / "s.npz").read("stamp.npy")))
    np.testing.assert_array_equal(stamp, np.arange(6))
