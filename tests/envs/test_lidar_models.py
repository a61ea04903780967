"""The lidar models: presets, beam spacing and phase, footprint and mixed pixels, surface returns,
range noise, scan skew and scan rate — each shown acting — and ``ideal`` bit for bit."""

import dataclasses
import hashlib
import math

import numpy as np
import pytest

from envs import semantics as sem
from envs.building import single_room
from envs.config import ConfigError
from envs.dataset import DatasetConfig, generate
from envs.domains import builtin_domain
from envs.objects import ObjectSpec, Part
from envs.sensor_presets import LIDAR_PRESETS, lidar_preset
from envs.sensors import return_probability
from envs.shards import read_shard
from envs.world import World

# Thin rays on the A1's 1° grid with its random phase and nothing else: geometry alone.
GEOMETRY = dataclasses.replace(
    lidar_preset("rplidar-a1"),
    noise_rel=0.0,
    dropout=0.0,
    surface_returns=False,
    sub_rays=1,
    divergence_mrad=0.0,
    rate_hz=0.0,
)


def _leg(x, y, r):
    return ObjectSpec("leg", [Part("cylinder", (r, 0.43), (0, 0, 0.215), (0.2, 0.2, 0.2), sem.CHAIR_LEG)], (r, r), x, y)


def _wall(x, y, half=(0.05, 1.5)):
    part = Part("box", (half[0], half[1], 0.5), (0, 0, 0.5), (0.7, 0.7, 0.7), sem.FURNITURE)
    return ObjectSpec("panel", [part], half, x, y)


@pytest.fixture(scope="module")
def office():
    return builtin_domain("office")


def _leg_hit_fraction(office, lidar, distance, r=0.0125, scans=300):
    """Share of scans (random phases) in which some beam returns from a leg ``distance`` ahead."""
    building = single_room(office, 12, 6, [_leg(1.0 + distance, 3.0, r)])
    with World(building, lidar=lidar) as w:
        w.lidar.set_misregistration(0.0, (0.0, 0.0))
        w.reset_robot(1.0, 3.0, 0.0)
        pose = tuple(float(v) for v in w.robot.state().__dict__.values())[:3]
        hits = 0
        for k in range(scans):
            _, classes = w.lidar.scan(pose, w.label_lut, np.random.default_rng(k))
            hits += bool((classes == sem.CHAIR_LEG).any())
    return hits / scans


def test_a_leg_between_two_beams_is_missed_in_the_expected_share_of_phases(office):
    # A 2.5 cm leg at 3 m spans 2·asin(0.0125/3) = 0.477°; on a 1° grid with a uniform phase a
    # thin ray hits it in 47.7 % of the scans.
    width = math.degrees(2 * math.asin(0.0125 / 3.0))
    got = _leg_hit_fraction(office, GEOMETRY, 3.0)
    sigma = math.sqrt(width * (1 - width) / 300)
    assert abs(got - width) < 4 * sigma, (got, width)
    # Within 0.025 / tan(1°) = 1.43 m the same leg is certain to be hit.
    assert _leg_hit_fraction(office, GEOMETRY, 1.3, scans=60) == 1.0
    # A beam footprint (three sub-rays over 5 mrad = 0.29°) widens the share accordingly.
    cone = dataclasses.replace(GEOMETRY, sub_rays=3, divergence_mrad=5.0)
    wide = width + math.degrees(5e-3)
    got = _leg_hit_fraction(office, cone, 3.0)
    assert abs(got - wide) < 4 * math.sqrt(wide * (1 - wide) / 300), (got, wide)


