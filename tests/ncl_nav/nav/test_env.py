"""NCLIndoorNav-v0: registration, API checks, determinism, errors, episode bookkeeping."""

import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import ncl_nav  # noqa: F401  (registers the env)
from envs.config import ConfigError
from ncl_nav.nav.config import PRESETS, NavConfig, RewardWeights, make_config
from ncl_nav.nav.env import NCLIndoorNavEnv

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture
def env():
    e = gym.make("NCLIndoorNav-v0", config="fast")
    yield e
    e.close()


def test_make_without_prior_import():
    code = (
        "import gymnasium as gym; e = gym.make('ncl_nav:NCLIndoorNav-v0', config='fast'); e.reset(seed=0); print('ok')"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr


def test_gymnasium_and_sb3_env_checkers(env):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    check_env(env.unwrapped)
    with warnings.catch_warnings():
        # SB3 warns that a 30x40 mask is below its default CnnPolicy's 36x36 minimum; the
        # project's policies use their own small mask extractor, so the warning is moot.
        warnings.filterwarnings("ignore", message="The minimal resolution for an image")
        sb3_check_env(env.unwrapped)


def _rollout(seed, n=25):
    e = gym.make("NCLIndoorNav-v0", config="fast")
    obs, info = e.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [(obs, info)]
    for _ in range(n):
        step = e.step(rng.uniform(-1, 1, 2).astype(np.float32))
        out.append(step)
        if step[2] or step[3]:
            out.append(e.reset())
    e.close()
    return out


def _same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return a == b


def test_same_seed_same_everything():
    assert _same(_rollout(3), _rollout(3))
    assert not _same(_rollout(3, 2), _rollout(4, 2))


def test_observation_contents(env):
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert set(np.unique(obs["freespace"])) <= {0, 255} and obs["freespace"].mean() > 0
    assert 4.0 * 0.99 <= info["distance_to_goal"] <= 15.5 and info["domain"] in (
        "office",
        "classroom",
        "cafeteria",
        "corridor",
    )
    assert abs(np.hypot(obs["goal"][1], obs["goal"][2]) - 1) < 1e-5


def test_bad_actions_and_clipping(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0.0], np.float32))
    _, _, _, _, info = env.step(np.array([5.0, -7.0], np.float32))
    assert info["executed_action"].tolist() == [1.0, -1.0]


def test_reset_options_and_bad_arguments(env):
    _, info = env.reset(seed=0, options={"domain": "lab"})
    assert info["domain"] == "lab"
    with pytest.raises(KeyError, match="warehouse"):
        env.reset(options={"domain": "labb"})
    with pytest.raises(KeyError, match="domain"):
        env.reset(options={"room": 1})
    with pytest.raises(TypeError, match="perceptoin"):
        make_config("fast", perceptoin="oracle")
    with pytest.raises(KeyError, match="fast"):
        make_config("fastest")
    with pytest.raises(KeyError, match="oracle, none, ncl, vision, panet"):
        gym.make("NCLIndoorNav-v0", config="fast", perception="nlc")
    with pytest.raises(ValueError, match="scan_bins"):
        NavConfig(scan_bins=7)


def test_collision_is_reported_with_its_class_and_ends_the_episode():
    env = gym.make("NCLIndoorNav-v0", config="fast", shield="none")
    env.reset(seed=2)
    for _ in range(400):
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and info["collision"] and info["cost"] == 1.0
    assert info["collision_class"] in (
        "wall",
        "chair_leg",
        "chair_body",
        "table_leg",
        "table_top",
        "low_obstacle",
        "furniture",
        "person",
    )
    assert info["rewards"]["collision"] == 1.0 and reward < 0 and 0.0 <= info["spl"] <= 1.0
    env.close()


def test_shield_replaces_a_command_into_a_wall_and_reports_it():
    env = gym.make("NCLIndoorNav-v0", config="fast", shield="mask")
    env.reset(seed=2)
    seen = False
    for _ in range(200):
        *_, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        assert not info["collision"]
        if info["shield_intervened"]:
            seen = True
            assert info["proposed_action"].tolist() == [1.0, 0.0]
            assert info["executed_action"].tolist() != [1.0, 0.0] and info["rewards"]["shield"] == 1.0
        if terminated or truncated:
            break
    assert seen
    env.close()


def test_close_is_idempotent():
    e = gym.make("NCLIndoorNav-v0", config="fast")
    e.reset(seed=0)
    e.close()
    e.close()


