"""World + sensors: determinism, exact lidar ranges, labels the lidar cannot see."""

import dataclasses
import math

import numpy as np
import pybullet as p
import pytest

from envs import semantics as sem
from envs.building import generate_building, single_room
from envs.domains import builtin_domain
from envs.objects import ObjectSpec, Part
from envs.objects import chair as chair_spec
from envs.specs import CameraConfig, LidarConfig, RobotConfig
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


def _pushed(obj: ObjectSpec, width=12.0, depth=10.0, seconds=6.0):
    """Drive at full speed from (3, 5) towards +x into ``obj``; the robot's states and the object's
    final position."""
    with World(single_room(builtin_domain("office"), width, depth, [obj])) as w:
        w.reset_robot(3.0, 5.0, 0.0)
        states, touched = [], False
        for _ in range(int(seconds * w.control_hz)):
            touched |= bool(w.step(1.0, 0.0))
            states.append(w.robot.state())
        pos, _ = p.getBasePositionAndOrientation(w.object_bodies[0], physicsClientId=w.client)
        return states, touched, pos


@pytest.mark.parametrize("h", [0.12, 0.20])
def test_a_low_box_is_pushed_not_driven_over(h):
    # The old world fixed every box in place: the robot climbed a 6-20 cm box (the generator's
    # are 8-20 cm) and drove on 2.8-3 m past it at up to 1.7 m/s. A box taller than the chassis
    # clearance now moves ahead of the bumper; the robot stays on the floor, within its limit.
    hx = 0.2
    box = dataclasses.replace(_box(6.0, 5.0, h=h, half=hx), half_extents=(hx, 0.4), mass=8.0)
    box = dataclasses.replace(box, parts=[dataclasses.replace(box.parts[0], size=(hx, 0.4, h / 2))])
    states, touched, pos = _pushed(box)
    front = 0.5 * RobotConfig().footprint[0]
    assert touched
    assert pos[0] > 6.5  # pushed forward...
    assert all(s.x + front < pos[0] + hx + 0.05 for s in states[-10:])  # ...and still ahead of the robot
    assert max(s.z for s in states) < 0.19 + 0.03  # never climbed onto it
    assert max(s.v for s in states) <= 1.05


def test_a_fixed_object_stays_put_and_a_chair_is_pushed():
    table = dataclasses.replace(_box(6.0, 5.0, h=0.7, half=0.3), kind="table")  # mass 0: fixed
    states, touched, pos = _pushed(table, seconds=4.0)
    assert touched and pos[0] == pytest.approx(6.0) and max(s.x for s in states) < 6.0
    chair = chair_spec(np.random.default_rng(0), (0.2, 0.2, 0.2), (0.5, 0.3, 0.2), (0.012, 0.02))
    assert chair.mass > 0
    _, touched, pos = _pushed(dataclasses.replace(chair, x=6.0, y=5.0), seconds=4.0)
    assert touched and pos[0] > 6.3


@pytest.mark.parametrize("domain, seed", [("office", 3), ("cafeteria", 1)])
def test_movable_objects_rest_where_they_were_put(domain, seed):
    # Woken, dynamic chairs and boxes settle into their floor contact and stay: untouched, they
    # neither drift nor jump, so a building's geometry stays what its layout says. (Colliding
    # with tables and walls too, a chair of cafeteria 1 set against a wall jumped 4 cm when
    # woken, and one tucked under a table in the lab 10 cm — beside the robot, which wakes it.)
    b = generate_building(builtin_domain(domain), seed)
    movable = [k for k, o in enumerate(b.objects) if o.mass > 0]
    assert movable

    def positions(w):
        return np.array(
            [p.getBasePositionAndOrientation(w.object_bodies[k], physicsClientId=w.client)[0] for k in movable]
        )

    with World(b) as w:
        start = positions(w)
        for k in movable:
            p.changeDynamics(
                w.object_bodies[k], -1, activationState=p.ACTIVATION_STATE_WAKE_UP, physicsClientId=w.client
            )
        for _ in range(2 * w.physics_hz):
            p.stepSimulation(physicsClientId=w.client)
        settled = positions(w)
    assert np.abs(settled - start).max() < 1e-3


def test_a_pushed_object_is_back_in_its_place_at_the_next_reset():
    # Episodes that share a building must not inherit a push: the map, the start/goal draws and
    # the gauntlet's leg positions are the layout's.
    box = dataclasses.replace(_box(6.0, 5.0, h=0.15, half=0.2), mass=5.0)
    with World(single_room(builtin_domain("office"), 12, 10, [box])) as w:
        body = w.object_bodies[0]
        home = p.getBasePositionAndOrientation(body, physicsClientId=w.client)
        w.reset_robot(3.0, 5.0, 0.0)
        assert w.restore_objects() == 0  # nothing pushed yet: nothing to put back
        for _ in range(40):
            w.step(1.0, 0.0)
        assert p.getBasePositionAndOrientation(body, physicsClientId=w.client)[0][0] > 6.5
        w.reset_robot(3.0, 5.0, 0.0)
        back = p.getBasePositionAndOrientation(body, physicsClientId=w.client)
        assert np.allclose(back[0], home[0], atol=1e-3) and np.allclose(back[1], home[1], atol=1e-3)
        assert w.restore_objects() == 0