def test_mixed_pixels_blend_drop_or_keep_the_near_surface(office):
    # A leg 2 m ahead with a panel 1 m behind it; the beam aims at the leg's edge, so half its
    # sub-rays hit the leg and half the panel.
    r = 0.03
    building = single_room(office, 8, 6, [_leg(3.0, 3.0, r), _wall(4.0, 3.0)])
    edge = math.degrees(math.asin(r / 2.0))
    out = {}
    for mode in ("blend", "drop", "none"):
        lidar = dataclasses.replace(GEOMETRY, sub_rays=4, divergence_mrad=6.0, mixed_pixels=mode)
        with World(building, lidar=lidar) as w:
            w.lidar.set_misregistration(0.0, (0.0, 0.0))
            w.reset_robot(1.0, 3.0, 0.0)
            poses = np.tile([1.0, 3.0, 0.0], (1, 1))
            ranges, _ = w.lidar.revolution(poses, w.label_lut, None, np.array([edge]))
            out[mode] = float(ranges[int(round(edge)) % 360])  # the reported beam nearest that bearing
    leg, panel = 2.0 - r - 0.3, 3.0 - 0.05 - 0.3  # from the lidar at the base centre, minus the footprint
    assert out["none"] == pytest.approx(2.0 - r, abs=0.03)
    assert 2.0 - r + 0.2 < out["blend"] < 2.95 - 0.2  # a phantom point between the two surfaces
    assert out["drop"] == lidar.max_range  # no return
    assert leg < panel  # (the geometry the assertions rely on)


def test_surface_returns_follow_material_range_and_incidence():
    rated = 12.0
    leg, wall = sem.CHAIR_LEG, sem.WALL
    p = return_probability(np.array([4.5, 4.5]), np.array([leg, wall]), np.array([0.5, 0.5]), rated)
    assert p[0] < 0.5 < 0.99 < p[1]  # a dark leg seen off-centre far away drops out; a wall does not
    head_on = return_probability(np.array([4.5]), np.array([leg]), np.array([1.0]), rated)
    assert head_on[0] > 0.99  # the chrome lobe returns at normal incidence
    grazing = return_probability(np.array([3.0, 3.0]), np.array([wall, wall]), np.array([1.0, 0.02]), rated)
    assert grazing[0] > 0.99 > 0.2 > grazing[1]
    near_far = return_probability(np.array([1.0, 4.9]), np.array([leg, leg]), np.array([0.3, 0.3]), rated)
    assert near_far[0] > near_far[1]


def _wall_scan_std(office, lidar, distance, scans=40):
    # A hall whose walls are 6-7 m away (beyond max_range) and a panel ahead.
    building = single_room(office, 14, 12, [_wall(7.0 + distance + 0.05, 6.0)])
    with World(building, lidar=dataclasses.replace(lidar, dropout=0.0, surface_returns=False)) as w:
        w.lidar.set_misregistration(0.0, (0.0, 0.0))
        w.reset_robot(7.0, 6.0, 0.0)
        pose = (7.0, 6.0, 0.0)
        front = [float(w.lidar.scan(pose, w.label_lut, np.random.default_rng(k))[0][0]) for k in range(scans)]
        _, cls = w.lidar.scan(pose, w.label_lut, np.random.default_rng(0))
        far_beam = w.lidar.scan(pose, w.label_lut, np.random.default_rng(1))[0][180]
    return float(np.std(front)), float(far_beam), cls


def test_triangulation_noise_grows_with_range_and_no_returns_stay_clean(office):
    a1 = dataclasses.replace(lidar_preset("rplidar-a1"), sub_rays=1, divergence_mrad=0.0, phase_jitter=False)
    near, back, _ = _wall_scan_std(office, a1, 1.0)
    far, _, _ = _wall_scan_std(office, a1, 4.0)
    assert 2.5 < far / near < 6.0  # σ ∝ range: 4× the range, about 4× the noise
    assert back == a1.max_range  # behind: the hall's wall is 7 m away, beyond max_range, read exactly
    ust = dataclasses.replace(lidar_preset("ust-10lx"), sub_rays=1, divergence_mrad=0.0, phase_jitter=False)
    near, _, _ = _wall_scan_std(office, ust, 1.0)
    far, _, _ = _wall_scan_std(office, ust, 4.0)
    assert 0.5 < far / near < 2.0  # ToF: range-independent


