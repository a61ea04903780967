"""The realistic imaging pipeline inside the world: supersampled legs, blur while turning."""

from __future__ import annotations

import dataclasses

import numpy as np

from envs import semantics as sem
from envs.building import single_room
from envs.camera_effects import IDEAL, REALISTIC
from envs.domains import builtin_domain
from envs.objects import ObjectSpec, Part
from envs.sensor_presets import lidar_preset
from envs.sensors import Camera
from envs.specs import CameraConfig
from envs.world import World


def _leg(x, y, r):
    return ObjectSpec("leg", [Part("cylinder", (r, 0.43), (0, 0, 0.215), (0.1, 0.1, 0.1), sem.CHAIR_LEG)], (r, r), x, y)


def test_column_supersampling_shows_a_thin_leg_as_a_partly_dark_column():
    # A 1-cm leg 3 m ahead covers about a third of a 160-px column: point sampling shows it fully
    # or not at all, area sampling as a partly darkened column.
    room = single_room(builtin_domain("office"), 8, 6, [_leg(4.3, 3.0, 0.005)])
    with World(room, camera=CameraConfig(imaging=IDEAL), lidar=lidar_preset("ideal")) as w:
        w.reset_robot(1.0, 3.0, 0.0)
        pose = (1.0, 3.0, 0.0)
        light = room.light_at(1.0, 3.0)
        ideal_cam = w.camera
        super_cam = Camera(w.client, CameraConfig(imaging=dataclasses.replace(IDEAL, supersample=4)))
        sharp, _ = ideal_cam.render(pose, light, w.label_lut, room.ceiling_rgb)
        soft, labels = super_cam.render(pose, light, w.label_lut, room.ceiling_rgb)
        # The floor row band where the leg stands (below the horizon, above the image bottom).
        band = slice(40, 70)
        back = np.median(soft[band].astype(float), axis=(0, 1)).mean()
        cols_soft = soft[band].astype(float).mean(axis=(0, 2))
        dip = back - cols_soft.min()
        assert 5 < dip < 0.8 * back  # visible, but not as dark as the leg itself
        assert (labels == sem.CHAIR_LEG).any()
        assert sharp.shape == soft.shape


def test_turning_blurs_the_image_along_the_motion():
    room = single_room(builtin_domain("lab"), 8, 6, [_leg(3.0, 2.6, 0.02), _leg(3.0, 3.4, 0.02)])
    imaging = dataclasses.replace(IDEAL, exposure_s=REALISTIC.exposure_s)
    with World(room, camera=CameraConfig(imaging=imaging), lidar=lidar_preset("ideal")) as w:
        w.reset_robot(1.0, 3.0, 0.0)
        pose, light = (1.0, 3.0, 0.0), room.light_at(1.0, 3.0)
        still, _ = w.camera.render(pose, light, w.label_lut, room.ceiling_rgb, motion=(0.0, 0.0, 0.1))
        turning, _ = w.camera.render(pose, light, w.label_lut, room.ceiling_rgb, motion=(0.0, 1.5, 0.1))
    s, t = still.astype(float).mean(axis=2), turning.astype(float).mean(axis=2)
    dx = lambda img: np.abs(np.diff(img, axis=1)).sum()  # noqa: E731
    dy = lambda img: np.abs(np.diff(img, axis=0)).sum()  # noqa: E731
    assert dx(t) < 0.9 * dx(s)  # edges across the motion are smeared
    assert dy(t) > 0.8 * dy(s)  # edges along it much less
