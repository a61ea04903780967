"""World + sensors: determinism, exact lidar ranges, labels the lidar cannot see."""

import math

import numpy as np
import pytest

from envs import semantics as sem
from envs.building import generate_building, single_room
from envs.domains import builtin_domain
from envs.objects import ObjectSpec, Part
from envs.specs import CameraConfig, LidarConfig
from envs.world import World

EXACT_LIDAR = LidarConfig(noise_std=0.0, dropout=0.0)


def _leg(x, y, r=0.015, h=0.43):
    return ObjectSpec("leg", [Part("cylinder", (r, h), (0, 0, h / 2), (0.2, 0.2, 0.2), sem.CHAIR_LEG)], (r, r), x, y)


def _box(x, y, h=0.15, half=0.2):
    return ObjectSpec(
        "box", [Part("box", (half, half, h / 2), (0, 0, h / 2), (0.8, 0.5, 0.2), sem.LOW_OBSTACLE)], (half, half), x, y
    )


@pytest.fixture
def office():
    return builtin_domain("office")


def test_same_seed_gives_identical_scene_and_images(office):
    frames = []
    for _ in range(2):
        with World(generate_building(office, 21)) as w:
            free = w.grid.free_space(0.5)
            rng = np.random.default_rng(3)
            x, y = w.grid.sample_free(free, rng)
            w.reset_robot(x, y, 0.7)
            w.step(0.5, 0.3)
            frames.append(w.observe(np.random.default_rng(5)))
    a, b = frames
    assert a.rgb.tobytes() == b.rgb.tobytes() and a.labels.tobytes() == b.labels.tobytes()
    assert a.scan.tobytes() == b.scan.tobytes() and np.array_equal(a.pose, b.pose)
    with World(generate_building(office, 22)) as w:
        w.reset_robot(*a.pose[:2], 0.7)
        assert w.observe(np.random.default_rng(5)).rgb.tobytes() != a.rgb.tobytes()


def test_lidar_reads_a_single_chair_leg_within_1cm(office):
    r = 0.015
    building = single_room(office, 8, 6, [_leg(4.0, 3.0, r)])
    with World(building, lidar=EXACT_LIDAR) as w:
        w.reset_robot(2.5, 3.0, 0.0)
        f = w.observe()
        x, y, yaw = (float(v) for v in f.pose)
        bearing = math.atan2(3.0 - y, 4.0 - x) - yaw
        beam = int(round(math.degrees(bearing))) % 360
        expected = math.hypot(4.0 - x, 3.0 - y) - r
        assert f.scan_class[beam] == sem.CHAIR_LEG
        assert abs(f.scan[beam] - expected) < 0.01, (f.scan[beam], expected)
        # The beam behind sees the wall 2.5 m away (the room's inner face at x = 0.06).
        assert f.scan_class[180] == sem.WALL and abs(f.scan[180] - (x - 0.06)) < 0.01


def test_chair_leg_is_one_to_three_pixels_wide_at_1_5m(office):
    building = single_room(office, 8, 6, [_leg(4.0, 3.0, 0.0125)])
    with World(building, camera=CameraConfig(160, 120, noise_std=0)) as w:
        w.reset_robot(4.0 - 1.5 - 0.30, 3.0, 0.0)  # camera 0.30 m ahead of the base centre
        labels = w.observe().labels
    cols = np.nonzero((labels == sem.CHAIR_LEG).any(axis=0))[0]
    assert 1 <= cols.size <= 3


def test_low_box_is_invisible_to_lidar_but_labelled(office):
    building = single_room(office, 8, 6, [_box(4.2, 3.0)])
    with World(building, lidar=EXACT_LIDAR) as w:
        w.reset_robot(3.2, 3.0, 0.0)  # the far wall is 4.74 m ahead, within range
        f = w.observe()
    assert (f.labels == sem.LOW_OBSTACLE).sum() > 20
    assert sem.LOW_OBSTACLE not in f.scan_class
    assert f.scan_class[0] == sem.WALL and f.scan[0] > 4.5


def test_labels_tell_legs_from_seats_and_floor_is_freespace(office):
    b = generate_building(builtin_domain("cafeteria"), 2)
    with World(b) as w:
        free = w.grid.free_space(0.5)
        rng = np.random.default_rng(0)
        seen = set()
        fractions = []
        for _ in range(12):
            w.reset_robot(*w.grid.sample_free(free, rng), float(rng.uniform(-3, 3)))
            f = w.observe()
            seen |= set(np.unique(f.labels).tolist())
            fractions.append(f.freespace.mean())
            assert np.array_equal(f.freespace, (f.labels == sem.FLOOR).astype(np.uint8))
    assert {sem.FLOOR, sem.WALL, sem.CHAIR_LEG, sem.CHAIR_BODY} <= seen
    assert 0.2 < np.mean(fractions) < 0.9


def test_lidar_never_sees_the_robot_and_respects_range(office):
    with World(single_room(office, 12, 12), lidar=EXACT_LIDAR) as w:
        w.reset_robot(6.0, 6.0, 0.3)
        f = w.observe()
    assert sem.ROBOT not in f.scan_class
    assert f.scan.dtype == np.float32 and f.scan.shape == (360,)
    assert (f.scan >= 0.05).all() and (f.scan <= 5.0).all()
    assert (f.scan_class[f.scan >= 5.0] == sem.VOID).all()  # 6 m to the walls: beyond range


def test_misregistration_rotates_the_scan(office):
    building = single_room(office, 8, 6, [_leg(4.0, 3.0)])
    building.lidar_yaw_offset = math.radians(10)
    with World(building, lidar=EXACT_LIDAR) as w:
        w.reset_robot(2.5, 3.0, 0.0)
        f = w.observe()
    leg_beams = np.nonzero(f.scan_class == sem.CHAIR_LEG)[0]
    # Mounted 10° to the left, the leg straight ahead appears at beam ≈ 350 (i.e. -10°).
    assert leg_beams.size and all(abs(((b - 350 + 180) % 360) - 180) <= 2 for b in leg_beams)


def test_bad_camera_and_lidar_configs():
    with pytest.raises(ValueError, match="resolution"):
        CameraConfig(4, 4)
    with pytest.raises(ValueError, match="dropout"):
        LidarConfig(dropout=1.5)


def test_contacts_report_their_semantic_class(office):
    building = single_room(office, 8, 6, [_leg(3.2, 3.0, 0.015)])
    with World(building) as w:
        w.reset_robot(2.5, 3.0, 0.0)
        touched = []
        for _ in range(10):
            touched += w.step(0.5, 0.0)
        classes = {w.body_class(b, link) for b, link in touched}
    assert classes == {sem.CHAIR_LEG}


def test_paper_resolution_640x480(office):
    with World(single_room(office, 8, 6, [_leg(4.0, 3.0)]), camera=CameraConfig(640, 480)) as w:
        w.reset_robot(2.5, 3.0, 0.0)
        f = w.observe()
    assert f.rgb.shape == (480, 640, 3) and f.labels.shape == (480, 640)
    assert (f.labels == sem.CHAIR_LEG).any() and f.freespace.mean() > 0.3
