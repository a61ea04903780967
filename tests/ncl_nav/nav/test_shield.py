"""The safety shield: its verdict follows the mask in view and the lidar out of view, and its
costmap keeps what has left the view."""

import numpy as np
import pytest

from envs.config import ConfigError
from envs.specs import CameraConfig, LidarConfig, RobotConfig
from ncl_nav.nav.shield import (
    BLIND_RECOVERY_BUDGET,
    BLIND_RECOVERY_SPEED,
    LOOK_RATE,
    RECOVERY_SPEED,
    RECOVERY_STEPS,
    Shield,
    ShieldConfig,
)

CAMERA = CameraConfig()  # 160x120: 4x4 pixels per cell of a 40x30 shield grid
CELLS = ShieldConfig().cells  # None: every pixel
FREE = np.ones((CAMERA.height, CAMERA.width), np.uint8)


def _shield(mode="mask", cells=CELLS):
    return Shield(ShieldConfig(mode, cells=cells), CAMERA, RobotConfig(), LidarConfig())


def _mask_with_obstacle(shield, x0, x1, half_width=0.1):
    """A free camera-resolution mask except the pixels of the cells whose floor point lies x0..x1
    ahead, |y| < half_width."""
    pts, _, cell = shield._ground
    inside = (pts[:, 0] > x0) & (pts[:, 0] < x1) & (np.abs(pts[:, 1]) < half_width)
    assert inside.any(), "the obstacle must be in the camera's view"
    w, h = shield.cells
    cells = np.ones(w * h, np.uint8)
    cells[cell[inside]] = 0
    return np.kron(cells.reshape(h, w), np.ones((CAMERA.height // h, CAMERA.width // w), np.uint8))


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
    free.observe(FREE, scan, (0.0, 0.0, 0.0))
    assert free.admissible(1.0, 0.0, (0.0, 0.0, 0.0))


def test_lidar_covers_what_the_camera_cannot_see():
    s = _shield()
    scan = CLEAR_SCAN.copy()
    scan[180] = 0.7  # 0.7 m behind
    s.observe(FREE, scan, (0.0, 0.0, 0.0))
    assert not s.admissible(-0.5, 0.0, (0.0, 0.0, 0.0))
    assert s.admissible(0.5, 0.0, (0.0, 0.0, 0.0))


def test_lidar_mode_ignores_the_mask_and_none_admits_all():
    lidar = _shield("lidar")
    lidar.observe(_mask_with_obstacle(lidar, 1.2, 1.6), CLEAR_SCAN, (0.0, 0.0, 0.0))
    assert lidar.admissible(1.0, 0.0, (0.0, 0.0, 0.0))
    none = _shield("none")
    scan = CLEAR_SCAN.copy()
    scan[0] = 0.5
    none.observe(FREE, scan, (0.0, 0.0, 0.0))
    assert none.admissible(1.0, 0.0, (0.0, 0.0, 0.0))


def test_mask_obstacles_are_remembered_after_they_leave_the_view():
    s = _shield()
    s.observe(_mask_with_obstacle(s, 1.0, 1.2), CLEAR_SCAN, (0.0, 0.0, 0.0))
    s.observe(FREE, CLEAR_SCAN, (0.6, 0.0, 0.0))  # now in the blind zone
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


def test_bad_config_values_name_the_field():
    with pytest.raises(ConfigError, match="horizon"):
        ShieldConfig(horizon=0.0)
    with pytest.raises(ConfigError, match="cells"):
        ShieldConfig(cells=(0, 30))
    with pytest.raises(ValueError, match="camera resolution"):
        _shield().observe(np.ones((30, 40), np.uint8), CLEAR_SCAN, (0.0, 0.0, 0.0))  # an observation-size mask


def test_a_one_pixel_obstacle_blocks_its_whole_cell_of_the_shield_grid():
    s = _shield(cells=(40, 30))
    pts, _, cell = s._ground
    ahead = np.flatnonzero((pts[:, 0] > 1.0) & (pts[:, 0] < 1.3) & (np.abs(pts[:, 1]) < 0.05))
    assert ahead.size
    r, c = divmod(int(cell[ahead[0]]), 40)
    mask = FREE.copy()
    mask[4 * r + 1, 4 * c + 2] = 0  # one pixel of that cell: a chair leg far away
    s.observe(mask, CLEAR_SCAN, (0.0, 0.0, 0.0))
    samples = pts[cell == cell[ahead[0]]]  # the cell's floor sample, marking its costmap cell
    assert len(s._points) == len(samples) == 1
    assert np.abs(s._points - samples).max() <= s.costmap.resolution
    assert not s.admissible(1.0, 0.0, (0.0, 0.0, 0.0))


def test_by_default_every_pixel_is_projected_and_a_one_pixel_leg_marks_its_floor_point():
    s = _shield()
    assert s.cells == (CAMERA.width, CAMERA.height)
    pts, hits, cell = s._ground
    i = int(np.flatnonzero((pts[:, 0] > 1.1) & (pts[:, 0] < 1.2) & (np.abs(pts[:, 1]) < 0.02))[0])
    r, c = divmod(int(cell[i]), CAMERA.width)
    mask = FREE.copy()
    mask[r, c] = 0
    s.observe(mask, CLEAR_SCAN, (0.0, 0.0, 0.0))
    assert len(s._points) == 1 and np.abs(s._points[0] - pts[i]).max() <= s.costmap.resolution
    assert not s.admissible(1.0, 0.0, (0.0, 0.0, 0.0))


def test_only_an_obstacles_lower_edge_is_marked_not_its_projection_behind_it():
    """A wall fills the image above a row: its pixels' floor points lie behind it (in the next room);
    only the row where it meets the floor marks the costmap."""
    s = _shield()
    pts, _, cell = s._ground
    rows = cell // CAMERA.width
    mask = FREE.copy()
    mask[:70] = 0  # a wall from row 69 up
    s.observe(mask, CLEAR_SCAN, (0.0, 0.0, 0.0))
    edge = pts[rows == 69]
    assert len(s._points) and np.abs(np.hypot(*s._points.T)[:, None] - np.hypot(*edge.T)[None]).min(axis=1).max() < 0.1
    behind = pts[rows < 60]  # where the wall's higher pixels would project
    far = s.costmap.obstacle_points()
    assert np.hypot(*far.T).max() < np.hypot(*behind.T).min()


def test_a_box_the_camera_sees_over_is_marked_from_its_lower_edge_to_where_the_floor_shows_again():
    """A low box: rows 70-89 of a column band are obstacle with floor above and below. Its top
    projects behind its near face; the whole run is marked (its far end stays in the costmap), up
    to ``seen_over`` metres beyond the lower edge; with ``seen_over=0`` only the lower edge marks."""
    pts, _, cell = _shield()._ground
    rows, cols = cell // CAMERA.width, cell % CAMERA.width
    mask = FREE.copy()
    mask[70:90, 60:100] = 0
    band = (cols >= 60) & (cols < 100)
    near = np.hypot(*pts[band & (rows == 89)].T).max()
    far = np.hypot(*pts[band & (rows == 70)].T).max()
    assert far - near > 0.3  # the run spans floor well beyond the lower edge's
    assert 0.0 < ShieldConfig().seen_over < far - near  # on by default, bounded (chair seats: safety.md)
    for seen_over, reach in ((1.5, far), (0.0, near)):
        s = Shield(ShieldConfig("mask", seen_over=seen_over), CAMERA, RobotConfig(), LidarConfig())
        s.observe(mask, CLEAR_SCAN, (0.0, 0.0, 0.0))
        marked = np.hypot(*s.costmap.obstacle_points().T)
        assert abs(marked.max() - reach) < 0.1, (seen_over, marked.max(), reach)
    # The bound: a run whose floor points reach past seen_over beyond its lower edge stops there.
    s = Shield(ShieldConfig("mask", seen_over=0.1), CAMERA, RobotConfig(), LidarConfig())
    s.observe(mask, CLEAR_SCAN, (0.0, 0.0, 0.0))
    assert np.hypot(*s.costmap.obstacle_points().T).max() < near + 0.1 + 0.1
    # A wall (no floor above the run) marks only its lower edge: the previous test.


def test_the_shield_grid_is_its_own_precision():
    """A finer grid projects more, smaller cells; either way an obstacle ahead blocks."""
    coarse, fine = _shield(cells=(20, 15)), _shield(cells=(80, 60))  # 8x8 and 2x2 pixels per cell
    assert len(fine._ground[0]) == pytest.approx(16 * len(coarse._ground[0]), rel=0.02)
    for s in (coarse, fine):
        s.observe(_mask_with_obstacle(s, 1.2, 1.6, half_width=0.2), CLEAR_SCAN, (0.0, 0.0, 0.0))
        assert not s.admissible(1.0, 0.0, (0.0, 0.0, 0.0))


def test_a_low_box_below_the_scan_plane_is_kept_until_the_camera_sees_it_free():
    """The 2-s memory's failure: a box under the lidar plane that left the camera's lower field of
    view was forgotten. The costmap keeps it however long the robot waits, while lidar beams pass
    over it, and only the camera clears it."""
    s = _shield()
    s.observe(_mask_with_obstacle(s, 1.0, 1.2), CLEAR_SCAN, (0.0, 0.0, 0.0))
    for _ in range(200):  # 20 s in the blind zone, the scan seeing nothing there
        s.observe(FREE, CLEAR_SCAN, (0.6, 0.0, 0.0))
    assert not s.admissible(0.5, 0.0, (0.6, 0.0, 0.0))
    s.observe(FREE, CLEAR_SCAN, (-0.5, 0.0, 0.0))  # backed off: the box's floor is in view, free
    assert s.admissible(1.0, 0.0, (-0.5, 0.0, 0.0))
    s.reset((0.6, 0.0, 0.0))
    assert s.admissible(0.5, 0.0, (0.6, 0.0, 0.0))


def test_lidar_marks_are_cleared_by_later_beams_not_by_missing_returns():
    s = _shield("lidar")
    s.reset((0.0, 0.0, 0.0))
    s.costmap.clear_box((-0.6, 0.0, 0.0), 0.8, 0.5)  # floor behind known free (as if driven over)
    scan = CLEAR_SCAN.copy()
    scan[180] = 0.7  # something 0.7 m behind
    s.observe(FREE, scan, (0.0, 0.0, 0.0))
    dropped = CLEAR_SCAN.copy()
    dropped[:] = s.lidar.max_range  # no return at all (a dark leg swallows the beam): says nothing
    s.observe(FREE, dropped, (0.0, 0.0, 0.0))
    assert not s.admissible(-0.5, 0.0, (0.0, 0.0, 0.0))
    assert CLEAR_SCAN[0] >= s.lidar.max_range - 1e-3  # the clear scan is no return either
    walls = np.full(360, 3.0, np.float32)  # returns from 3 m: every beam passes where it was
    s.observe(FREE, walls, (0.0, 0.0, 0.0))
    assert s.admissible(-0.5, 0.0, (0.0, 0.0, 0.0))


def test_the_costmap_rolls_with_the_robot_and_keeps_world_positions():
    s = _shield()
    s.observe(_mask_with_obstacle(s, 1.0, 1.2), CLEAR_SCAN, (0.0, 0.0, 0.0))
    before = s.costmap.obstacle_points()
    origin = s.costmap.origin.copy()
    s.observe(FREE, CLEAR_SCAN, (2.5, 0.0, 0.0))  # a quarter window on, the box behind
    assert (s.costmap.origin != origin).any()
    after = s.costmap.obstacle_points()
    assert len(after) == len(before) and np.allclose(np.sort(after, axis=0), np.sort(before, axis=0))
    for x in (5.0, 7.5, 10.0):  # far beyond the window: forgotten
        s.observe(FREE, CLEAR_SCAN, (x, 0.0, 0.0))
    assert len(s.costmap.obstacle_points()) == 0


def test_the_footprint_is_cleared_so_a_false_mark_cannot_freeze_the_robot():
    s = _shield()
    s.observe(_mask_with_obstacle(s, 1.0, 1.2), CLEAR_SCAN, (0.0, 0.0, 0.0))
    s.observe(FREE, CLEAR_SCAN, (1.1, 0.0, np.pi))  # standing where the mark was (facing away)
    camera, lidar = s.costmap.value_at((1.1, 0.0))
    assert camera != 1 and lidar != 1
    assert s.admissible(0.0, 1.0, (1.1, 0.0, np.pi))


def test_verdict_does_not_depend_on_the_observation_mask_size():
    import gymnasium as gym

    import ncl_nav  # noqa: F401

    def run(mask_size):
        env = gym.make("NCLIndoorNav-v0", config="fast", mask_size=mask_size)
        env.reset(seed=2)
        out = []
        for _ in range(60):  # full speed ahead: the shield must turn the robot away from walls
            obs, *_, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
            assert obs["freespace"].shape == (1, mask_size[1], mask_size[0])
            out.append((info["shield_intervened"], info["executed_action"].tolist(), info["path_length"]))
            if terminated or truncated:
                break
        env.close()
        return out

    same = run((40, 30))
    assert any(i for i, *_ in same), "the drive must meet the shield"
    assert run((20, 15)) == same and run((80, 60)) == same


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


def test_a_calibrated_mount_puts_a_misregistered_scan_where_it_belongs():
    """A lidar mounted 15° to the left reports a wall straight ahead at -15° (nominal bearings); the
    calibrated mount turns it back, the nominal one leaves it 15° off."""
    scan = np.full(360, 12.0, np.float32)  # no return (the A1's max range)
    scan[-15] = 1.0  # nominal bearing -15°: physically 0°
    for yaw, bearing in ((np.radians(15.0), 0.0), (0.0, -15.0)):
        s = _shield("lidar")
        s.set_mount(yaw)
        s.observe(FREE, scan, (0.0, 0.0, 0.0))
        (x, y) = s._points.mean(axis=0)
        assert np.degrees(np.arctan2(y, x)) == pytest.approx(bearing, abs=2.0) and np.hypot(x, y) == pytest.approx(
            1.0, abs=0.06
        )


def test_registered_scan_rolls_a_full_scan_and_pads_a_partial_one():
    from ncl_nav.nav.config import NavConfig
    from ncl_nav.nav.observation import registered_scan

    config = NavConfig()
    scan = np.arange(360, dtype=np.float32)
    out = registered_scan(scan, np.radians(15.0), config)
    assert out[15] == scan[0] and out[0] == scan[345]  # beam i reads bearing i of the robot
    assert registered_scan(scan, 0.0, config) is scan
    partial = NavConfig(lidar="authors-front90")
    n = partial.lidar.num_beams
    out = registered_scan(np.arange(n, dtype=np.float32), np.radians(partial.lidar.increment_deg) * 4, partial)
    assert (out[:4] == partial.lidar.max_range).all() and out[4] == 0


def test_a_jump_past_the_whole_costmap_window_forgets_everything():
    from ncl_nav.nav.costmap import RollingCostmap

    c = RollingCostmap(8.0, 0.05)
    c.reset((0.0, 0.0))
    c.update_lidar((0.0, 0.0), np.array([[1.0, 0.0]]), np.array([True]))
    for xy in ((-10.0, 0.0), (0.0, 13.0), (-30.0, -30.0)):  # more than a window in one step, any direction
        c.follow(xy)
        assert len(c.obstacle_points()) == 0
        c.update_lidar(xy, np.array([[xy[0] + 1.0, xy[1]]]), np.array([True]))
        assert np.allclose(c.obstacle_points(), [[xy[0] + 1.025, xy[1] + 0.025]], atol=0.03)


def test_the_sweep_covers_what_the_physics_can_touch_the_wheels_spheres_included():
    robot, margin = RobotConfig(), ShieldConfig().margin
    length, width = robot.collision_footprint
    assert width == pytest.approx(robot.track + 2 * robot.wheel_radius) and width > robot.footprint[1]
    # A post ahead-left, outside the drawn footprint and its margin but inside the wheels' spheres.
    lateral = robot.footprint[1] / 2 + margin + 0.015
    assert lateral < width / 2
    s = _shield("lidar")
    scan = CLEAR_SCAN.copy()
    scan[30] = lateral / np.sin(np.deg2rad(30.0))  # beam 30 points 30° left (mount at the base centre)
    s.observe(FREE, scan, (0.0, 0.0, 0.0))
    assert not s.admissible(0.6, 0.0, (0.0, 0.0, 0.0))  # the drawn footprint alone would pass it


def _drive_in(s, scan, to_x=0.0, frm=-0.6):
    """Observe at poses along the x axis up to ``to_x``: the footprint clears the floor behind."""
    if s.costmap.origin.any() or frm < 0:
        s.reset((frm, 0.0, 0.0))
    for x in np.linspace(frm, to_x, 13):
        s.observe(FREE, scan, (x, 0.0, 0.0))


def test_an_obstacle_in_the_margin_does_not_freeze_the_robot_it_may_back_away_or_turn():
    s = _shield("lidar")
    half = np.array(RobotConfig().collision_footprint) / 2
    scan = CLEAR_SCAN.copy()
    scan[0] = half[0] + 0.03 - LidarConfig().mount_xy[0]  # 3 cm ahead of the bumper: inside the 5 cm margin
    _drive_in(s, scan)
    assert not s.admissible(0.5, 0.0, (0.0, 0.0, 0.0))  # forward still hits it
    assert s.admissible(-0.25, 0.0, (0.0, 0.0, 0.0))  # backing away is allowed, margin or not
    v, w, stepped_in = s.filter(0.5, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0))
    assert stepped_in and (v, w) != (0.0, 0.0)  # a way out, not a standstill


def test_inside_the_margin_the_robot_may_not_creep_closer():
    s = _shield("lidar")
    half = np.array(RobotConfig().collision_footprint) / 2
    scan = CLEAR_SCAN.copy()
    scan[0] = half[0] + 0.03 - LidarConfig().mount_xy[0]
    _drive_in(s, scan)
    # 2 cm in 1.1 s would still miss the bare footprint, but it closes on a point already too near.
    assert not s.admissible(0.02, 0.0, (0.0, 0.0, 0.0))
    assert s.admissible(0.0, 0.0, (0.0, 0.0, 0.0))  # standing still keeps the distance


def test_a_reverse_backs_only_onto_floor_known_to_be_free():
    s = _shield("mask")
    s.reset((0.0, 0.0, 0.0))
    s.observe(FREE, CLEAR_SCAN, (0.0, 0.0, 0.0))
    # Just placed: the lidar clears the floor behind, but a box below its plane would be invisible.
    assert not s.admissible(-0.5, 0.0, (0.0, 0.0, 0.0))
    v, w, stepped_in = s.filter(-0.5, 0.0, (0.0, 0.0, 0.0), goal_xy=(-5.0, 0.0))
    assert stepped_in and v >= 0.0
    # Driven forward 0.6 m: the footprint has been over the floor behind, so backing onto it is fine
    # — and no further than it has been.
    _drive_in(s, CLEAR_SCAN, to_x=0.6, frm=0.0)
    assert s.admissible(-0.25, 0.0, (0.6, 0.0, 0.0))
    assert not s.admissible(-1.0, 0.0, (0.6, 0.0, 0.0))  # 1.1 m back: past where it started


def test_a_turn_in_place_at_speed_is_judged_with_the_drift_before_the_turn_takes_hold():
    s = _shield("lidar")
    half = np.hypot(*(np.array(RobotConfig().collision_footprint) / 2 + ShieldConfig().margin))
    scan = CLEAR_SCAN.copy()
    scan[0] = half + 0.04 - LidarConfig().mount_xy[0]  # a leg 4 cm beyond the turning footprint's reach
    s.observe(FREE, scan, (0.0, 0.0, 0.0))
    assert s.admissible(0.0, 1.0, (0.0, 0.0, 0.0))  # at rest, turning in place is fine
    v, w, stepped_in = s.filter(0.0, 1.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0), velocity=(1.0, 0.0))
    assert stepped_in  # at 1 m/s the robot drifts 10 cm into the leg before the turn takes hold


def test_a_blocked_push_with_a_tiny_heading_correction_turns_the_robot_rather_than_pinning_it():
    s = _shield("lidar")
    scan = CLEAR_SCAN.copy()
    scan[0] = 0.45  # an obstacle 0.45 m ahead: no forward speed is admissible, a slow turn is
    s.observe(FREE, scan, (0.0, 0.0, 0.0))
    assert not s.admissible(0.1 * RobotConfig().max_linear, 0.02, (0.0, 0.0, 0.0))
    v, w, stepped_in = s.filter(1.0, 0.02, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0))
    assert stepped_in and v == 0.0 and abs(w) >= 0.25 * RobotConfig().max_angular


