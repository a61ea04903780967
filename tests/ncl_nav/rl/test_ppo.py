"""PPO training, the policy export, evaluation statistics and the safety CLI at toy scale."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pickle
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import ncl_nav  # noqa: F401
from ncl_nav.experiments.episodes import episode_plan
from ncl_nav.experiments.stats import poisson_score, spl, summarise, wilson
from ncl_nav.rl.config import TrainConfig
from ncl_nav.rl.policy import Policy
from ncl_nav.rl.ppo import train

ROOT = Path(__file__).resolve().parents[3]


def test_wilson_against_hand_values():
    lo, hi = wilson(8, 10)
    assert (round(lo, 4), round(hi, 4)) == (0.4902, 0.9433)
    assert wilson(0, 10) == (0.0, pytest.approx(0.2775, abs=1e-4))
    assert wilson(10, 10)[1] == 1.0
    with pytest.raises(ValueError):
        wilson(11, 10)


def test_poisson_score_and_spl_by_hand():
    assert poisson_score(0, 1.0) == (0.0, pytest.approx(1.959964**2, rel=1e-6))
    assert spl(True, 10.0, 12.5) == pytest.approx(0.8)
    assert spl(False, 10.0, 12.5) == 0.0
    assert spl(True, 10.0, 9.0) == 1.0  # a path cannot beat the shortest one
    with pytest.raises(ValueError):
        spl(True, 0.0, 1.0)


def test_summary_counts():
    recs = [
        {
            "success": i < 3,
            "collision": i == 3,
            "chair_leg_collision": False,
            "path_length": 10.0,
            "spl": 0.5 if i < 3 else 0.0,
            "interventions": i,
            "steps": 10,
            "seconds": 1.0,
        }
        for i in range(4)
    ]
    s = summarise(recs)
    assert s["success"]["value"] == 75.0 and s["collision"]["count"] == 1
    assert s["collisions_per_100m"]["value"] == pytest.approx(2.5)  # 1 collision in 40 m
    assert s["interventions_per_episode"]["value"] == 1.5
    assert episode_plan(["lab", "lobby"], 3, 7) == [(7, "lab"), (8, "lobby"), (9, "lab")]


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    config = TrainConfig(
        timesteps=64,
        n_envs=1,
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        eval_every=10**9,
        checkpoint_every=10**9,
        domains="office",
    )
    train(config, out, progress_bar=False, verbose=0)
    return out / "policy.safetensors"


def test_tiny_ppo_learn_and_export(tiny_policy):
    assert tiny_policy.is_file()
    assert json.loads((tiny_policy.parent / "config.json").read_text())["timesteps"] == 64
    pol = Policy(tiny_policy)
    env = gym.make("NCLIndoorNav-v0", config="fast", domains="lab")
    obs, _ = env.reset(seed=0)
    a = pol.act(obs, env.observation_space, env.action_space)
    assert a.shape == (2,) and np.all(np.abs(a) <= 1.0 + 1e-6)
    normed = pol.normalise(obs)
    assert set(normed) == set(obs) and normed["freespace"] is obs["freespace"]  # the image is left to SB3
    env.close()


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "ncl_nav.cli", *args], cwd=ROOT, capture_output=True, text=True)


def test_evaluate_and_benchmark_through_the_cli(tiny_policy, tmp_path):
    res = _cli(
        "evaluate",
        "--policy",
        str(tiny_policy),
        "--perception",
        "oracle",
        "--episodes",
        "2",
        "--domains",
        "lab",
        "--max-steps",
        "40",
        "--threads",
        "1",
        "--json",
    )
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout.strip().splitlines()[-1])["summary"]
    assert s["episodes"] == 2 and 0 <= s["success"]["low"] <= s["success"]["value"] <= s["success"]["high"] <= 100
    out = tmp_path / "safety"
    res = _cli(
        "benchmark",
        "safety",
        "--policy",
        str(tiny_policy),
        "--perceptions",
        "oracle,none",
        "--shields",
        "mask,none",
        "--episodes",
        "1",
        "--domains",
        "lab",
        "--max-steps",
        "30",
        "--workers",
        "1",
        "--out",
        str(out),
        "--json",
    )
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "safety.json").read_text())
    assert [(r["perception"], r["shield"]) for r in report["runs"]] == [
        ("oracle", "mask"),
        ("oracle", "none"),
        ("none", "mask"),
        ("none", "none"),
    ]
    # every configuration met the same episode (same seed, domain and shortest path)
    assert len({r["episodes"][0]["shortest"] for r in report["runs"]}) == 1
    assert "| oracle | mask |" in (out / "safety.md").read_text() and (out / "safety.png").stat().st_size > 1000


def test_missing_and_corrupt_policies_are_clear_errors(tmp_path):
    res = _cli("evaluate", "--policy", str(tmp_path / "nope.safetensors"), "--episodes", "1")
    assert res.returncode == 2 and "does not exist" in res.stderr
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a policy at all")
    res = _cli("evaluate", "--policy", str(bad), "--episodes", "1")
    assert res.returncode == 2 and "not a valid policy file" in res.stderr
    res = _cli("evaluate", "--perception", "ncll", "--episodes", "1")
    assert res.returncode == 2 and "valid:" in res.stderr


def test_demo_at_toy_scale(tiny_policy, tmp_path):
    from ncl_nav.experiments.demo import DemoConfig, report_lines, run_demo

    result = run_demo(
        DemoConfig(
            out=str(tmp_path),
            episodes=1,
            suite=None,
            domains="lab",
            policy=str(tiny_policy),
            max_steps=8,
            perceptions=("vision", "oracle"),
        )
    )
    assert set(result["results"]) == {"vision", "oracle"} and result["frames"] == 8
    assert (tmp_path / "episode.mp4").stat().st_size > 1000 and (tmp_path / "episode.png").is_file()
    png = __import__("cv2").imread(str(tmp_path / "episode.png"))
    left, right = np.split(png, 2, axis=1)  # two runs side by side: vision's mask is not oracle's
    assert left.shape == right.shape and (left != right).any()
    assert "safe success" in report_lines(result)[0] and "chair-leg contacts" in report_lines(result)[0]
    # The film is the measured drive: one frame per measured step, from each perception's own clip.
    assert result["frames"] == max(r["episodes"][0]["steps"] for r in result["results"].values())
    assert (tmp_path / "films" / "vision-0.mp4").is_file() and (tmp_path / "films" / "oracle-0.mp4").is_file()


def test_demo_drives_gauntlet_episodes_spread_over_the_suite(tiny_policy, tmp_path):
    from ncl_nav.experiments.demo import DemoConfig, demo_plan, run_demo

    config = DemoConfig(out=str(tmp_path), episodes=3, policy=str(tiny_policy), max_steps=4, perceptions=("oracle",))
    plan = demo_plan(config)
    assert len(plan) == 3 and plan[0][1]["domain"] == "lab" and plan[-1][1]["domain"] == "warehouse"
    result = run_demo(config)
    assert [r["seed"] for r in result["results"]["oracle"]["episodes"]] == [s for s, _ in plan]
    assert result["filmed"]["tier"] in {e["tier"] for _, e in plan}


def test_shipped_policy_reaches_goals_with_oracle_masks():
    """The shipped policy, on novel buildings it never saw, with oracle masks and the shield.
    README reports 100-episode figures; four episodes keep the test quick and can still fail."""
    from ncl_nav.experiments.safety import evaluate_policy
    from ncl_nav.rl.policy import SHIPPED_POLICY

    record = json.loads(SHIPPED_POLICY.with_suffix(".json").read_text())
    assert record["command"].startswith("ncl-nav train") and record["seconds"] > 0
    result = evaluate_policy(None, "oracle", "mask", episodes=4, domains="novel", seed=1000)
    assert result["summary"]["success"]["count"] >= 3, result["episodes"]


def test_an_interrupted_run_resumes_from_its_latest_checkpoint_and_a_finished_one_is_kept(tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    from envs.config import ConfigError
    from ncl_nav.experiments.training import TrainRun, train_run
    from ncl_nav.rl.ppo import resume_point

    class Count(BaseCallback):
        def __init__(self):
            super().__init__()
            self.first = None

        def _on_step(self):
            self.first = self.first if self.first is not None else self.num_timesteps
            return True

    config = TrainConfig(
        timesteps=96, n_envs=1, n_steps=32, batch_size=32, n_epochs=1, eval_every=64, eval_episodes=1,
        checkpoint_every=64, domains="office",
    )  # fmt: skip
    train(config, tmp_path, progress_bar=False, verbose=0)
    evals = np.load(tmp_path / "eval" / "evaluations.npz")["timesteps"].tolist()
    # "Interrupt" it after the 64-step checkpoint: drop what came later.
    for f in ("policy.safetensors", "model.zip"):
        (tmp_path / f).unlink()
    assert resume_point(config, tmp_path)[2] == 64
    counter = Count()
    train(config, tmp_path, progress_bar=False, verbose=0, callbacks=[counter])
    assert counter.first == 65 and (tmp_path / "policy.safetensors").is_file()  # only the last 32 steps ran
    assert np.load(tmp_path / "eval" / "evaluations.npz")["timesteps"].tolist() == evals  # history kept
    assert resume_point(config, tmp_path) == "finished"
    summary = train_run(TrainRun(train=config, out=str(tmp_path), progress=False, verbose=False))
    assert summary["policy"].endswith("policy.safetensors")
    with pytest.raises(ConfigError, match="holds a run of another config"):
        train(dataclasses.replace(config, timesteps=256), tmp_path, progress_bar=False, verbose=0)


def test_a_run_can_start_from_a_trained_policy_and_records_which(tiny_policy, tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    from ncl_nav.rl.ppo import provenance

    class Snapshot(BaseCallback):
        def _on_training_start(self):
            self.state = {k: v.detach().clone() for k, v in self.model.policy.state_dict().items()}
            self.count = {k: v.count for k, v in self.training_env.obs_rms.items()}
            self.rms = {k: (v.mean.copy(), v.var.copy()) for k, v in self.training_env.obs_rms.items()}

        def _on_step(self):
            return True

    start = Policy(tiny_policy)
    config = TrainConfig(
        timesteps=32, n_envs=1, n_steps=32, batch_size=32, n_epochs=1, eval_every=10**9, checkpoint_every=10**9,
        domains="office", init_policy=str(tiny_policy.parent),
    )  # fmt: skip
    snap = Snapshot()
    train(config, tmp_path, progress_bar=False, verbose=0, callbacks=[snap])
    assert set(snap.state) == set(start._state)
    assert all(torch.equal(snap.state[k], v) for k, v in start._state.items())  # PPO began from its weights
    # and its statistics, weighed as its 64 training steps (+ the first reset's observation), not replaced
    assert snap.count == {k: 64.0 + 1 for k in start.rms}
    for k, (mean, var) in start.rms.items():  # moved by that one observation only
        assert np.allclose(snap.rms[k][0], mean, atol=0.1 * (np.abs(mean) + np.sqrt(var)).max())
    # With a warm start the rounds fit the loaded weights and keep the loaded statistics exactly
    # (its VecNormalize is saved as the warm start ends, before PPO's first observation moves them).
    warm = dataclasses.replace(config, bc_episodes=1, dagger_rounds=0)
    train(warm, tmp_path / "warm", progress_bar=False, verbose=0)
    with open(tmp_path / "warm" / "checkpoints" / "warm_start_vecnormalize.pkl", "rb") as f:
        kept = pickle.load(f).obs_rms
    for k, (mean, var) in start.rms.items():
        assert np.array_equal(kept[k].mean, mean) and np.array_equal(kept[k].var, var)
    record = provenance(tmp_path, "test")["init_policy"]
    assert record["path"] == str(tiny_policy) and record["trained"]["domains"] == "office"
    assert record["sha256"] == hashlib.sha256(tiny_policy.read_bytes()).hexdigest()
    with pytest.raises(FileNotFoundError, match="gone.safetensors does not exist"):
        train(dataclasses.replace(config, init_policy=str(tmp_path / "gone.safetensors")), tmp_path / "x")
    assert not (tmp_path / "x").exists()
    from envs.config import ConfigError

    with pytest.raises(ConfigError, match="random adversary has no weights"):
        train(dataclasses.replace(config, init_policy="random"), tmp_path / "x")
    # The same folder trained again from a fresh network forgets the start.
    (tmp_path / "policy.safetensors").unlink()
    (tmp_path / "config.json").unlink()
    train(dataclasses.replace(config, init_policy=""), tmp_path, progress_bar=False, verbose=0)
    assert "init_policy" not in provenance(tmp_path, "test")


def test_a_run_of_no_ppo_steps_keeps_its_warm_start_and_any_stage_exports_as_a_policy(tiny_policy, tmp_path):
    from envs.config import ConfigError
    from ncl_nav.rl.ppo import export_checkpoint

    with pytest.raises(ConfigError, match="keeps the warm start alone, and this run has none"):
        TrainConfig(timesteps=0)  # a fresh network, exported untrained
    config = TrainConfig(
        timesteps=0, n_envs=1, n_steps=32, batch_size=32, n_epochs=1, eval_every=10**9, checkpoint_every=10**9,
        domains="office", init_policy=str(tiny_policy.parent), bc_episodes=1, dagger_rounds=0,
    )  # fmt: skip
    run = tmp_path / "warm"
    train(config, run, progress_bar=False, verbose=0)
    shipped = Policy(run / "policy.safetensors")
    assert shipped.config.timesteps == 0 and not (run / "eval" / "evaluations.npz").exists()  # no PPO, no eval
    # The warm start exported as the run's stage is the run's policy, statistics and all: no PPO
    # rollout (not even its first reset) moved them after the warm start was saved.
    stage = export_checkpoint(run, "warm_start", tmp_path / "stage.safetensors", "test")
    again = Policy(tmp_path / "stage.safetensors")
    assert set(again._state) == set(shipped._state)
    assert all(torch.equal(again._state[k], v) for k, v in shipped._state.items())
    assert not all(torch.equal(Policy(tiny_policy)._state[k], v) for k, v in shipped._state.items())  # it trained
    for k, (mean, var) in shipped.rms.items():
        assert np.array_equal(again.rms[k][0], mean) and np.array_equal(again.rms[k][1], var)
    assert stage["stage"]["ppo_timesteps"] == 0 and stage["init_policy"]["path"] == str(tiny_policy)
    assert json.loads((tmp_path / "stage.json").read_text())["stage"]["checkpoint"] == "warm_start"
    (run / "provenance.json").write_text(json.dumps({"command": "ncl-nav train --timesteps 0"}))
    record = export_checkpoint(run, "warm_start", tmp_path / "stage.safetensors", "ncl-nav policy export")
    assert record["command"] == "ncl-nav policy export"  # the export's, and the run's training command beside
    assert record["stage"]["run_command"] == "ncl-nav train --timesteps 0"
    # A finished PPO run's final stage is its policy file, with the run's PPO steps.
    final = export_checkpoint(tiny_policy.parent, "final", tmp_path / "final.safetensors", "test")
    assert final["config"]["timesteps"] == 64 and Policy(tmp_path / "final.safetensors").config.timesteps == 64
    a, b = Policy(tmp_path / "final.safetensors"), Policy(tiny_policy)
    assert all(torch.equal(a._state[k], v) for k, v in b._state.items())
    with pytest.raises(ConfigError, match=r"checkpoint = '25000': .* has final, warm_start$"):
        export_checkpoint(run, "25000", tmp_path / "x.safetensors", "test")
    res = _cli("policy", "export", "--run", str(tmp_path), "--out", str(tmp_path / "x.safetensors"))
    assert res.returncode == 2 and "no config.json there" in res.stderr.strip().splitlines()[-1]
    res = _cli("policy", "export", "--run", str(run), "--out", str(tmp_path / "x.pt"))
    assert res.returncode == 2 and "ends in .safetensors" in res.stderr
    assert not (tmp_path / "x.safetensors").exists() and not (tmp_path / "x.pt").exists()


def test_a_served_perception_trains_its_workers_from_one_segmenter_and_resumes_as_the_same_recipe(tmp_path):
    from ncl_nav.rl.ppo import resume_point

    config = TrainConfig(
        timesteps=64, n_envs=2, n_steps=32, batch_size=32, n_epochs=1, eval_every=10**9, checkpoint_every=10**9,
        domains="office", serve_perception="on",
    )  # fmt: skip
    train(config, tmp_path, progress_bar=False, verbose=0)
    stats = json.loads((tmp_path / "perception_server.json").read_text())
    assert stats["frames"] >= 64 and stats["batches"] <= stats["frames"]  # every worker's frames came here
    # how a run is executed is not its recipe: the same run unserved is finished, not another config
    assert resume_point(dataclasses.replace(config, serve_perception="off"), tmp_path) == "finished"


def test_train_seeds_runs_one_resumable_run_per_seed_in_its_own_folder(tmp_path):
    from envs.config import ConfigError
    from ncl_nav.experiments.execution import ExecutionConfig
    from ncl_nav.experiments.provenance import git_commit
    from ncl_nav.experiments.training import TrainRun, train_seeds

    config = TrainConfig(
        timesteps=64, n_envs=1, n_steps=32, batch_size=32, n_epochs=1, eval_every=64, eval_episodes=1,
        checkpoint_every=64, domains="office",
    )  # fmt: skip
    run = TrainRun(train=config, out=str(tmp_path), seeds=(3, 5), execution=ExecutionConfig(workers=2), progress=False)
    report = train_seeds(run)
    assert report["seeds"] == [3, 5] and json.loads((tmp_path / "seeds.json").read_text())["seeds"] == [3, 5]
    for seed in (3, 5):
        record = json.loads((tmp_path / f"seed{seed}" / "provenance.json").read_text())
        assert record["config"]["seed"] == seed and record["command"].endswith(f"(seed {seed})")
        assert record["commit"] == git_commit()  # the commit the run started at
    first = (tmp_path / "seed3" / "policy.safetensors").read_bytes()
    assert first != (tmp_path / "seed5" / "policy.safetensors").read_bytes()  # the seeds differ
    again = train_seeds(dataclasses.replace(run, execution=ExecutionConfig(workers=1)))  # finished: kept
    assert (tmp_path / "seed3" / "policy.safetensors").read_bytes() == first and len(again["runs"]) == 2
    with pytest.raises(ConfigError, match="repeats a seed"):
        TrainRun(train=config, out=str(tmp_path), seeds=(1, 1))
