"""Support frames: what a perception that adapts learns a new domain from.

When the robot arrives in a new kind of building an operator labels a few frames; here they
are ``shots`` frames recorded with ground truth along a collision-free drive through a
*separate* building of the domain (never the one the episodes run in), collected once per
domain. The support buildings' seeds depend only on :data:`SUPPORT_SEED` and how many domains
came before, not on the episode seeds, so every evaluation adapts from the same frames.
"""

from __future__ import annotations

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
        self._seeds: dict[str, int] = {}  # each domain's support seed, drawn on its first visit

    def enter(self, domain: Domain) -> None:
        """Make ``perception`` ready for ``domain``."""
        if not self.perception.needs_support:
            return
        if domain.name in self._seeds:
            try:
                self.perception.select(domain.name)
                return
            except KeyError:  # the perception dropped it (a bounded cache): adapt again, identically
                pass
        else:
            self._seeds[domain.name] = int(np.random.SeedSequence([self.seed, len(self._seeds)]).generate_state(1)[0])
        seed = self._seeds[domain.name]
        support = support_frames(domain, self.shots, seed, self.camera, self.lidar, self.robot, self.renderer)
        self.perception.adapt(support, key=domain.name)
        if domain.name not in self.adapted:
            self.adapted.append(domain.name)
