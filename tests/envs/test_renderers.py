"""The opt-in EGL renderer: the same labels as the TinyRenderer, a quiet stdout, and a fallback
to the TinyRenderer (with a warning) where the plug-in cannot load."""

from __future__ import annotations

import numpy as np
import pytest

from envs import semantics as sem
from envs import world as world_mod
from envs.building import generate_building, single_room
from envs.config import ConfigError
from envs.domains import builtin_domain
from envs.objects import ObjectSpec, Part
from envs.sensors import egl_available
from envs.world import World

needs_egl = pytest.mark.skipif(not egl_available(), reason="PyBullet's eglRendererPlugin does not load here")


def _leg(x, y, r):
    return ObjectSpec("leg", [Part("cylinder", (r, 0.43), (0, 0, 0.215), (0.1, 0.1, 0.1), sem.CHAIR_LEG)], (r, r), x, y)


def _frames(building, renderer, poses):
    with World(building, renderer=renderer) as w:
        assert w.renderer == renderer
        out = []
        for x, y, yaw in poses:
            w.reset_robot(x, y, yaw)
            out.append(w.observe())
    return out


@needs_egl
def test_egl_labels_match_the_tiny_renderers():
    # A generated office (walls, furniture, chair legs) from three poses: the two rasterisers
    # agree on (nearly) every pixel's class; they differ only along some edges.
    building = generate_building(builtin_domain("office"), 3)
    rng = np.random.default_rng(0)
    poses = [(*r.rect.center, float(rng.uniform(-3, 3))) for r in building.plan.rooms[:3]]
    tiny, egl = _frames(building, "tiny", poses), _frames(building, "egl", poses)
    for a, b in zip(tiny, egl):
        assert a.labels.shape == b.labels.shape and a.rgb.shape == b.rgb.shape
        agree = (a.labels == b.labels).mean()
        assert agree > 0.98, agree
        assert set(np.unique(a.labels)) == set(np.unique(b.labels))


@needs_egl
def test_a_thin_leg_is_labelled_by_both_renderers():
    # Columns of a 4-cm leg 2 m ahead: the same to within a pixel at either edge.
    room = single_room(builtin_domain("office"), 8, 6, [_leg(3.0, 3.0, 0.02)])
    (tiny,), (egl,) = (_frames(room, r, [(1.0, 3.0, 0.0)]) for r in ("tiny", "egl"))
    cols = [np.nonzero((f.labels == sem.CHAIR_LEG).any(0))[0] for f in (tiny, egl)]
    assert len(cols[0]) and len(cols[1])
    assert abs(cols[0].min() - cols[1].min()) <= 1 and abs(cols[0].max() - cols[1].max()) <= 1


@needs_egl
def test_the_egl_plugin_does_not_write_to_stdout(capfd):
    room = single_room(builtin_domain("office"), 8, 6, [])
    _frames(room, "egl", [(1.0, 3.0, 0.0)])
    assert capfd.readouterr().out == ""  # a command's --json output stays parseable


def test_egl_falls_back_to_the_tiny_renderer_with_a_warning(monkeypatch):
    monkeypatch.setattr(world_mod, "load_egl", lambda client: False)
    monkeypatch.setattr(world_mod, "_EGL_WARNED", False)
    room = single_room(builtin_domain("office"), 8, 6, [])
    with pytest.warns(RuntimeWarning, match="TinyRenderer instead"):
        with World(room, renderer="egl") as w:
            assert w.renderer == "tiny" and w.camera.renderer == "tiny"
            w.reset_robot(1.0, 3.0, 0.0)
            assert w.observe().labels.shape == (120, 160)


def test_an_unknown_renderer_is_a_one_line_error():
    room = single_room(builtin_domain("office"), 8, 6, [])
    with pytest.raises(ConfigError, match="renderer = 'vulkan' is not one of: tiny, egl"):
        World(room, renderer="vulkan")