def test_a_rejected_command_becomes_the_nearest_admissible_one_not_a_turn_to_the_waypoint():
    # A policy lining up for a doorway steers left at speed; the waypoint lies straight ahead. The
    # fallback keeps the intent (slower, still steering left) rather than turning back at the
    # waypoint — which fights the policy and leaves the robot turning to and fro on the spot.
    s = _shield("lidar")
    scan = CLEAR_SCAN.copy()
    scan[0] = 0.62  # 0.62 m ahead: full speed is refused, a slower forward motion is not
    s.observe(FREE, scan, (0.0, 0.0, 0.0))
    rc = RobotConfig()
    v, w, stepped_in = s.filter(rc.max_linear, 0.4 * rc.max_angular, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0))
    assert stepped_in and 0.0 < v < rc.max_linear and w > 0.0
    assert s.admissible(v, w, (0.0, 0.0, 0.0))


def _beside(gap: float):
    """A lidar-mode shield holding one obstacle ``gap`` metres left of the bare footprint's side."""
    s = _shield("lidar")
    scan = CLEAR_SCAN.copy()
    mount = LidarConfig().mount_xy
    scan[90] = RobotConfig().collision_footprint[1] / 2 + gap - mount[1]  # straight left of the lidar
    s.observe(FREE, scan, (0.0, 0.0, 0.0))
    return s


