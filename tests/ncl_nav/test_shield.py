"""The safety shield: its verdict follows the mask in view and the lidar out of view."""

import numpy as np
import pytest

from envs.robot import RobotConfig
from envs.sensors import CameraConfig, LidarConfig
from ncl_nav.shield import Shield, ShieldConfig

MASK = (40, 30)


def _shield(mode="mask"):
    return Shield(ShieldConfig(mode), CameraConfig(), RobotConfig(), LidarConfig(), MASK)


def _mask_with_obstacle(shield, x0, x1, half_width=0.1):
    """A free mask except the cells whose floor point lies x0..x1 ahead, |y| < half_width."""
    pts, hits = shield._ground
    blocked = hits & (pts[:, 0] > x0) & (pts[:, 0] < x1) & (np.abs(pts[:, 1]) < half_width)
    assert blocked.any(), "the obstacle must be in the camera's view"
    return (~blocked).reshape(MASK[1], MASK[0]).astype(np.uint8)


CLEAR_SCAN = np.full(360, 5.0, np.float32)


def test_mask_obstacle_ahead_rejects_forward_and_free_mask_admits_it():
    s = _shield()
    s.observe(_mask_with_obstacle(s, 1.2, 1.6), CLEAR_SCAN, (0.0, 0.0, 0.0))
    assert not s.admissible(1.0, 0.0, (0.0, 0.0, 0.0))
    assert s.admissible(0.3, 0.0, (0.0, 0.0, 0.0))  # 0.3 m in a second stays short of it
    v, w, intervened = s.filter(1.0, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0))
    assert intervened and s.admissible(v, w, (0.0, 0.0, 0.0))
    free = _shield()
    scan = CLEAR_SCAN.copy()
    scan[0] = 1.4  # the lidar sees the leg, but in view the mask is trusted
    free.observe(np.ones((MASK[1], MASK[0]), np.uint8), scan, (0.0, 0.0, 0.0))
    assert free.admissible(1.0, 0.0, (0.0, 0.0, 0.0))


def test_lidar_covers_what_the_camera_cannot_see():
    s = _shield()
    scan = CLEAR_SCAN.copy()
    scan[180] = 0.7  # 0.7 m behind
    s.observe(np.ones((MASK[1], MASK[0]), np.uint8), scan, (0.0, 0.0, 0.0))
    assert not s.admissible(-0.5, 0.0, (0.0, 0.0, 0.0))
    assert s.admissible(0.5, 0.0, (0.0, 0.0, 0.0))


def test_lidar_mode_ignores_the_mask_and_none_admits_all():
    lidar = _shield("lidar")
    lidar.observe(_mask_with_obstacle(lidar, 1.2, 1.6), CLEAR_SCAN, (0.0, 0.0, 0.0))
    assert lidar.admissible(1.0, 0.0, (0.0, 0.0, 0.0))
    none = _shield("none")
    scan = CLEAR_SCAN.copy()
    scan[0] = 0.5
    none.observe(np.ones((MASK[1], MASK[0]), np.uint8), scan, (0.0, 0.0, 0.0))
    assert none.admissible(1.0, 0.0, (0.0, 0.0, 0.0))


def test_mask_obstacles_are_remembered_after_they_leave_the_view():
    s = _shield()
    s.observe(_mask_with_obstacle(s, 1.0, 1.2), CLEAR_SCAN, (0.0, 0.0, 0.0))
    s.observe(np.ones((MASK[1], MASK[0]), np.uint8), CLEAR_SCAN, (0.6, 0.0, 0.0))  # now in the blind zone
    assert not s.admissible(0.5, 0.0, (0.6, 0.0, 0.0))
    s.reset()
    assert s.admissible(0.5, 0.0, (0.6, 0.0, 0.0))


def test_sweep_follows_the_unicycle_model():
    s = _shield()
    straight = s.sweep(1.0, 0.0, (1.0, 2.0, np.pi / 2))
    assert np.allclose(straight[-1], [1.0, 3.0, np.pi / 2])
    arc = s.sweep(1.0, 1.0, (0.0, 0.0, 0.0))
    assert np.allclose(arc[-1], [np.sin(1.0), 1 - np.cos(1.0), 1.0])


def test_bad_mode():
    with pytest.raises(ValueError, match="mask, lidar, none"):
        ShieldConfig("camera")


def test_random_policy_with_oracle_and_shield_does_not_collide():
    import gymnasium as gym

    import ncl_nav  # noqa: F401

    env = gym.make("NCLIndoorNav-v0", config="fast", shield="mask", terminate_on_collision=False)
    rng = np.random.default_rng(0)
    collisions = 0
    for episode in range(3):
        env.reset(seed=episode)
        for _ in range(100):
            *_, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            collisions += info["collision"]
            if terminated or truncated:
                break
    env.close()
    assert collisions == 0
