"""A perception plug-in's output is checked, and its failures name it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import ncl_nav  # noqa: F401  (registers the env)
from envs.config import ConfigError
from ncl_nav.nav.perception import NoPerception, Perception, PerceptionError, check_mask

SHAPE = (60, 80)  # the fast preset's camera, H x W
NAME = f"{__name__}:Returns"  # how the env names an instance of the class below


class Returns(Perception):
    """Returns what ``make(rgb)`` makes; counts its calls."""

    def __init__(self, make):
        self.make, self.calls = make, 0

    def predict(self, rgb, scan, truth=None):
        self.calls += 1
        return self.make(rgb)


class Raises(Perception):
    """Adapts, selects or predicts by raising ``error`` where ``where`` says."""

    needs_support = True

    def __init__(self, where: str, error: Exception):
        self.where, self.error, self.adapted = where, error, []

    def adapt(self, support, key=None):
        self.adapted.append(key)
        if self.where == "adapt":
            raise self.error

    def select(self, key):
        if self.where == "select":
            raise self.error

    def predict(self, rgb, scan, truth=None):
        if self.where == "predict":
            raise self.error
        return np.ones(rgb.shape[:2], np.uint8)


def _lower_half(dtype):
    def make(rgb):
        mask = np.zeros(rgb.shape[:2], dtype)
        mask[rgb.shape[0] // 2 :] = 1
        return mask

    return make


def _env(perception, **kw):
    return gym.make("NCLIndoorNav-v0", config="fast", perception=perception, domains="lab", **kw)


def _full(value, dtype):
    return np.full(SHAPE, value, dtype)


@pytest.mark.parametrize(
    "mask, match",
    [
        (_full(0.9, np.float32), r"a float32 mask.*\(p > 0\.5\)"),
        (_full(np.nan, np.float64), "a float64 mask"),
        (_full(1, bool).astype(complex), "a complex128 mask"),
        (_full(255, np.uint8), r"mask values 255;.*255 is the observation's free"),
        (_full(2, np.int64), "mask values 2;"),
        (_full(-1, np.int8), "mask values -1;"),
        (np.arange(SHAPE[0] * SHAPE[1]).reshape(SHAPE), r"mask values 2, 3, 4, 5, 6, \.\.\."),
        (None, "returned None, not a numpy array"),
        (np.ones(SHAPE, np.uint8).tolist(), "returned a list, not a numpy array"),
        (np.ones((30, 40), np.uint8), r"shape \(30, 40\)"),
        (np.ones((*SHAPE, 1), np.uint8), r"shape \(60, 80, 1\)"),
        (np.ones(SHAPE[::-1], np.uint8), r"shape \(80, 60\)"),
    ],
)
def test_masks_out_of_the_convention_are_one_line_errors_naming_the_plugin(mask, match):
    with pytest.raises(PerceptionError, match=match) as err:
        check_mask(mask, SHAPE, "my_pkg.seg:Seg")
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith("perception 'my_pkg.seg:Seg': predict returned")
    assert "expected a 60x80 (the camera's HxW) numpy array, uint8 (or bool), 0 = obstacle, 1 = free" in message
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize("dtype", [np.uint8, bool, np.int64, np.int8, np.uint16])
def test_masks_in_the_convention_pass_unchanged(dtype):
    mask = _lower_half(dtype)(np.zeros((*SHAPE, 3), np.uint8))
    assert check_mask(mask, SHAPE, "x") is mask
    assert check_mask(np.zeros(SHAPE, dtype), SHAPE, "x") is not None  # all obstacle is a valid answer


@pytest.mark.parametrize("make", [lambda rgb: np.full(rgb.shape[:2], 255, np.uint8), lambda rgb: None])
def test_the_env_checks_the_mask_at_reset(make):
    env = _env(Returns(make))
    try:
        with pytest.raises(PerceptionError, match=f"perception '{NAME}': predict returned"):
            env.reset(seed=0)
    finally:
        env.close()


def test_the_env_checks_every_mask_not_only_the_first():
    good = _lower_half(np.uint8)
    plugin = Returns(lambda rgb: good(rgb) if plugin.calls < 3 else good(rgb).astype(np.float32))
    env = _env(plugin)
    try:
        env.reset(seed=0)
        env.step(np.zeros(2, np.float32))
        with pytest.raises(PerceptionError, match="a float32 mask"):
            env.step(np.zeros(2, np.float32))
        assert plugin.calls == 3
    finally:
        env.close()


def _rollout(make, steps=4):
    env = _env(Returns(make))
    try:
        out = [env.reset(seed=2)[0]]
        for _ in range(steps):
            obs, reward, terminated, _, info = env.step(np.array([0.6, 0.3], np.float32))
            out.append((obs, reward, info["shield_intervened"], info["executed_action"]))
            if terminated:
                break
        return out
    finally:
        env.close()


def _flat(x):
    if isinstance(x, dict):
        return [(k, *_flat(v)) for k, v in sorted(x.items())]
    if isinstance(x, (tuple, list)):
        return [y for v in x for y in _flat(v)]
    return [x.tobytes() if isinstance(x, np.ndarray) else x]


def test_bool_and_wider_integer_masks_give_the_episode_a_uint8_mask_gives():
    # The check passes these through untouched: the observation and the shield read them as 0/1.
    reference = _flat(_rollout(_lower_half(np.uint8)))
    for dtype in (bool, np.int64):
        assert _flat(_rollout(_lower_half(dtype))) == reference


@pytest.mark.parametrize("where", ["adapt", "predict"])
def test_an_exception_inside_the_plugin_names_it_and_keeps_its_cause(where):
    error = RuntimeError("CUDA out of memory.\nTried to allocate 2 GiB")
    env = _env(Raises(where, error), support_shots=1)
    try:
        with pytest.raises(PerceptionError) as err:
            env.reset(seed=0)
    finally:
        env.close()
    assert str(err.value) == (
        f"perception '{__name__}:Raises': {where} raised RuntimeError: CUDA out of memory."
    )  # one line; the rest is in the cause
    assert err.value.__cause__ is error and err.value.__cause__.__traceback__ is not None


def test_a_select_that_fails_names_the_plugin_and_a_missing_one_is_adapted_again():
    env = _env(Raises("select", TypeError("bad key type")), support_shots=1, episodes_per_building=1)
    try:
        env.reset(seed=0)
        with pytest.raises(PerceptionError, match=f"perception '{__name__}:Raises': select raised TypeError"):
            env.reset(seed=1)  # lab again: its adaptation is selected
    finally:
        env.close()

    plugin = Raises("select", KeyError("dropped"))
    env = _env(plugin, support_shots=1, episodes_per_building=1)
    try:
        env.reset(seed=0)
        env.reset(seed=1)  # a KeyError is the plug-in's "not kept": the adapter adapts again
    finally:
        env.close()
    assert plugin.adapted == ["lab", "lab"]


def test_a_config_error_inside_the_plugin_stays_one_and_names_it():
    env = _env(Raises("predict", ConfigError("scan has 360 beams; the ncl model needs 180")))
    try:
        with pytest.raises(ConfigError, match=f"^perception '{__name__}:Raises': predict: scan has 360 beams"):
            env.reset(seed=0)
    finally:
        env.close()


def test_a_spec_plugin_is_named_by_its_spec():
    env = gym.make("NCLIndoorNav-v0", config="fast", perception="none", domains="lab")
    try:
        env.unwrapped.perception.predict = lambda rgb, scan, truth=None: np.ones(rgb.shape[:2], np.float32)
        with pytest.raises(PerceptionError, match="^perception 'none': predict returned a float32 mask"):
            env.reset(seed=0)
    finally:
        env.close()


def test_the_env_keeps_the_plugin_it_was_given():
    plugin = NoPerception()
    env = _env(plugin)
    try:
        env.reset(seed=0)
        assert env.unwrapped.perception is plugin
    finally:
        env.close()