def test_near_an_obstacle_the_speed_is_capped_along_the_same_arc():
    s = _beside(0.10)
    assert s.clearance((0.0, 0.0, 0.0)) == pytest.approx(0.10, abs=0.026)  # a 5-cm cell's centre
    rc, c = RobotConfig(), ShieldConfig()
    v, w, intervened = s.filter(rc.max_linear, -0.2, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0))
    assert not intervened and s.last_slowed  # admitted, then slowed: not counted as a rejection
    assert v == pytest.approx(c.slow_speed * rc.max_linear) and w / v == pytest.approx(-0.2 / rc.max_linear)
    assert s.admissible(v, w, (0.0, 0.0, 0.0))
    # Slower than the cap is left alone.
    assert s.filter(0.2, 0.1, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0)) == (0.2, 0.1, False) and not s.last_slowed


def _ahead_left(x: float, y: float, **kw):
    """A lidar-mode shield holding one return at base-frame (x, y)."""
    lidar = LidarConfig()
    s = Shield(ShieldConfig("lidar", **kw), CAMERA, RobotConfig(), lidar)
    d = np.array([x, y]) - np.asarray(lidar.mount_xy)
    beam = int(np.argmin(np.abs(np.angle(np.exp(1j * (lidar.angles - np.arctan2(d[1], d[0])))))))
    scan = CLEAR_SCAN.copy()
    scan[beam] = np.hypot(*d)
    s.observe(FREE, scan, (0.0, 0.0, 0.0))
    return s


