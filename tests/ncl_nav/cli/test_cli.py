"""The ncl-nav CLI: help, --json summaries, previews, and clear errors (exit 2)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from ncl_nav.cli import main

ROOT = Path(__file__).resolve().parents[3]


def _run(*args):
    return subprocess.run([sys.executable, "-m", "ncl_nav.cli", *args], cwd=ROOT, capture_output=True, text=True)


@pytest.mark.parametrize(
    "args", [["--help"], ["dataset", "--help"], ["dataset", "generate", "--help"], ["dataset", "preview", "--help"]]
)
def test_help(args):
    res = _run(*args)
    assert res.returncode == 0 and "usage: ncl-nav" in res.stdout


def test_generate_json_and_preview(tmp_path, capsys):
    out = tmp_path / "ds"
    rc = main(
        [
            "dataset",
            "generate",
            "--domains",
            "corridor",
            "--samples",
            "12",
            "--resolution",
            "48x36",
            "--samples-per-shard",
            "6",
            "--workers",
            "1",
            "--out",
            str(out),
            "--quiet",
            "--json",
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["samples"] == 12 and summary["shards"] == 2
    assert "corridor" in summary["stats"]["per_domain"]
    png = tmp_path / "p.png"
    assert main(["dataset", "preview", str(out), "--out", str(png), "--rows", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"] == 3
    assert png.stat().st_size > 1000
    assert main(["dataset", "info", str(out)]) == 0
    exact = tmp_path / "exact"
    assert (
        main(
            [
                "dataset",
                "generate",
                "--domains",
                "corridor",
                "--samples",
                "4",
                "--resolution",
                "32x24",
                "--sensors",
                "ideal",
                "--lidar",
                "tim571",
                "--out",
                str(exact),
                "--quiet",
                "--workers",
                "1",
            ]
        )
        == 0
    )
    from envs.shards import load_manifest

    config = load_manifest(exact)["config"]
    assert config["sensors"] == "custom" and config["lidar"]["fov_deg"] == 270.0  # ideal camera, a TiM571
    assert config["camera"]["imaging"]["supersample"] == 1


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--domains", "offcie"], "offcie"),
        (["--samples", "0"], "samples"),
        (["--resolution", "big"], "160x120"),
        (["--seed", "-1"], "seed"),
        (["--lidar", "rplidar-a3"], "rplidar-a1"),
        (["--sensors", "perfect"], "realistic"),
    ],
)
def test_generate_errors_are_one_line_exit_2(tmp_path, args, needle):
    res = _run("dataset", "generate", "--out", str(tmp_path / "x"), *args)
    assert res.returncode == 2
    assert needle in res.stderr and "Traceback" not in res.stderr


def test_malformed_domain_file_via_cli(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "b", "lighting": {"ambiant": 0.5}}))
    res = _run("dataset", "generate", "--domains", str(bad), "--out", str(tmp_path / "x"))
    assert res.returncode == 2 and "ambiant" in res.stderr


def test_preview_and_out_errors(tmp_path, tiny_dataset):
    root, _ = tiny_dataset
    res = _run("dataset", "preview", str(root), "--out", str(tmp_path / "p.jpgx"))
    assert res.returncode == 2 and ".png" in res.stderr and "Traceback" not in res.stderr
    afile = tmp_path / "file"
    afile.write_text("x")
    res = _run("dataset", "generate", "--out", str(afile), "--samples", "2")
    assert res.returncode == 2 and "is a file" in res.stderr


def test_env_render_writes_a_composite(tmp_path, capsys):
    out = tmp_path / "frame.png"
    assert (
        main(["env", "render", "--config", "fast", "--domains", "lab", "--steps", "5", "--out", str(out), "--json"])
        == 0
    )
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["domain"] == "lab" and out.stat().st_size > 1000
    assert main(["env", "render", "--shield", "bumper", "--out", str(tmp_path / "x.png")]) == 2


def test_verify_and_info_name_damaged_shards(tmp_path, tiny_dataset, capsys):
    import shutil

    root, _ = tiny_dataset
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    assert main(["dataset", "verify", str(copy), "--json"]) == 0
    out = capsys.readouterr().out
    assert "4 of 4 shards intact" in out and json.loads(out.strip().splitlines()[-1])["ok"] is True
    bad = copy / "shard-00002.npz"
    bad.write_bytes(bad.read_bytes()[:500])
    assert main(["dataset", "verify", str(copy)]) == 2
    captured = capsys.readouterr()
    assert "shard-00002.npz: unreadable" in captured.out
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and "1 of 4 shards" in err and "shard-00002.npz" in err
    assert main(["dataset", "info", str(copy), "--json"]) == 0  # info reports, verify fails
    out = capsys.readouterr().out
    assert "1 of 4 shards are damaged" in out and "shard-00002.npz: unreadable" in out
    assert list(json.loads(out.strip().splitlines()[-1])["bad_shards"]) == ["shard-00002.npz"]


def test_generate_resume_names_and_rebuilds_a_truncated_shard(tmp_path, capsys):
    out = tmp_path / "ds"
    args = ["dataset", "generate", "--domains", "lab", "--samples", "6", "--resolution", "32x24"]
    args += ["--samples-per-shard", "3", "--workers", "1", "--out", str(out), "--quiet"]
    assert main(args) == 0
    shard = out / "shard-00001.npz"
    whole = shard.read_bytes()
    shard.write_bytes(whole[: len(whole) // 2])
    capsys.readouterr()
    assert main([*args, "--json"]) == 0
    captured = capsys.readouterr()
    assert "shard-00001.npz: unreadable" in captured.err and "rebuilding it" in captured.err
    assert "Traceback" not in captured.err
    assert json.loads(captured.out.strip().splitlines()[-1])["rebuilt"].keys() == {"shard-00001.npz"}
    assert shard.read_bytes() == whole


@pytest.mark.parametrize("action", [["info"], ["verify"], ["preview", "--out", "p.png"]])
def test_a_dataset_directory_that_does_not_exist_is_named(tmp_path, capsys, action):
    missing = tmp_path / "nowhere"
    assert main(["dataset", action[0], str(missing), *action[1:], "--json"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and f"{missing}: the directory does not exist" in err
    assert "`ncl-nav dataset generate`" in err and "`ncl-nav bag import`" in err
    assert "manifest.json is missing" not in err
    assert json.loads(captured.out.strip().splitlines()[-1])["error"] == err.removeprefix("ncl-nav: error: ")


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda m: m.pop("stats"), "missing required key 'stats'"),
        (lambda m: m.update(shards={"shard-00000.npz": 15}), "shards must be a list, got an object"),
        (lambda m: m.update(total_samples="eight"), "total_samples = 'eight' must be a number"),
        (lambda m: m.update(total_samples=-5), "total_samples = -5 must be at least 1"),
    ],
)
def test_info_and_verify_refuse_a_bad_manifest_in_one_line(tmp_path, tiny_dataset, capsys, edit, needle):
    import shutil

    root, _ = tiny_dataset
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    edit(manifest)
    (copy / "manifest.json").write_text(json.dumps(manifest))
    for action in ("info", "verify"):
        assert main(["dataset", action, str(copy)]) == 2
        captured = capsys.readouterr()
        err = captured.err.strip()
        assert len(err.splitlines()) == 1 and needle in err and str(copy / "manifest.json") in err
        assert "intact" not in captured.out