def test_render_rgb_array():
    e = gym.make("NCLIndoorNav-v0", config="fast", render_mode="rgb_array")
    e.reset(seed=0)
    e.step(np.array([1.0, 0.0], np.float32))
    frame = e.render()
    assert frame.dtype == np.uint8 and frame.shape[0] == 240 and frame.shape[1] > 3 * 240 and frame.shape[2] == 3
    e.close()


def test_scripted_agent_reaches_goals_without_contact():
    from ncl_nav.nav.agents import ScriptedAgent

    env = gym.make("NCLIndoorNav-v0", config="fast", domains="all")
    agent = ScriptedAgent(env)
    for episode in range(3):
        obs, _ = env.reset(seed=episode)
        agent.reset()
        while True:
            obs, _, terminated, truncated, info = env.step(agent.act(obs))
            assert not info["collision"]
            if terminated or truncated:
                break
        assert info["is_success"] and info["spl"] > 0.8
    env.close()


def test_memory_stays_flat_over_building_rebuilds():
    def rss_mb():
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * 4096 / 2**20

    env = gym.make("NCLIndoorNav-v0", config="fast", episodes_per_building=1)  # a new client every reset
    env.reset(seed=0)
    for _ in range(10):
        env.reset()
    before = rss_mb()
    for _ in range(30):
        env.reset()
    env.close()
    assert rss_mb() - before < 8.0


def test_async_vector_env():
    envs = gym.make_vec("NCLIndoorNav-v0", num_envs=2, vectorization_mode="async", config="fast")
    obs, _ = envs.reset(seed=0)
    assert obs["freespace"].shape == (2, 1, 30, 40)
    for _ in range(3):
        obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert reward.shape == (2,)
    envs.close()


def test_progress_reward_tracks_geodesic_distance():
    env = gym.make("NCLIndoorNav-v0", config="fast", shield="none")
    _, info = env.reset(seed=5)
    start = info["distance_to_goal"]
    total = 0.0
    for _ in range(5):
        _, _, terminated, _, info = env.step(np.array([0.5, 0.0], np.float32))
        total += info["rewards"]["progress"]
        assert info["rewards"]["progress"] != 0.0  # smooth, not in 10 cm cell steps
        if terminated:
            break
    assert total == pytest.approx(start - info["distance_to_goal"], abs=1e-9)
    env.close()


def test_adapting_perception_gets_support_frames_once_per_domain():
    from ncl_nav.nav.perception import OraclePerception

    class Recording(OraclePerception):
        needs_support = True

        def __init__(self):
            self.calls, self.keys, self.selected = [], [], []

        def adapt(self, support, key=None):
            self.calls.append([(s.rgb.shape, s.mask.dtype, s.mask.max()) for s in support])
            self.keys.append(key)

        def select(self, key):
            self.selected.append(key)

    perception = Recording()
    env = gym.make(
        "NCLIndoorNav-v0", config="fast", perception=perception, support_shots=2, episodes_per_building=1, domains="lab"
    )
    for seed in range(3):
        env.reset(seed=seed)
    env.reset(options={"domain": "office"})
    env.reset(options={"domain": "lab"})
    env.close()
    assert len(perception.calls) == 2  # lab once, office once
    assert perception.keys == ["lab", "office"]
    # seeds 1 and 2 reuse the lab adaptation; after office, the final lab reset selects it again
    assert perception.selected == ["lab", "lab", "lab"]
    assert all(len(c) == 2 and c[0][0] == (60, 80, 3) and c[0][2] == 1 for c in perception.calls)


def test_a_domains_support_frames_do_not_depend_on_the_domains_met_before():
    from envs.domains import builtin_domain
    from envs.sensor_presets import lidar_preset
    from envs.specs import CameraConfig
    from ncl_nav.nav.perception import NoPerception
    from ncl_nav.nav.support import DomainAdapter, support_seed

    class Keep(NoPerception):
        needs_support = True

        def __init__(self):
            self.support = {}

        def adapt(self, support, key=None):
            self.support[key] = np.stack([s.rgb for s in support])

    office, lab = builtin_domain("office"), builtin_domain("lab")
    seen = []
    for order in ((office, lab), (lab, office)):
        p = Keep()
        adapter = DomainAdapter(p, 1, CameraConfig(width=32, height=24), lidar_preset("ideal"))
        for d in order:
            adapter.enter(d)
        seen.append(p.support)
    assert all(np.array_equal(seen[0][k], seen[1][k]) for k in ("office", "lab"))
    assert not np.array_equal(seen[0]["office"], seen[0]["lab"])
    assert support_seed("office") == support_seed("office") != support_seed("lab")