def test_the_slow_zone_looks_along_the_sweep_not_only_at_the_pose_now():
    # An obstacle ahead and to the left: 0.5 m off the footprint now, and a straight run at full
    # speed from rest brings the left flank within the slow zone (outside the margin) between 0.4
    # and 0.5 s along the sweep: slowed when the look-ahead reaches that far, not when it stops short.
    rc, c = RobotConfig(), ShieldConfig()
    go = (rc.max_linear, 0.0, (0.0, 0.0, 0.0))
    for kw in ({}, {"latency": 0.0}):  # at rest the latency adds poses but no motion
        s = _ahead_left(0.9, 0.46, **kw)
        assert s.clearance((0.0, 0.0, 0.0)) > c.slow_zone
        v, w, intervened = s.filter(*go, goal_xy=(5.0, 0.0))
        assert (v, w) == (pytest.approx(c.slow_speed * rc.max_linear), 0.0) and s.last_slowed and not intervened
        short = _ahead_left(0.9, 0.46, slow_lookahead=0.4, **kw)
        assert short.filter(*go, goal_xy=(5.0, 0.0)) == (rc.max_linear, 0.0, False) and not short.last_slowed
    # Looking at the pose now only (the rule before results version 13): full speed.
    now = _ahead_left(0.9, 0.46, slow_lookahead=0.0)
    assert now.filter(*go, goal_xy=(5.0, 0.0)) == (rc.max_linear, 0.0, False)


