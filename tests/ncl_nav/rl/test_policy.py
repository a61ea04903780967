"""Loading a policy file: what is wrong with one is a one-line ConfigError naming the file."""

from __future__ import annotations

import json

import gymnasium as gym
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file

import ncl_nav  # noqa: F401  (registers the env)
from envs.config import ConfigError
from ncl_nav.rl.policy import SHIPPED_POLICY, Policy


@pytest.fixture(scope="module")
def shipped():
    with safe_open(str(SHIPPED_POLICY), framework="pt") as f:
        return f.metadata(), {k: f.get_tensor(k) for k in f.keys()}


@pytest.fixture(scope="module")
def spaces():
    env = gym.make("NCLIndoorNav-v0", config="fast")
    yield env.observation_space, env.action_space
    env.close()


def _without(d: dict, key: str) -> dict:
    return {k: v for k, v in d.items() if k != key}


def _variants(meta: dict, tensors: dict) -> dict:
    config = json.loads(meta["config"])
    weight = "policy.action_net.weight"
    nan = {k: torch.full_like(v, float("nan")) if k == weight else v for k, v in tensors.items()}
    return {
        "unknown config field": (tensors, {**meta, "config": json.dumps({**config, "bogus": 1})}, r"'config.bogus'"),
        "bad config value": (tensors, {**meta, "config": json.dumps({**config, "gamma": 2.0})}, "config.gamma = 2.0"),
        "config not an object": (tensors, {**meta, "config": "[1]"}, "expected a table/object, got list"),
        "config not JSON": (tensors, {**meta, "config": "{"}, "no valid ncl-nav training config"),
        "no config": (tensors, _without(meta, "config"), "holds no training config"),
        "no clip_obs": (tensors, _without(meta, "clip_obs"), "lacks the metadata key 'clip_obs'"),
        "bad epsilon": (tensors, {**meta, "epsilon": "tiny"}, "epsilon = 'tiny' must be a number"),
        "nan weights": (nan, meta, f"tensor '{weight}' holds NaN or infinite values"),
        "missing statistics": (_without(tensors, "obs_rms.scan.var"), meta, "lacks the tensor obs_rms.scan.var"),
        "no weights": ({k: v for k, v in tensors.items() if k.startswith("obs_rms.")}, meta, "no policy weights"),
    }


#: The cases of :func:`_variants`.
CASES = (
    "unknown config field",
    "bad config value",
    "config not an object",
    "config not JSON",
    "no config",
    "no clip_obs",
    "bad epsilon",
    "nan weights",
    "missing statistics",
    "no weights",
)


@pytest.mark.parametrize("case", CASES)
def test_a_bad_file_is_one_line_naming_it(case, shipped, tmp_path):
    tensors, meta, match = _variants(*shipped)[case]
    path = tmp_path / "bad.safetensors"
    save_file(tensors, str(path), metadata=meta)
    with pytest.raises(ConfigError, match=match) as err:
        Policy(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda t: _without(t, "policy.action_net.bias"), "lacks the tensor policy.action_net.bias"),
        (lambda t: {**t, "policy.extra.weight": torch.zeros(2)}, "unknown tensor policy.extra.weight"),
        (
            lambda t: {**t, "policy.action_net.weight": torch.zeros(3, 3)},
            r"has shape \(3, 3\), this env needs \(2, 128\)",
        ),
        (lambda t: {**t, "obs_rms.scan.mean": torch.zeros(7, dtype=torch.float64)}, "differ in shape"),
    ],
)
def test_tensors_that_do_not_fit_the_env_are_one_line(edit, match, shipped, spaces, tmp_path):
    meta, tensors = shipped
    path = tmp_path / "bad.safetensors"
    save_file(edit(tensors), str(path), metadata=meta)
    with pytest.raises(ConfigError, match=match) as err:
        Policy(path).act(spaces[0].sample(), *spaces)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_a_policy_for_another_scan_size_is_named(shipped, spaces, tmp_path):
    meta, tensors = shipped
    env = gym.make("NCLIndoorNav-v0", config="fast", scan_bins=180)
    path = tmp_path / "p.safetensors"
    save_file(tensors, str(path), metadata=meta)
    with pytest.raises(ConfigError, match=r"scan.0.weight has shape \(64, 90\), this env needs \(64, 180\)"):
        Policy(path).act(env.observation_space.sample(), env.observation_space, env.action_space)
    env.close()
    stats = {f"obs_rms.scan.{p}": torch.zeros(7, dtype=torch.float64) for p in ("mean", "var")}
    save_file({**tensors, **stats}, str(path), metadata=meta)
    with pytest.raises(ConfigError, match=r"scan statistics have shape \(7,\), but this env's scan has shape \(90,\)"):
        Policy(path).act(spaces[0].sample(), *spaces)


def test_the_shipped_policy_loads_and_acts(spaces):
    action = Policy(SHIPPED_POLICY).act(spaces[0].sample(), *spaces)
    assert action.shape == (2,)