def test_record_video_wrapper(tmp_path):
    pytest.importorskip("moviepy")  # RecordVideo's own dependency; not part of ncl-nav's
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gym.make("NCLIndoorNav-v0", config="fast", render_mode="rgb_array"), str(tmp_path))
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(5):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:  # stepping on would raise ResetNeeded
            break
    env.close()
    assert list(tmp_path.glob("*.mp4"))


def _fast_env():
    # Workers unpickle this function by importing this module, whose top-level
    # `import ncl_nav` registers the env there too.
    return gym.make("NCLIndoorNav-v0", config="fast")


def test_sb3_subproc_vec_env():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = SubprocVecEnv([_fast_env, _fast_env])
    obs = venv.reset()
    obs, reward, done, info = venv.step(np.stack([venv.action_space.sample() for _ in range(2)]))
    venv.close()
    assert obs["freespace"].shape == (2, 1, 30, 40) and reward.shape == (2,) and "is_success" in info[0]


def test_config_resolves_domains_and_perception_once_and_maps_flat_keywords():
    from envs.domains import Domain
    from ncl_nav.nav.perception import PerceptionSpec

    c = make_config("fast", domains="novel", perception="none", shield="lidar", shield_horizon=2.0, resolution=(64, 48))
    assert all(isinstance(d, Domain) for d in c.domains)
    assert [d.name for d in c.domains] == ["lab", "lobby", "warehouse"]
    assert c.perception == PerceptionSpec("builtin", "none")
    assert (c.shield.mode, c.shield.horizon, c.camera.width, c.camera.height) == ("lidar", 2.0, 64, 48)
    assert c.resolution == (64, 48) and c.scan_bins == 90  # the rest of the preset stays
    assert make_config("fast", shield_margin=0.1, shield="none").shield.margin == 0.1  # any keyword order
    assert NavConfig(shield="lidar").shield.mode == "lidar"
    assert PRESETS["fast"].camera.width == 80 and PRESETS["paper"].shield.cells == (80, 60)


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"shield": "camera"}, "mask, lidar, none"),
        ({"scan_bins": 7}, "scan_bins = 7 .* 1, 2, 3, 4, 5, 6, 8"),
        ({"min_goal_distance": 9.0, "max_goal_distance": 5.0}, "min_goal_distance"),
        ({"episodes_per_building": 0}, "episodes_per_building = 0"),
        ({"mask_size": (0, 30)}, "mask_size"),
        ({"shield_horizon": -1.0}, "horizon = -1.0"),
        ({"reward": {"progres": 1.0}}, "progres"),
        ({"domains": "labb"}, "warehouse"),
    ],
)
def test_bad_config_values_are_one_line_config_errors(overrides, match):
    with pytest.raises(ConfigError, match=match) as err:
        make_config("fast", **overrides)
    assert "\n" not in str(err.value)


def test_nav_config_pickles_with_its_domains(tmp_path):
    import pickle

    path = tmp_path / "my_building.toml"
    path.write_text('name = "my_building"\nextends = "office"\n[furniture]\nmix = { chair = 1.0 }\n')
    config = make_config("fast", domains=f"{path},lab", perception="ncl", shield="lidar")
    back = pickle.loads(pickle.dumps(config))
    assert back == config and back.domains[0].furniture.mix == {"chair": 1.0}
    path.unlink()  # the resolved config no longer needs the file
    assert pickle.loads(pickle.dumps(back)).domains[0].name == "my_building"


def test_reset_with_a_domain_object_and_a_domain_file(tmp_path):
    from envs.domains import builtin_domain, domain_from_dict

    path = tmp_path / "my_building.toml"
    path.write_text('name = "my_building"\nextends = "office"\n')
    env = gym.make("NCLIndoorNav-v0", config="fast", domains="lab")
    _, info = env.reset(seed=0, options={"domain": builtin_domain("lobby")})
    assert info["domain"] == "lobby" and env.unwrapped.domain is builtin_domain("lobby")
    custom = domain_from_dict({"name": "atrium", "extends": "lobby"}, source="test")
    _, info = env.reset(seed=0, options={"domain": custom})
    assert info["domain"] == "atrium"
    _, info = env.reset(seed=0, options={"domain": str(path)})
    assert info["domain"] == "my_building" and env.unwrapped.domain.source == str(path)
    with pytest.raises(ConfigError, match="names 3 domains"):
        env.reset(options={"domain": "novel"})
    env.close()
    # A domain loaded from a file is then named by its name (the env's own domains come first).
    env = gym.make("NCLIndoorNav-v0", config="fast", domains=f"lab,{path}")
    _, info = env.reset(seed=0, options={"domain": "my_building"})
    assert info["domain"] == "my_building"
    env.close()