def test_a_sideways_slide_carries_the_sweep_toward_the_side_it_slides_to():
    # 8 cm left of the footprint: a straight crawl is admissible for a robot moving straight, not for
    # one sliding left at 0.25 m/s (its slide dies away over slip_decay, ~7.5 cm), and admissible
    # again for one sliding right, or with the slide left out of the model.
    s = _beside(0.08)
    assert s.admissible(0.35, 0.0, (0.0, 0.0, 0.0))
    s.velocity = (0.35, 0.0, 0.25)
    assert not s.admissible(0.35, 0.0, (0.0, 0.0, 0.0))
    poses = s.sweep(0.35, 0.0, (0.0, 0.0, 0.0))
    assert np.all(np.diff(poses[:, 1]) >= 0) and 0.05 < poses[-1, 1] < 0.25 * ShieldConfig().slip_decay + 1e-9
    s.velocity = (0.35, 0.0, -0.25)
    assert s.admissible(0.35, 0.0, (0.0, 0.0, 0.0))
    # Without the latency's samples the slide is laid on the horizon's alone, the same way.
    lag0 = Shield(ShieldConfig("lidar", latency=0.0), CAMERA, RobotConfig(), LidarConfig())
    scan = CLEAR_SCAN.copy()
    scan[90] = RobotConfig().collision_footprint[1] / 2 + 0.08 - LidarConfig().mount_xy[1]
    lag0.observe(FREE, scan, (0.0, 0.0, 0.0))
    assert lag0.admissible(0.35, 0.0, (0.0, 0.0, 0.0))
    lag0.velocity = (0.35, 0.0, 0.25)
    assert not lag0.admissible(0.35, 0.0, (0.0, 0.0, 0.0)) and len(lag0.sweep(0.35, 0.0, (0.0, 0.0, 0.0))) == 11
    # filter() takes the measured slide with the velocity, and a (v, ω) pair as without one.
    s.filter(0.35, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0), velocity=(0.35, 0.0, 0.25))
    assert s.velocity == (0.35, 0.0, 0.25) and s.last_intervened
    s.filter(0.35, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0), velocity=(0.35, 0.0))
    assert s.velocity == (0.35, 0.0, 0.0) and not s.last_intervened
    off = Shield(ShieldConfig("lidar", slip_decay=0.0), CAMERA, RobotConfig(), LidarConfig())
    scan = CLEAR_SCAN.copy()
    scan[90] = RobotConfig().collision_footprint[1] / 2 + 0.08 - LidarConfig().mount_xy[1]
    off.observe(FREE, scan, (0.0, 0.0, 0.0))
    off.velocity = (0.35, 0.0, 0.25)
    assert off.admissible(0.35, 0.0, (0.0, 0.0, 0.0))