def test_270_degree_scanners_are_blind_behind_and_report_the_project_convention(office):
    building = single_room(office, 6, 6, [])
    for name in ("tim571", "ust-10lx"):
        lidar = lidar_preset(name)
        assert lidar.num_beams == 360 and lidar.native_beams in (811, 1081)
        with World(building, lidar=lidar) as w:
            w.reset_robot(3.0, 3.0, 0.0)
            ranges, classes = w.lidar.scan((3.0, 3.0, 0.0), w.label_lut, None)
        bearing = (np.arange(360) + 180) % 360 - 180
        behind = np.abs(bearing) > 136
        assert (ranges[behind] == lidar.max_range).all() and (classes[behind] == sem.VOID).all()
        assert (ranges[np.abs(bearing) < 130] < lidar.max_range).mean() > 0.95  # the room's walls, 3-4 m


def test_authors_preset_is_the_front_90_degrees_left_to_right(office):
    lidar = dataclasses.replace(lidar_preset("authors-front90"), dropout=0.0, surface_returns=False)
    assert lidar.num_beams == 360 and lidar.native_beams == 1440
    assert math.degrees(lidar.angles[0]) == pytest.approx(44.75) and math.degrees(lidar.angles[-1]) == -45.0
    # A leg 30° to the left lands at index (44.75 - 30) / 0.25 ≈ 59.
    d = 2.0
    building = single_room(office, 8, 8, [_leg(1.0 + d * math.cos(math.radians(30)), 4.0 + d * 0.5, 0.03)])
    with World(building, lidar=lidar) as w:
        w.lidar.set_misregistration(0.0, (0.0, 0.0))
        w.reset_robot(1.0, 4.0, 0.0)
        _, classes = w.lidar.scan((1.0, 4.0, 0.0), w.label_lut, None)
    legs = np.nonzero(classes == sem.CHAIR_LEG)[0]
    assert len(legs) and abs(legs.mean() - 59) <= 4


def test_scan_skew_smears_a_revolution_by_the_rotation_during_it(office):
    # The robot turns at 1.5 rad/s; a 5.5 Hz revolution spans 1/5.5 s, so the beam fired at the
    # front (mid-revolution) saw the world from a yaw 0.5/5.5·1.5 rad = 7.8° behind the final one.
    lidar = dataclasses.replace(GEOMETRY, rate_hz=5.5, phase_jitter=False)
    building = single_room(office, 8, 8, [_leg(4.0, 4.0, 0.05)])
    with World(building, lidar=lidar) as w:
        w.lidar.set_misregistration(0.0, (0.0, 0.0))
        w.reset_robot(1.0, 4.0, 0.0)
        bearings, share = w.lidar.beam_times(None)
        yaw_end, omega = 0.3, 1.5
        times = -(1.0 - share) / 5.5
        poses = np.stack([np.full_like(times, 1.0), np.full_like(times, 4.0), yaw_end + omega * times], axis=1)
        skewed, sc = w.lidar.revolution(poses, w.label_lut, None, bearings)
        still, st = w.lidar.revolution(np.tile([1.0, 4.0, yaw_end], (len(times), 1)), w.label_lut, None, bearings)
    leg_skewed = np.nonzero(sc == sem.CHAIR_LEG)[0].mean()
    leg_still = np.nonzero(st == sem.CHAIR_LEG)[0].mean()
    shift = leg_skewed - leg_still
    expected = math.degrees(omega * 0.5 / 5.5)  # degrees = beams at 1°
    assert abs(shift - expected) < 1.5, (shift, expected)


