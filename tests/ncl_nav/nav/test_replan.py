"""Replanning when stuck: the detector, the costmap's inflated obstacles on the planning grid, the
rerouted waypoint, and the env's wiring."""

import math

import gymnasium as gym
import numpy as np

import ncl_nav  # noqa: F401  (registers the env)
from envs.planning import OccupancyGrid
from ncl_nav.nav.replan import STUCK_DISTANCE, StuckDetector, blocked_cells
from ncl_nav.nav.task import Floor, NavTask


def _room(width=8.0, depth=4.0, res=0.1):
    occupied = np.zeros((int(depth / res), int(width / res)), bool)
    occupied[[0, -1], :] = occupied[:, [0, -1]] = True
    grid = OccupancyGrid(occupied, res)
    return Floor(grid, ~occupied, ~occupied, "room")


def test_the_detector_needs_both_no_progress_and_a_shield_holding_the_robot():
    d = StuckDetector(10)
    d.reset((0.0, 0.0))
    assert not any(d.update((0.0, 0.0), True) for _ in range(9))
    assert d.update((0.0, 0.0), True)  # ten steps held on the spot
    d.reset((0.0, 0.0))
    assert not any(d.update((0.0, 0.0), False) for _ in range(20))  # standing still of its own accord
    d.reset((0.0, 0.0))
    assert not any(d.update((0.05 * i, 0.0), True) for i in range(1, 21))  # held, but getting somewhere
    d.reset((0.0, 0.0))
    assert d.update((0.0, 0.0), True) is False
    assert not StuckDetector(0).update((0.0, 0.0), True)  # 0 steps: never
    assert 0.05 * 10 > STUCK_DISTANCE  # the "getting somewhere" window moved more than the threshold


def test_blocked_cells_inflate_each_point_by_the_given_radius():
    floor = _room()
    blocked = blocked_cells(floor.grid, np.array([[4.05, 2.05], [100.0, 100.0]]), 0.3)  # one off the grid
    rows, cols = np.nonzero(blocked)
    centres = np.c_[(cols + 0.5) * 0.1, (rows + 0.5) * 0.1]
    dist = np.hypot(centres[:, 0] - 4.05, centres[:, 1] - 2.05)
    assert dist.max() <= 0.3 + 1e-9 and blocked[20, 40 + 3] and not blocked[20, 40 + 4]
    assert not blocked_cells(floor.grid, np.zeros((0, 2)), 0.3).any()


def test_replanning_routes_the_waypoint_around_an_obstacle_on_the_map_route():
    floor = _room()
    task = NavTask(floor, (1.0, 2.0), (7.0, 2.0), 6.0, 0.5, 1.5)
    task.begin(3.0, 2.0)
    assert abs(task.waypoint[1] - 2.0) < 0.06  # the map's route: straight ahead
    chair = np.array([[x, y] for x in np.arange(3.8, 4.3, 0.05) for y in np.arange(1.5, 2.6, 0.05)])
    assert task.replan(blocked_cells(floor.grid, chair, 0.4), 3.0, 2.0, 0.4)
    wx, wy = task.waypoint
    assert abs(wy - 2.0) > 0.3 and math.hypot(wx - 3.0, wy - 2.0) <= 1.5 * math.sqrt(2) + 0.1
    # Progress is still measured on the true floor, not the detour.
    assert abs(task.geodesic(3.0, 2.0) - 4.0) < 0.2


def test_replanning_keeps_the_map_route_when_the_obstacles_cut_the_goal_off():
    floor = _room()
    task = NavTask(floor, (1.0, 2.0), (7.0, 2.0), 6.0, 0.5, 1.5)
    task.begin(3.0, 2.0)
    field, waypoint = task.map_field.copy(), task.waypoint
    wall = np.array([[4.0, y] for y in np.arange(0.0, 4.0, 0.05)])  # a false obstacle across the room
    assert not task.replan(blocked_cells(floor.grid, wall, 0.4), 3.0, 2.0, 0.4)
    assert np.array_equal(task.map_field, field) and task.waypoint == waypoint
    on_goal = np.array([[7.0, 2.0]])
    assert not task.replan(blocked_cells(floor.grid, on_goal, 0.4), 3.0, 2.0, 0.4)


def test_the_env_replans_when_its_detector_says_stuck_and_reports_it():
    env = gym.make("NCLIndoorNav-v0", perception="oracle", resolution=(80, 60), mask_size=(16, 12))
    try:
        _, info = env.reset(seed=3)
        base = env.unwrapped
        assert info["replanned"] is False and base._stuck.steps == round(base.config.replan_after * 10)
        calls = []
        base._stuck.update = lambda xy, intervened: True
        base.task.replan = lambda blocked, x, y, reach: calls.append(blocked.shape) or True
        _, _, _, _, info = env.step(np.zeros(2, np.float32))
        assert info["replanned"] is True and calls == [base.task.grid.occupied.shape]
        # ... and the shield backs the stuck robot up on the next step (its recovery), whatever the policy asks.
        assert info["shield_recovery"] is False
        base._stuck.update = lambda xy, intervened: False
        _, _, _, _, info = env.step(np.array([1.0, 0.0], np.float32))
        assert info["shield_recovery"] and info["shield_intervened"] and info["executed_action"][0] < 0.0
        # The back-up's steps are interventions, but not toward being stuck again.
        seen = []
        base._stuck.update = lambda xy, intervened: seen.append(intervened) or False
        _, _, _, _, info = env.step(np.array([1.0, 0.0], np.float32))
        assert info["shield_recovery"] and info["shield_intervened"] and seen == [False]
    finally:
        env.close()
    never = gym.make("NCLIndoorNav-v0", perception="oracle", resolution=(80, 60), mask_size=(16, 12), replan_after=0)
    try:
        never.reset(seed=3)
        assert never.unwrapped._stuck.steps == 0
    finally:
        never.close()