def test_away_from_obstacles_or_with_the_zone_off_full_speed_stands():
    rc = RobotConfig()
    far = _beside(0.30)
    assert far.filter(rc.max_linear, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0)) == (rc.max_linear, 0.0, False)
    off = Shield(ShieldConfig("lidar", slow_zone=0.0), CAMERA, rc, LidarConfig())
    scan = CLEAR_SCAN.copy()
    scan[90] = rc.collision_footprint[1] / 2 + 0.10 - LidarConfig().mount_xy[1]
    off.observe(FREE, scan, (0.0, 0.0, 0.0))
    assert off.filter(rc.max_linear, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0)) == (rc.max_linear, 0.0, False)
    none = _shield("none")
    none.observe(FREE, scan, (0.0, 0.0, 0.0))
    assert none.filter(rc.max_linear, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0)) == (rc.max_linear, 0.0, False)


def test_a_refused_reverse_turns_the_robot_one_way_to_look_behind_not_to_and_fro():
    # Just placed, nothing known behind: a policy that wants to back toward a waypoint behind it,
    # its ω flipping sign every step, used to be turned to and fro on the spot and never saw the floor.
    s = _shield("mask")
    s.reset((0.0, 0.0, 0.0))
    s.observe(FREE, CLEAR_SCAN, (0.0, 0.0, 0.0))
    look = LOOK_RATE * RobotConfig().max_angular
    behind_left = (-5.0, 1.0)
    assert s.filter(-0.5, 0.1, (0.0, 0.0, 0.0), goal_xy=behind_left) == (0.0, look, True)
    assert s.filter(-0.5, -0.1, (0.0, 0.0, 0.0), goal_xy=behind_left) == (0.0, look, True)  # latched
    # An admitted command ends the turn; the next refused reverse turns toward the waypoint again.
    assert s.filter(0.5, 0.0, (0.0, 0.0, 0.0), goal_xy=behind_left) == (0.5, 0.0, False)
    assert s.filter(-0.5, 0.1, (0.0, 0.0, 0.0), goal_xy=(-5.0, -1.0)) == (0.0, -look, True)
    # With the waypoint ahead, the turn follows the policy's ω.
    s.filter(0.5, 0.0, (0.0, 0.0, 0.0), goal_xy=behind_left)
    assert s.filter(-0.5, -0.1, (0.0, 0.0, 0.0), goal_xy=(5.0, 1.0)) == (0.0, -look, True)