def test_the_scan_arrives_at_its_own_rate_with_its_age(office):
    lidar = lidar_preset("rplidar-a1")
    building = single_room(office, 8, 8, [_leg(4.0, 4.0, 0.05)])
    with World(building, lidar=lidar) as w:
        w.reset_robot(1.0, 4.0, 0.0)
        rng = np.random.default_rng(0)
        frames = []
        for _ in range(8):
            w.step(0.3, 0.5)
            frames.append(w.observe(rng))
    ages = np.array([f.scan_age for f in frames])
    assert (ages >= 0).all() and (ages < 1 / 5.5 + 1e-9).all()
    # 10 Hz frames, 5.5 Hz scans: some consecutive frames share a scan, which is older the second time.
    same = [i for i in range(7) if frames[i].scan.tobytes() == frames[i + 1].scan.tobytes()]
    assert same and all(ages[i + 1] > ages[i] for i in same)
    assert len(same) < 7


def test_presets_validate_and_name_the_valid_choices():
    assert set(LIDAR_PRESETS) >= {"ideal", "rplidar-a1", "rplidar-a2", "tim571", "ust-10lx", "authors-front90"}
    assert lidar_preset("ideal").ideal and not lidar_preset("rplidar-a1").ideal
    with pytest.raises(ConfigError, match="rplidar-a1"):
        lidar_preset("rplidar-a3")
    with pytest.raises(ConfigError, match="mixed_pixels"):
        dataclasses.replace(lidar_preset("rplidar-a1"), mixed_pixels="smear")
    with pytest.raises(ConfigError, match="rate_hz"):
        dataclasses.replace(lidar_preset("rplidar-a1"), rate_hz=float("nan"))


# sha256 (first 16 hex digits) of each array of a small ideal dataset. First written by the
# project's first sensor models (commit 72c6d6d, before the realistic models existed) and matched
# by every commit since, until the base controller's anti-windup (2026-12-17) moved the pose the
# robot settles at; re-recorded then, with the sensor models unchanged.
IDEAL_HASHES = [
    {
        "rgb": "7b0c8ed3f5f3d9e7",
        "scan": "34c31d3199581c26",
        "scan_class": "1a89fda8434e0bc7",
        "labels": "b39e17cb1ce8adde",
        "pose": "30f717ec66006ca5",
    },
    {
        "rgb": "7edc6b3d30ca0294",
        "scan": "7fee72cb022d52a7",
        "scan_class": "fe86daead73526e1",
        "labels": "5901a0b8b98cef8f",
        "pose": "fea6ef973382193a",
    },
]


def test_ideal_sensors_reproduce_the_first_models_bit_for_bit(tmp_path):
    cfg = DatasetConfig(
        domains="office,cafeteria", samples=12, resolution=(64, 48), seed=5, samples_per_shard=6, sensors="ideal"
    )
    generate(cfg, tmp_path)
    for k, want in enumerate(IDEAL_HASHES):
        arrays, _ = read_shard(tmp_path / f"shard-{k:05d}.npz", tuple(want))
        got = {a: hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()[:16] for a, v in arrays.items()}
        assert got == want


def test_a_domain_may_change_the_scanner_but_not_the_scan_convention(tmp_path, office):
    from envs.building import generate_building
    from envs.domains import resolve_domains

    path = tmp_path / "fleet.toml"
    path.write_text('name = "fleet"\nextends = "office"\n\n[lidar]\npreset = "tim571"\n')
    with World(generate_building(resolve_domains(str(path))[0], 0)) as w:
        assert w.lidar.config == lidar_preset("tim571")
    path.write_text('name = "fleet"\nextends = "office"\n\n[lidar]\npreset = "authors-front90"\n')
    with pytest.raises(ConfigError, match="scan convention"):
        World(generate_building(resolve_domains(str(path))[0], 0))
    path.write_text('name = "fleet"\nextends = "office"\n\n[lidar]\npreset = "rplidar-a9"\n')
    with pytest.raises(ConfigError, match="rplidar-a1"):
        resolve_domains(str(path))


def test_ideal_is_only_the_simple_model():
    ideal = lidar_preset("ideal")
    assert ideal.ideal and not dataclasses.replace(ideal, noise_rel=0.01).ideal
