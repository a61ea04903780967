"""Recording drives: long, smooth, collision-free, and reproducible."""

import numpy as np

from envs.building import generate_building
from envs.domains import builtin_domain
from envs.recording import DriveStats, drive
from envs.specs import CameraConfig
from envs.world import World


def _run(domain, seed, n=150):
    stats = DriveStats()
    with World(generate_building(builtin_domain(domain), seed), camera=CameraConfig(48, 36)) as w:
        poses = np.stack([f.pose for f in drive(w, np.random.default_rng(seed), n, stats=stats)])
    return poses, stats


def test_drive_covers_ground_without_contacts():
    for domain in ("office", "cafeteria", "warehouse"):
        poses, stats = _run(domain, 4)
        assert stats.frames == 150 and stats.contacts == 0, (domain, stats)
        assert stats.distance > 5.0, (domain, stats)  # 15 s of driving at a tele-operator's pace
        assert np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1).max() < 0.15


def test_drive_is_reproducible():
    a, _ = _run("lab", 9, 40)
    b, _ = _run("lab", 9, 40)
    assert a.tobytes() == b.tobytes()


def test_drive_where_free_space_touches_only_diagonally():
    """Regression: classroom/332611 once had free cells linked only at a corner, which the
    component search counted as connected but A* (no corner cutting) could not cross."""
    stats = DriveStats()
    with World(generate_building(builtin_domain("classroom"), 332611), camera=CameraConfig(32, 24)) as w:
        frames = list(drive(w, np.random.default_rng(42), 20, stats=stats))
    assert len(frames) == 20 and stats.contacts == 0