def test_the_fallbacks_batched_check_gives_admissibles_verdicts():
    rng = np.random.default_rng(3)
    rc = RobotConfig()
    mixed = 0  # trials with both verdicts
    for trial in range(20):
        s = _shield("lidar")
        # A few returns, some inside the margin (the "never closer" rule), the rest 0.3-2.5 m off.
        scan = np.where(rng.random(360) < 0.04, rng.uniform(0.3, 2.5, 360), 5.0).astype(np.float32)
        s.observe(FREE, scan, (0.0, 0.0, 0.0))
        # Moving, and sliding sideways in some trials: the batched sweeps carry the slide as one does.
        slide = float(rng.uniform(-0.3, 0.3)) * (rng.random() > 0.5)
        s.velocity = (float(rng.uniform(0.0, rc.max_linear)), float(rng.uniform(-1.0, 1.0)), slide)
        vs = rng.uniform(0.0, rc.max_linear, 40) * (rng.random(40) > 0.2)
        ws = rng.uniform(-rc.max_angular, rc.max_angular, 40) * (rng.random(40) > 0.2)
        got = s._admissible_ahead(vs, ws, (0.0, 0.0, 0.0))
        want = [s.admissible(float(v), float(w), (0.0, 0.0, 0.0)) for v, w in zip(vs, ws, strict=True)]
        assert got.tolist() == want, trial
        mixed += 0 < sum(want) < len(want)
    assert mixed >= 5
    with pytest.raises(ValueError, match="reverse"):
        s._admissible_ahead(np.array([-0.1]), np.array([0.0]), (0.0, 0.0, 0.0))


