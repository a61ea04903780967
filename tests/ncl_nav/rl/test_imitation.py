"""The DAgger warm start: return statistics by hand, the supervised fit, a tiny warm-started run."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import ncl_nav  # noqa: F401
from ncl_nav.rl.config import TrainConfig
from ncl_nav.rl.imitation import ImitationConfig, _returns, collect, fit, normalise, statistics
from ncl_nav.rl.policy import make_policy
from ncl_nav.rl.ppo import train


def test_returns_and_running_return_variance_by_hand():
    assert _returns([1.0, 0.0, 2.0], 0.5).tolist() == [1.5, 1.0, 2.0]
    eps = [{"scan": [[0.0], [2.0]], "reward": [1.0, 1.0]}, {"scan": [[4.0]], "reward": [3.0]}]
    rms, var = statistics(eps, 0.5)
    # VecNormalize's running return: 1, 1*0.5+1 = 1.5 (episode 1), 3 (episode 2).
    assert var == pytest.approx(np.var([1.0, 1.5, 3.0]))
    assert rms["scan"][0] == pytest.approx([2.0]) and rms["scan"][1] == pytest.approx([8 / 3])
    out = normalise({"scan": np.array([2.0]), "goal": np.array([5.0])}, {"scan": (np.array([1.0]), np.array([4.0]))})
    assert out["scan"] == pytest.approx([0.5]) and out["goal"] == pytest.approx([5.0])


@pytest.fixture(scope="module")
def expert_episodes():
    kwargs = {"config": "fast", "perception": "oracle", "shield": "mask", "domains": "office"}
    return kwargs, collect(kwargs, [3, 4], max_steps=120, workers=1)


def test_expert_episodes_hold_labels_for_every_observation(expert_episodes):
    _, eps = expert_episodes
    for ep in eps:
        n = len(ep["action"])
        assert n > 10 and len(ep["reward"]) == n and len(ep["freespace"]) == n
        a = np.asarray(ep["action"])
        assert np.abs(a).max() <= 1.0 and a[:, 0].max() > 0.2  # the expert drives forward


def test_fit_moves_the_policy_towards_the_expert(expert_episodes):
    kwargs, eps = expert_episodes
    env = gym.make("NCLIndoorNav-v0", config="fast", domains="office")
    policy = make_policy(env.observation_space, env.action_space)
    env.close()
    rms, var = statistics(eps, 0.99)
    first = fit(policy, eps, rms, var, 0.99, ImitationConfig(epochs=1, learning_rate=1e-4))
    last = fit(policy, eps, rms, var, 0.99, ImitationConfig(epochs=15, log_std=-1.5))
    assert last["action_mse"] < 0.7 * first["action_mse"]
    assert float(policy.log_std.detach().mean()) == pytest.approx(-1.5)


def test_warm_started_run_records_its_rounds(tmp_path):
    config = TrainConfig(
        timesteps=32,
        n_envs=1,
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        eval_every=10**9,
        checkpoint_every=10**9,
        domains="office",
        bc_episodes=1,
        dagger_rounds=1,
        dagger_episodes=1,
    )
    train(config, tmp_path, progress_bar=False, verbose=0)
    history = json.loads((tmp_path / "imitation.json").read_text())
    assert [h["round"] for h in history] == [0, 1] and history[1]["samples"] > history[0]["samples"]
    assert (tmp_path / "policy.safetensors").is_file()


def test_bad_warm_start_settings_are_clear_errors():
    with pytest.raises(ValueError, match="bc_episodes = -1"):
        TrainConfig(bc_episodes=-1)