def test_task_is_public_and_tracks_the_episode(env):
    from envs.planning import field_at

    _, info = env.reset(seed=3)
    task = env.unwrapped.task
    c = env.unwrapped.config
    grid = task.grid
    assert task.free[grid.world_to_cell(*task.start)] and task.free[grid.world_to_cell(*task.goal)]
    assert c.min_goal_distance <= task.shortest <= c.max_goal_distance
    assert task.distance == info["distance_to_goal"] == field_at(task.field, grid, *task.position)
    for _ in range(10):
        obs, _, terminated, _, info = env.step(np.array([0.6, 0.2], np.float32))
        if terminated:
            break
    assert task.distance == info["distance_to_goal"] and task.path_length == info["path_length"] > 0
    assert len(task.trail) == 1 + 10 and task.trail[-1] == task.position
    wx, wy = task.waypoint
    assert np.hypot(wx - task.position[0], wy - task.position[1]) <= c.waypoint_lookahead * np.sqrt(2) + 0.1
    assert obs["goal"][0] == np.float32(min(task.distance, 100.0))


def test_scripted_agent_reads_only_the_public_task():
    from ncl_nav.nav.agents import ScriptedAgent

    env = gym.make("NCLIndoorNav-v0", config="fast", domains="office")
    env.reset(seed=1)
    base = env.unwrapped
    assert not any(hasattr(base, name) for name in ("_free", "_distance", "goal", "shortest"))
    agent = ScriptedAgent(env)
    agent.reset()
    assert agent.path[-1] == tuple(base.task.goal)
    for _ in range(300):
        _, _, terminated, truncated, info = env.step(agent.act())
        if terminated or truncated:
            break
    assert info["is_success"] and not info["collision"]
    env.close()


def test_sensor_presets_combine_with_explicit_sensors_in_any_order():
    from envs.camera_effects import IDEAL
    from envs.sensor_presets import lidar_preset

    for kw in ({"sensors": "ideal", "lidar": "tim571"}, {"lidar": "tim571", "sensors": "ideal"}):
        c = make_config("fast", **kw)
        assert c.lidar == lidar_preset("tim571") and c.camera.imaging == IDEAL and c.camera.width == 80
    c = make_config("fast", sensors="ideal", resolution=(64, 48))
    assert (c.camera.width, c.camera.imaging, c.lidar) == (64, IDEAL, lidar_preset("ideal"))
    assert make_config().lidar == lidar_preset("rplidar-a1")  # realistic by default


def test_the_shield_and_the_scan_observation_use_the_calibrated_lidar_mount():
    from envs.domains import domain_from_dict

    skewed = domain_from_dict({"extends": "lab", "name": "lab-skewed", "lidar": {"yaw_offset_deg": [15.0, 15.0]}})
    for calibration, expected in (("calibrated", 15.0), ("nominal", 0.0)):
        env = gym.make("NCLIndoorNav-v0", config="fast", domains=(skewed,), lidar_calibration=calibration)
        obs, _ = env.reset(seed=0)
        base = env.unwrapped
        assert np.degrees(base.world.lidar.yaw_offset) == pytest.approx(15.0)
        assert np.degrees(base.shield.mount_yaw) == pytest.approx(expected)
        frame = base._shown[0]
        raw = frame.scan.reshape(base.config.scan_bins, -1).min(axis=1) / base.config.lidar.max_range
        assert np.array_equal(obs["scan"], np.clip(raw, 0, 1)) == (calibration == "nominal")
        env.close()
    with pytest.raises(ConfigError, match="lidar_calibration"):
        gym.make("NCLIndoorNav-v0", config="fast", lidar_calibration="guess")


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"success_radius": float("nan")}, "success_radius = nan must be a finite number"),
        ({"shield_horizon": float("nan")}, "horizon = nan must be a finite number"),
        ({"shield_margin": float("inf")}, "margin = inf must be a finite number"),
        ({"episodes_per_building": 2.5}, "episodes_per_building = 2.5 must be an integer"),
        ({"include_rgb": 1}, "include_rgb = 1 must be true or false"),
        ({"min_goal_distance": "4"}, "min_goal_distance = '4' must be a number"),
        ({"resolution": (80, 60, 70)}, r"resolution = \(80, 60, 70\) must be \(width, height\)"),
        ({"mask_size": (0, 0)}, "mask_size"),
        ({"mask_size": (40.5, 30)}, r"mask_size\[0\] = 40.5 must be an integer"),
        ({"scan_bins": 0}, "scan_bins = 0 must be at least 1"),
        ({"config": 5}, "config = 5 must be a preset name"),
        ({"domains": None}, "domains = None must be a domain spec"),
        ({"domains": ["lab", 3]}, "domain 3 in"),
        ({"reward": {"success": float("nan")}}, "reward.success = nan must be a finite number"),
    ],
)
def test_bad_numbers_types_and_specs_fail_at_make(overrides, match):
    with pytest.raises(ConfigError, match=match) as err:
        gym.make("NCLIndoorNav-v0", **{"config": "fast", **overrides})
    assert "\n" not in str(err.value)