def test_a_stuck_robot_backs_up_onto_known_floor_then_blind_at_a_crawl_then_hands_back():
    rc = RobotConfig()
    s = _shield("lidar")
    half = np.array(rc.collision_footprint) / 2
    scan = CLEAR_SCAN.copy()
    scan[0] = half[0] + 0.03 - LidarConfig().mount_xy[0]  # nose-in: 3 cm ahead of the bumper
    _drive_in(s, scan, to_x=0.0, frm=-0.6)  # drove in: the floor behind is known
    s.recover()
    got = [s.filter(1.0, 0.5, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0)) for _ in range(RECOVERY_STEPS)]
    assert got == [(-RECOVERY_SPEED * rc.max_linear, 0.0, True)] * RECOVERY_STEPS and s.last_recovered
    assert s.filter(-0.2, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0)) == (-0.2, 0.0, False)  # the policy's again
    # Just placed facing it, nothing known behind: the blind crawl.
    placed = _shield("lidar")
    placed.reset((0.0, 0.0, 0.0))
    placed.observe(FREE, scan, (0.0, 0.0, 0.0))
    placed.recover()
    assert placed.filter(1.0, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0)) == (
        -BLIND_RECOVERY_SPEED * rc.max_linear,
        0.0,
        True,
    )
    # A wall behind too: no back-up is admissible, and the recovery ends at once.
    boxed = _shield("lidar")
    scan2 = scan.copy()
    scan2[180] = half[0] + 0.08 + LidarConfig().mount_xy[0]
    boxed.reset((0.0, 0.0, 0.0))
    boxed.observe(FREE, scan2, (0.0, 0.0, 0.0))
    boxed.recover()
    v, _, _ = boxed.filter(1.0, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0))
    assert v >= 0.0 and not boxed.last_recovered and boxed._recovery == 0
    none = _shield("none")
    none.recover()
    assert none.filter(1.0, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0)) == (1.0, 0.0, False)


def test_a_slowed_command_is_checked_again_its_sweep_samples_other_poses():
    # The admitted arc's 11 poses step over this point; the slowed arc's poses (the same curve,
    # sampled closer) do not, so the slowed command is refused and the fallback's is used.
    s = _shield("lidar")
    s.observe(FREE, CLEAR_SCAN, (0.0, 0.0, 0.0))
    s._points = np.array([[-0.025, -0.475]])
    assert s.admissible(0.87, 1.27, (0.0, 0.0, 0.0))
    assert not s.admissible(*s._slow_down(0.87, 1.27, (0.0, 0.0, 0.0)), (0.0, 0.0, 0.0))
    v, w, intervened = s.filter(0.87, 1.27, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0))
    assert intervened and s.admissible(v, w, (0.0, 0.0, 0.0))
    assert abs(v) <= ShieldConfig().slow_speed * RobotConfig().max_linear + 1e-9


def test_the_blind_crawl_has_a_budget_an_episode():
    rc = RobotConfig()
    s = _shield("lidar")
    half = np.array(rc.collision_footprint) / 2
    scan = CLEAR_SCAN.copy()
    scan[0] = half[0] + 0.03 - LidarConfig().mount_xy[0]
    s.reset((0.0, 0.0, 0.0))
    s.observe(FREE, scan, (0.0, 0.0, 0.0))
    crawled = 0
    for _ in range(BLIND_RECOVERY_BUDGET // RECOVERY_STEPS + 2):  # stuck again and again, never moving
        s.recover()
        for _ in range(RECOVERY_STEPS):
            s.filter(1.0, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0))
            crawled += s.last_recovered
    assert crawled == BLIND_RECOVERY_BUDGET
    s.reset((0.0, 0.0, 0.0))  # a new episode, a new budget
    s.observe(FREE, scan, (0.0, 0.0, 0.0))
    s.recover()
    s.filter(1.0, 0.0, (0.0, 0.0, 0.0), goal_xy=(5.0, 0.0))
    assert s.last_recovered
