"""Support frames: what a perception that adapts learns a new domain from.

When the robot arrives in a new kind of building an operator labels a few frames; here they
are ``shots`` frames recorded with ground truth along a collision-free drive through a
*separate* building of the domain (never the one the episodes run in), collected once per
domain. A domain's support building is seeded by :data:`SUPPORT_SEED` and the domain's name
alone (:func:`support_seed`) — not by the episode seeds, nor by which domains an env met before
— so every evaluation, every vector-env worker and every run adapts to a domain from the same
frames (and workers in one domain can share one served adaptation,
:mod:`ncl_nav.nav.perception.served`).
"""

from __future__ import annotations

import hashlib

import numpy as np

from envs.building import generate_building
from envs.domains import Domain
from envs.recording import drive
from envs.specs import CameraConfig, LidarConfig, RobotConfig
from envs.world import World
from ncl_nav.nav.perception import Perception, SupportFrame

#: Root seed of the support buildings.
SUPPORT_SEED = 12345
#: Control steps of the drive between two support frames (2 s at 10 Hz: views that differ).
FRAME_EVERY = 20


def support_seed(domain_name: str, root: int = SUPPORT_SEED) -> int:
    """The seed of ``domain_name``'s support building: a function of the name and ``root`` only
    (a stable digest, not Python's per-process ``hash``)."""
    name = int.from_bytes(hashlib.blake2b(domain_name.encode(), digest_size=8).digest(), "little")
    return int(np.random.SeedSequence([root, name]).generate_state(1)[0])


def support_frames(
    domain: Domain,
    shots: int,
    seed: int,
    camera: CameraConfig,
    lidar: LidarConfig,
    robot: RobotConfig | None = None,
    renderer: str = "tiny",
) -> list[SupportFrame]:
    """``shots`` labelled frames from a drive through the building of ``domain`` drawn with ``seed``
    (rendered with ``renderer``, as the frames the perception will see)."""
    with World(generate_building(domain, seed), camera=camera, lidar=lidar, robot=robot, renderer=renderer) as world:
        rng = np.random.default_rng(seed)
        frames = list(drive(world, rng, shots * FRAME_EVERY))[::FRAME_EVERY]
    return [SupportFrame(f.rgb, f.scan, f.freespace) for f in frames]


class DomainAdapter:
    """Keeps one perception adapted to the current domain: the first visit to a domain adapts it
    (``perception.adapt(support, key=domain.name)``), a return visit selects that adaptation
    again. Perceptions without ``needs_support`` are left alone."""

    def __init__(
        self,
        perception: Perception,
        shots: int,
        camera: CameraConfig,
        lidar: LidarConfig,
        robot: RobotConfig | None = None,
        seed: int = SUPPORT_SEED,
        renderer: str = "tiny",
    ):
        self.perception, self.shots, self.seed = perception, shots, seed
        self.camera, self.lidar, self.robot, self.renderer = camera, lidar, robot, renderer
        self.adapted: list[str] = []  # domain names, in the order they were first adapted to

    def enter(self, domain: Domain) -> None:
        """Make ``perception`` ready for ``domain``."""
        if not self.perception.needs_support:
            return
        if domain.name in self.adapted:
            try:
                self.perception.select(domain.name)
                return
            except KeyError:  # the perception dropped it (a bounded cache): adapt again, identically
                pass
        seed = support_seed(domain.name, self.seed)  # the name's alone: no per-visit state to keep
        support = support_frames(domain, self.shots, seed, self.camera, self.lidar, self.robot, self.renderer)
        self.perception.adapt(support, key=domain.name)
        if domain.name not in self.adapted:
            self.adapted.append(domain.name)
