"""One segmenter served to many envs (ncl_nav.nav.perception.served): the masks are the ones each
env's own plug-in would give, frames batch, adaptations are shared and re-made, errors travel."""

from __future__ import annotations

import pickle
import sys
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import ncl_nav  # noqa: F401  (registers the env)
from envs.config import ConfigError
from ncl.adapt import AdaptConfig
from ncl_nav.nav.perception import NoPerception, SupportFrame
from ncl_nav.nav.perception.learned import LearnedPerception
from ncl_nav.nav.perception.served import PerceptionServer, RemoteTraceback, ServedPerception
from ncl_nav.rl.config import TrainConfig
from ncl_nav.rl.ppo import serves_perception

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "ncl"))
from ncl_helpers import easy_frames  # noqa: E402

FAST_ADAPT = AdaptConfig(epochs=3)


def _own(**kw) -> LearnedPerception:
    """The shipped NCL with a short adaptation (the frames below are easy)."""
    return LearnedPerception("ncl", adapt_config=FAST_ADAPT, **kw)


def _support(seed: int, n: int = 2, inverted: bool = False) -> list[SupportFrame]:
    """Support frames; ``inverted`` labels the wall free and the floor not: another adaptation."""
    rgb, scan, mask = easy_frames(n, seed=seed)
    return [SupportFrame(r, s, 1 - m if inverted else m) for r, s, m in zip(rgb, scan, mask)]


def _drive(perception, seed: int, steps: int = 25) -> np.ndarray:
    """The freespace observations of a fast-preset episode under fixed actions."""
    env = gym.make("NCLIndoorNav-v0", config="fast", perception=perception, domains="office,lab")
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, 2))
    obs, _ = env.reset(seed=seed)
    out = [obs["freespace"]]
    for a in actions:
        obs, _, term, trunc, _ = env.step(a)
        out.append(obs["freespace"])
        if term or trunc:
            obs, _ = env.reset()
            out.append(obs["freespace"])
    env.close()
    return np.stack(out)


def test_shipped_ncl_masks_do_not_depend_on_the_batch():
    # The server batches whichever frames arrive together; that is exact only if a frame's mask
    # is the same alone and in a batch.
    p = LearnedPerception("ncl", adapt_config=FAST_ADAPT)
    w, h = p.size
    rgb, scan, mask = easy_frames(9, seed=3, width=w, height=h)
    p.adapt([SupportFrame(r, s, m) for r, s, m in zip(rgb[:2], scan[:2], mask[:2])], key="a")
    single = np.stack([p.predict(rgb[i], scan[i]) for i in range(2, 9)])
    assert np.array_equal(p.predict_batch(rgb[2:9], scan[2:9]), single)
    assert np.array_equal(p.predict_batch(rgb[2:5], scan[2:5]), single[:3])


def test_an_env_with_a_served_perception_sees_what_its_own_plug_in_gives():
    own = _drive(_own(), seed=4)
    with PerceptionServer(_own()) as server:
        served = _drive(server.client(), seed=4)
        assert server.stats.frames == len(served) and server.stats.adaptations >= 1
    assert np.array_equal(own, served)
    assert 0 < own.mean() < 255  # a real mask, neither all free nor all obstacle


