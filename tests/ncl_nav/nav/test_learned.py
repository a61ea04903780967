"""The few-shot segmenters as env perception plug-ins."""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import ncl_nav  # noqa: F401  (registers the env)
from ncl.adapt import AdaptConfig
from ncl.models import build_model
from ncl.weights import save
from ncl_nav.nav.perception import PERCEPTIONS, SupportFrame
from ncl_nav.nav.perception.learned import LearnedPerception

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "ncl"))
from ncl_helpers import TINY, easy_frames  # noqa: E402


@pytest.fixture
def tiny_weights(tmp_path):
    torch.manual_seed(0)
    return save(build_model("ncl", **TINY), tmp_path / "ncl.safetensors")


def test_registered_names():
    assert {"ncl", "vision", "panet", "cwt", "bam"} <= set(PERCEPTIONS)


@pytest.mark.parametrize("method", ["ncl", "cwt", "bam"])
def test_adapt_select_and_batched_predict(method, tmp_path):
    torch.manual_seed(0)
    weights = save(build_model(method, **TINY), tmp_path / f"{method}.safetensors")
    p = LearnedPerception(method, weights=str(weights), adapt_config=AdaptConfig(epochs=2))
    with pytest.raises(RuntimeError, match="adapt"):
        p.predict(np.zeros((24, 32, 3), np.uint8), np.ones(360, np.float32))
    rgb, scan, mask = easy_frames(4, width=64, height=48)  # another resolution than the model's
    p.adapt([SupportFrame(rgb[0], scan[0], mask[0])], key="a")
    first = p._current
    p.adapt([SupportFrame(rgb[1], scan[1], mask[1])], key="b")
    p.select("a")
    assert p._current is first
    with pytest.raises(KeyError, match="adapted: a, b"):
        p.select("c")
    batch = p.predict_batch(rgb, scan)
    assert batch.shape == (4, 48, 64) and batch.dtype == np.uint8 and set(np.unique(batch)) <= {0, 1}
    assert np.array_equal(batch[2], p.predict(rgb[2], scan[2]))
    with pytest.raises(ValueError, match="360"):
        p.predict(rgb[0], scan[0, :180])


def test_env_runs_with_a_learned_perception(tiny_weights):
    p = LearnedPerception("ncl", weights=str(tiny_weights), adapt_config=AdaptConfig(epochs=1))
    env = gym.make("NCLIndoorNav-v0", config="fast", perception=p, domains="lab")
    obs, info = env.reset(seed=0)
    assert obs["freespace"].shape == env.observation_space["freespace"].shape
    env.action_space.seed(0)
    for _ in range(3):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:  # stepping on would raise ResetNeeded
            break
    assert env.observation_space.contains(obs)
    env.close()


def test_shipped_plugin_by_name_in_the_env():
    env = gym.make("NCLIndoorNav-v0", config="fast", perception="vision", domains="lobby")
    obs, _ = env.reset(seed=1)
    obs, *_ = env.step(np.zeros(2, np.float32))
    free = obs["freespace"]
    assert 0.05 < (free > 0).mean() < 0.95  # a real segmentation, neither all free nor all blocked
    env.close()


def test_weights_of_another_method_are_refused_unless_allowed(tmp_path):
    from envs.config import ConfigError

    torch.manual_seed(0)
    vision = save(build_model("vision", **TINY), tmp_path / "vision.safetensors")
    with pytest.raises(ConfigError, match=r"'vision' weights, not 'ncl'.*allow_other_method=True") as err:
        LearnedPerception("ncl", weights=str(vision))
    assert "\n" not in str(err.value) and str(vision) in str(err.value)
    assert LearnedPerception("ncl", weights=str(vision), allow_other_method=True).method == "vision"
    assert LearnedPerception(weights=str(vision)).method == "vision"  # no method: the file's own
    assert LearnedPerception("vision", weights=str(vision)).method == "vision"
    with pytest.raises(ConfigError, match="nlc"):
        LearnedPerception("nlc", weights=str(vision))


def test_the_segmenter_device_is_validated_before_anything_loads(tmp_path):
    from envs.config import ConfigError

    torch.manual_seed(0)
    path = save(build_model("vision", **TINY), tmp_path / "vision.safetensors")
    seg = LearnedPerception(weights=str(path), device="auto")  # CUDA where there is one, else the CPU
    assert seg.device == ("cuda" if torch.cuda.is_available() else "cpu")
    assert str(next(seg.model.parameters()).device).startswith(seg.device)
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="sees no CUDA device"):
            LearnedPerception(weights=str(path), device="cuda")
        with pytest.raises(ConfigError, match="sees no CUDA device"):
            gym.make("NCLIndoorNav-v0", config="fast", perception=str(path), device="cuda")
    with pytest.raises(ConfigError, match="device = 'gpu'"):
        gym.make("NCLIndoorNav-v0", config="fast", perception="oracle", device="gpu")


def test_the_env_renders_with_egl_where_the_plugin_loads():
    from envs.sensors import egl_available

    if not egl_available():
        pytest.skip("PyBullet's eglRendererPlugin does not load here")
    env = gym.make("NCLIndoorNav-v0", config="fast", perception="oracle", domains="office", renderer="egl")
    obs, _ = env.reset(seed=0)
    assert env.unwrapped.world.renderer == "egl" and env.observation_space.contains(obs)
    obs, *_ = env.step(np.zeros(2, np.float32))
    assert 0.05 < (obs["freespace"] > 0).mean() < 0.95
    env.close()


def test_adaptations_are_bounded_and_a_dropped_domain_adapts_again_identically(tiny_weights):
    from envs.config import ConfigError
    from envs.domains import builtin_domain
    from envs.sensor_presets import lidar_preset
    from envs.specs import CameraConfig
    from ncl_nav.nav.support import DomainAdapter

    p = LearnedPerception(weights=str(tiny_weights), adapt_config=AdaptConfig(epochs=1), max_adaptations=2)
    adapter = DomainAdapter(p, 1, CameraConfig(width=64, height=48), lidar_preset("ideal"))
    rgb, scan, _ = easy_frames(2, width=64, height=48)
    office, lab, lobby = (builtin_domain(n) for n in ("office", "lab", "lobby"))
    adapter.enter(office)
    first = p.predict_batch(rgb, scan)
    adapter.enter(lab)
    adapter.enter(lobby)  # office is dropped: only the two used last are kept
    assert list(p._adapted) == ["lab", "lobby"]
    adapter.enter(office)  # adapted again, from the same support frames
    assert np.array_equal(p.predict_batch(rgb, scan), first)
    assert adapter.adapted == ["office", "lab", "lobby"] and list(p._adapted) == ["lobby", "office"]
    with pytest.raises(ConfigError, match="max_adaptations = 0"):
        LearnedPerception(weights=str(tiny_weights), max_adaptations=0)
