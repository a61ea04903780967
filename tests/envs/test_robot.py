"""Skid-steer drive: the achieved (v, ω) follows the command; limits are enforced."""

import math

import pybullet as p
import pytest

from envs.building import single_room
from envs.domains import builtin_domain
from envs.world import World


@pytest.fixture(scope="module")
def world():
    w = World(single_room(builtin_domain("office"), 30, 30))
    yield w
    w.close()


def _measure(world, v, omega, settle=10, window=10):
    world.reset_robot(15.0, 15.0, 0.0)
    for _ in range(settle):
        world.step(v, omega)
    turned, travelled, prev = 0.0, 0.0, world.robot.state()
    for _ in range(window):
        world.step(v, omega)
        s = world.robot.state()
        turned += (s.yaw - prev.yaw + math.pi) % (2 * math.pi) - math.pi
        travelled += math.copysign(math.hypot(s.x - prev.x, s.y - prev.y), s.v)
        prev = s
    t = window / world.control_hz
    return travelled / t, turned / t


@pytest.mark.parametrize("v, omega", [(0.8, 0.0), (-0.4, 0.0), (0.5, 0.8), (0.3, -1.0), (0.0, 1.2)])
def test_drive_matches_command(world, v, omega):
    v_meas, w_meas = _measure(world, v, omega)
    assert abs(v_meas - v) < 0.08, (v_meas, v)
    assert abs(w_meas - omega) < 0.12, (w_meas, omega)


def test_commands_are_clipped_to_limits(world):
    assert world.robot.command(5.0, -9.0) == (1.0, -1.5)
    v_meas, _ = _measure(world, 3.0, 0.0, settle=15)
    assert v_meas < 1.08


def test_robot_stays_upright_and_footprint_is_summit_class(world):
    length, width = world.robot.config.footprint
    assert 0.6 <= length <= 0.8 and 0.5 <= width <= 0.7
    _measure(world, 1.0, 1.5)
    assert world.robot.state().z == pytest.approx(0.19, abs=0.02)


def test_physics_and_control_rates(world):
    assert world.physics_hz == 240 and world.control_hz == 10
    with pytest.raises(ValueError, match="multiple"):
        World(single_room(builtin_domain("office")), physics_hz=240, control_hz=7)


def _forward_and_yaw_rate(world) -> tuple[float, float]:
    lin, ang = p.getBaseVelocity(world.robot.body, physicsClientId=world.client)
    yaw = world.robot.state().yaw
    return lin[0] * math.cos(yaw) + lin[1] * math.sin(yaw), ang[2]


@pytest.mark.parametrize("v, omega", [(1.0, 0.0), (-1.0, 0.0), (1.0, 1.5), (0.0, 1.5), (0.5, -1.5), (3.0, 0.0)])
def test_speed_never_exceeds_the_limits_from_rest(world, v, omega):
    # Sampled at the physics rate (240 Hz), not only at control steps: the old PI loop wound its
    # integral up while accelerating and reached 1.15 m/s against a 1.0 m/s limit.
    world.reset_robot(15.0, 15.0, 0.0)
    c = world.robot.config
    world.robot.command(v, omega)
    peak_v = peak_w = 0.0
    for _ in range(3 * world.physics_hz):
        world.robot.update(1.0 / world.physics_hz)
        p.stepSimulation(physicsClientId=world.client)
        fwd, yaw_rate = _forward_and_yaw_rate(world)
        peak_v, peak_w = max(peak_v, abs(fwd)), max(peak_w, abs(yaw_rate))
    assert peak_v <= 1.05 * c.max_linear, peak_v
    assert peak_w <= 1.05 * c.max_angular, peak_w
    # ...while still reaching what was asked (to within the skid-steer slip)
    assert peak_v >= 0.9 * min(abs(v), c.max_linear)
    assert peak_w >= 0.9 * abs(omega)


def test_a_robot_held_still_does_not_wind_up_and_surge(world):
    # Blocked for 2 s (a bumper against something), then released: the command's integral must
    # not have grown meanwhile, or the base surges past its limit once free.
    world.reset_robot(15.0, 15.0, 0.0)
    world.robot.command(1.0, 0.0)
    for _ in range(2 * world.physics_hz):
        p.resetBaseVelocity(world.robot.body, [0, 0, 0], [0, 0, 0], physicsClientId=world.client)
        world.robot.update(1.0 / world.physics_hz)
        p.stepSimulation(physicsClientId=world.client)
    peak = 0.0
    for _ in range(2 * world.physics_hz):
        world.robot.update(1.0 / world.physics_hz)
        p.stepSimulation(physicsClientId=world.client)
        peak = max(peak, _forward_and_yaw_rate(world)[0])
    assert peak <= 1.05 * world.robot.config.max_linear, peak


@pytest.mark.parametrize("before, seconds", [((1.0, 1.5), 20.0), ((0.0, 1.5), 20.0)])
def test_the_base_stops_when_told_after_a_long_full_speed_turn(world, before, seconds):
    # A turn at the speed limit holds the forward command at its clip; an integral that kept
    # growing there (or froze outside its band) left the base rolling at 0.15-0.6 m/s after
    # a stop command — the shield's stop would not be obeyed.
    world.reset_robot(15.0, 15.0, 0.0)
    for _ in range(int(seconds * world.control_hz)):
        world.step(*before)
    for _ in range(3 * world.control_hz):
        world.step(0.0, 0.0)
    s = world.robot.state()
    assert abs(s.v) < 0.02 and abs(s.omega) < 0.02, (s.v, s.omega)


@pytest.mark.parametrize("yaw, world_velocity", [(0.0, (0.0, 0.6)), (math.pi / 2, (-0.6, 0.0)), (math.pi, (0.0, -0.6))])
def test_the_state_reads_the_sideways_slide_in_the_body_frame_left_positive(world, yaw, world_velocity):
    # The shield's sweep carries RobotState.v_lat: a slide read with the wrong sign or frame would
    # push the sweep away from the side the robot really slides to.
    world.reset_robot(15.0, 15.0, yaw)
    body = world.robot.body
    p.resetBaseVelocity(body, [*world_velocity, 0.0], [0.0, 0.0, 0.0], physicsClientId=world.client)
    s = world.robot.state()
    assert s.v_lat == pytest.approx(0.6, abs=1e-6) and s.v == pytest.approx(0.0, abs=1e-6)