def test_lockstep_clients_are_batched_and_share_the_adaptation_of_the_same_support():
    rgb, scan, _ = easy_frames(6, seed=9)
    own = _own()
    own.adapt(_support(1), key="office")
    expected = own.predict_batch(rgb, scan)
    with PerceptionServer(_own(), max_wait=0.5, active_window=60.0) as server:
        clients = [server.client() for _ in range(3)]
        for c in clients:
            c.adapt(_support(1), key="office")
        assert (server.stats.adaptations, server.stats.shared_adaptations) == (1, 2)
        # one by one (each waits up to max_wait for the others): every client is active now
        for i, c in enumerate(clients):
            assert np.array_equal(c.predict(rgb[i], scan[i]), expected[i])
        got = [None] * 3
        barrier = threading.Barrier(3)

        def ask(i):
            barrier.wait()
            got[i] = clients[i].predict(rgb[3 + i], scan[3 + i])

        threads = [threading.Thread(target=ask, args=(i,)) for i in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert server.stats.batch_sizes.get(3) == 1  # the three frames went through in one batch
    assert np.array_equal(np.stack(got), expected[3:])


def test_other_support_frames_are_another_adaptation_and_a_dropped_one_is_made_again():
    rgb, scan, _ = easy_frames(2, seed=5)
    ref_a, ref_b = _own(), _own()
    ref_a.adapt(_support(1), key="office")
    ref_b.adapt(_support(1, inverted=True), key="office")
    assert not np.array_equal(ref_a.predict_batch(rgb, scan), ref_b.predict_batch(rgb, scan))
    with PerceptionServer(_own(max_adaptations=1)) as server:
        a, b = server.client(), server.client()
        a.adapt(_support(1), key="office")
        b.adapt(_support(1, inverted=True), key="office")  # same domain name, other frames: its own adaptation
        assert server.stats.adaptations == 2  # and the server's cache of one dropped a's
        assert np.array_equal(a.predict_batch(rgb, scan), ref_a.predict_batch(rgb, scan))
        assert server.stats.adaptations == 3  # a's, made again from the frames the client kept
        assert np.array_equal(b.predict_batch(rgb, scan), ref_b.predict_batch(rgb, scan))
        with pytest.raises(KeyError, match="lab"):
            a.select("lab")  # never adapted: the env's DomainAdapter then adapts it


def test_served_errors_keep_their_type_and_the_servers_traceback():
    with PerceptionServer(_own()) as server:
        c = server.client()
        with pytest.raises(RuntimeError, match="adapt"):
            c.predict(np.zeros((24, 32, 3), np.uint8), np.ones(360, np.float32))
        c.adapt(_support(1), key="office")
        with pytest.raises(ConfigError, match="scan has 90 beams") as info:
            c.predict(np.zeros((24, 32, 3), np.uint8), np.ones(90, np.float32))
        assert isinstance(info.value.__cause__, RemoteTraceback) and "_check_scan" in str(info.value.__cause__)
        copy = pickle.loads(pickle.dumps(c))  # a used client pickles without its connection
        assert isinstance(copy, ServedPerception) and copy._conn is None and copy.needs_support
    with pytest.raises(RuntimeError, match="perception server at .* (closed|is not reachable)"):
        c.predict(np.zeros((24, 32, 3), np.uint8), np.ones(360, np.float32))
    with pytest.raises(ConfigError, match="max_wait = nan"):
        PerceptionServer("none", max_wait=float("nan"))


def test_oracle_served_to_subprocess_workers_gives_the_same_observations():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    actions = np.random.default_rng(0).uniform(-1, 1, (12, 2, 2))

    def run(perceptions):
        venv = SubprocVecEnv([_EnvFn(p) for p in perceptions])
        venv.seed(3)
        out = [venv.reset()["freespace"]]
        out += [venv.step(a)[0]["freespace"] for a in actions]
        venv.close()
        return np.stack(out)

    own = run(["oracle", "oracle"])
    with PerceptionServer("oracle", max_wait=0.5) as server:
        served = run([server.client(), server.client()])
        assert server.stats.frames == served.shape[0] * 2 and server.stats.batch_sizes.get(2, 0) > 0
    assert np.array_equal(own, served)


class _EnvFn:
    """A picklable env factory (workers import this module, which registers the env)."""

    def __init__(self, perception):
        self.perception = perception

    def __call__(self):
        return gym.make("NCLIndoorNav-v0", config="fast", perception=self.perception)


def test_training_serves_a_learned_perception_on_cuda_or_when_asked():
    assert not serves_perception(TrainConfig(perception="ncl", n_envs=2))  # auto on the CPU: per env
    assert not serves_perception(TrainConfig(perception="oracle", n_envs=2, serve_perception="auto"))
    assert serves_perception(TrainConfig(perception="oracle", n_envs=1, serve_perception="on"))
    with pytest.raises(ConfigError, match="serve_perception"):
        TrainConfig(serve_perception="sometimes")


class _Slow(NoPerception):
    """All free, after a pause: a request the server is still working on."""

    def predict(self, rgb, scan, truth=None):
        time.sleep(0.5)
        return super().predict(rgb, scan, truth)


def test_closing_wakes_a_waiting_client_and_a_bad_handshake_does_not_stop_the_server():
    from multiprocessing import AuthenticationError
    from multiprocessing.connection import Client

    server = PerceptionServer(_Slow())
    with pytest.raises(AuthenticationError):
        Client(server.address, authkey=b"not the key")
    c = server.client()
    frame = (np.zeros((4, 4, 3), np.uint8), np.ones(360, np.float32))
    assert c.predict(*frame).shape == (4, 4)  # served after the failed handshake
    errors = []

    def ask():
        try:
            for _ in range(3):
                c.predict(*frame)
        except RuntimeError as exc:
            errors.append(str(exc))

    t = threading.Thread(target=ask)
    t.start()
    time.sleep(0.2)
    server.close()
    t.join(timeout=10)
    assert not t.is_alive() and errors and "perception server" in errors[0]


def test_every_env_handed_one_client_gets_its_own_copy():
    from ncl_nav.nav.perception import make_perception

    with PerceptionServer("none") as server:
        c = server.client()
        a, b = make_perception(c), make_perception(c)
        assert isinstance(a, ServedPerception) and a is not c and a is not b
        a.adapt(_support(1), key="office")  # "none" does not adapt, but the client keeps the key
        with pytest.raises(KeyError):
            b.select("office")


def test_a_server_closed_as_its_first_client_connects_does_not_hang():
    # close() once waited on a handshake that an accept thread, already told to stop, never made
    # (this loop hung within 300 rounds then); a daemon thread turns a hang into a failure.
    frame = (np.zeros((4, 4, 3), np.uint8), np.ones(360, np.float32))
    done = []

    def rounds():
        for _ in range(300):
            server = PerceptionServer("none")
            server.client().predict(*frame)
            server.close()
        done.append(True)

    t = threading.Thread(target=rounds, daemon=True)
    t.start()
    t.join(timeout=120)
    assert done, "PerceptionServer.close() hung"