def test_reward_weights_are_finite_numbers():
    with pytest.raises(ConfigError, match="time = inf must be a finite number"):
        RewardWeights(time=float("inf"))


@pytest.mark.parametrize(
    "options, match",
    [
        ("garbage", "reset options = 'garbage' must be a dict with keys from: domain, episode"),
        ({"domain": None}, "reset option domain = None must be a domain name"),
        ({"domain": 5}, "reset option domain = 5 must be a domain name"),
    ],
)
def test_bad_reset_options_change_nothing(options, match):
    env = NCLIndoorNavEnv(config="fast")
    obs, _ = env.reset(seed=0)
    state = env.np_random.bit_generator.state
    with pytest.raises(ConfigError, match=match):
        env.reset(seed=1, options=options)
    assert env.np_random.bit_generator.state == state  # not even the generator was reseeded
    env.step(np.zeros(2, np.float32))  # the episode goes on
    env.close()


@pytest.mark.parametrize("action", [np.array([0.5 + 1j, 0.0]), ["a", "b"], None, [object(), 0.0]])
def test_complex_and_non_numeric_actions_are_errors(env, action):
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning: an error, before any cast
        with pytest.raises(ValueError, match="must be 2 real numbers"):
            env.unwrapped.step(action)


def test_step_needs_a_reset_first_after_close_and_after_termination():
    from gymnasium.error import ResetNeeded

    env = NCLIndoorNavEnv(config="fast", success_radius=50.0, max_goal_distance=20.0)  # success at once
    with pytest.raises(ResetNeeded, match="before the first reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert terminated and info["is_success"]
    with pytest.raises(ResetNeeded, match=r"after the episode ended \(terminated\): call reset\(\) before step\(\)"):
        env.step(np.zeros(2, np.float32))  # was: -0.01 a step, for ever
    env.reset()
    env.step(np.zeros(2, np.float32))
    env.close()
    with pytest.raises(ResetNeeded, match="after close"):
        env.step(np.zeros(2, np.float32))
    assert env.render() is None
    env.reset(seed=1)  # a closed env opens again on reset
    env.step(np.zeros(2, np.float32))
    env.close()


def _copiers():
    import copy
    import pickle

    import cloudpickle

    return {
        "deepcopy": copy.deepcopy,
        "copy": copy.copy,
        "pickle": pickle.dumps,
        "cloudpickle": cloudpickle.dumps,
    }


@pytest.mark.parametrize("how", ["deepcopy", "copy", "pickle", "cloudpickle"])
def test_an_env_and_its_world_refuse_to_be_copied_and_the_original_goes_on(how):
    copier = _copiers()[how]
    env = gym.make("NCLIndoorNav-v0", config="fast")
    with pytest.raises(TypeError, match=r"cannot be copied or pickled.*gym\.make\('NCLIndoorNav-v0', config="):
        copier(env.unwrapped)  # before the first reset too
    env.reset(seed=0)
    pose = env.unwrapped.world.robot.state()
    # The wrappers gym.make adds, and the env itself (a wrapper's shallow copy holds the same env, not a copy).
    for target in (env.unwrapped,) if how == "copy" else (env, env.unwrapped):
        with pytest.raises(TypeError, match="NCLIndoorNavEnv cannot be copied or pickled"):
            copier(target)
    with pytest.raises(TypeError, match="a World cannot be copied or pickled"):
        copier(env.unwrapped.world)
    assert env.unwrapped.world.robot.state() == pose
    env.step(np.array([0.5, 0.0], np.float32))  # the original still has its simulator
    env.close()


def test_an_env_is_remade_from_its_config_and_seed_and_a_factory_travels():
    import cloudpickle

    original = gym.make("NCLIndoorNav-v0", config="fast", shield="lidar")
    config = original.unwrapped.config
    factory = cloudpickle.loads(cloudpickle.dumps(lambda: gym.make("NCLIndoorNav-v0", config=config)))
    remade = factory()
    runs = []
    for env in (original, remade):
        out = [env.reset(seed=4)]
        out += [env.step(np.array([0.6, -0.2], np.float32)) for _ in range(3)]
        env.close()
        runs.append(out)
    assert _same(*runs)
