"""Domain files and a researcher's own segmenter work everywhere domains and perceptions are
accepted: the env, ``evaluate``, ``benchmark safety``, ``demo`` and ``train``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

import ncl_nav  # noqa: F401
from ncl_nav.cli import main
from ncl_nav.nav.perception import make_perception, resolve_perception

ROOT = Path(__file__).resolve().parents[3]
HERE = Path(__file__).resolve().parent  # where tiny_segmenter.py lives
PLUGIN = "tiny_segmenter:LowerHalfFree"


@pytest.fixture(scope="module")
def building(tmp_path_factory) -> Path:
    """A domain no built-in knows by name: written as a user would, extending a built-in."""
    path = tmp_path_factory.mktemp("domains") / "my_building.toml"
    path.write_text(
        'name = "my_building"\nextends = "lab"\ndescription = "a user-written building"\n\n'
        "[layout]\nwidth = [12.0, 14.0]\ndepth = [9.0, 11.0]\n"
    )
    return path


def _last_json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_evaluate_runs_a_domain_file(building, capsys):
    assert (
        main(
            [
                "evaluate",
                "--domains",
                str(building),
                "--episodes",
                "2",
                "--perception",
                "oracle",
                "--max-steps",
                "40",
                "--threads",
                "1",
                "--json",
            ]
        )
        == 0
    )
    s = _last_json(capsys)
    assert s["summary"]["episodes"] == 2


def test_benchmark_safety_runs_a_domain_file_and_a_plugin(building, tmp_path, capsys):
    assert (
        main(
            [
                "benchmark",
                "safety",
                "--domains",
                str(building),
                "--episodes",
                "1",
                "--perceptions",
                f"oracle,{PLUGIN}",
                "--shields",
                "mask",
                "--workers",
                "1",
                "--max-steps",
                "20",
                "--out",
                str(tmp_path),
                "--json",
            ]
        )
        == 0
    )
    s = _last_json(capsys)
    assert [r["perception"] for r in s["summaries"]] == ["oracle", PLUGIN]
    report = json.loads((tmp_path / "safety.json").read_text())
    assert {e["domain"] for r in report["runs"] for e in r["episodes"]} == {"my_building"}


def test_demo_runs_a_domain_file(building, tmp_path, capsys):
    assert (
        main(
            [
                "demo",
                "--suite",
                "",
                "--domains",
                str(building),
                "--episodes",
                "1",
                "--perceptions",
                "oracle",
                "--max-steps",
                "5",
                "--out",
                str(tmp_path),
                "--json",
            ]
        )
        == 0
    )
    assert "oracle" in _last_json(capsys)["summaries"]


def test_train_runs_a_domain_file(building, tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--domains",
                str(building),
                "--perception",
                "oracle",
                "--timesteps",
                "64",
                "--n-envs",
                "1",
                "--n-steps",
                "32",
                "--batch-size",
                "32",
                "--n-epochs",
                "1",
                "--eval-every",
                "1000000",
                "--eval-episodes",
                "1",
                "--out",
                str(out),
                "--no-progress",
                "--json",
            ]
        )
        == 0
    )
    assert (out / "policy.safetensors").is_file()
    assert json.loads((out / "provenance.json").read_text())["config"]["domains"] == str(building)


def test_env_takes_a_plugin_by_import_path(building):
    env = gym.make("NCLIndoorNav-v0", config="fast", perception=PLUGIN, domains=str(building))
    try:
        obs, info = env.reset(seed=0)
        env.step(env.action_space.sample())
        plugin = env.unwrapped.perception
        assert type(plugin).__name__ == "LowerHalfFree" and plugin.adapted == ["my_building"] and plugin.calls == 2
        assert info["domain"] == "my_building"
    finally:
        env.close()


def test_bad_plugins_are_one_line_errors():
    with pytest.raises(KeyError, match="valid"):
        resolve_perception("ncll")
    with pytest.raises(ValueError, match="cannot import"):
        resolve_perception("no_such_module_xyz:Seg")
    with pytest.raises(ValueError, match="no attribute"):
        resolve_perception("tiny_segmenter:Missing")
    with pytest.raises(ValueError, match="not a"):
        make_perception("tiny_segmenter:not_a_perception")
    with pytest.raises(ValueError, match="no shipped weights"):
        resolve_perception("ncl@dformer")
    assert resolve_perception("ncl@cmx").target == "ncl"  # the method's own fusion is the shipped name


def test_plugin_through_the_console(building):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")])}
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "ncl_nav.cli",
            "evaluate",
            "--perception",
            PLUGIN,
            "--domains",
            str(building),
            "--episodes",
            "1",
            "--max-steps",
            "5",
            "--threads",
            "1",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
    )
    assert res.returncode == 0, res.stderr
    assert PLUGIN in res.stdout
    res = subprocess.run(
        [sys.executable, "-m", "ncl_nav.cli", "evaluate", "--perception", "nope:Seg"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
    )
    assert res.returncode == 2 and "cannot import" in res.stderr and "Traceback" not in res.stderr
