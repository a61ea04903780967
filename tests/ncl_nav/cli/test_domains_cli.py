"""``ncl-nav domains``: the listing (bare and ``list``), ``validate`` of a user's files and ``show``."""

from __future__ import annotations

import json

import cv2
import pytest

from envs.domains import GROUPS, domain_from_dict, resolve_domains
from ncl_nav.cli import main

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.parametrize("args", [["domains"], ["domains", "list"]])
def test_bare_domains_still_lists(capsys, args):
    assert main([*args, "--json"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in GROUPS["all"])
    assert _last_json(out)["groups"]["novel"] == list(GROUPS["novel"])


def test_validate_prints_one_line_per_file_and_exits_2_on_any_bad_one(tmp_path, capsys):
    good = tmp_path / "atrium.toml"
    good.write_text('name = "atrium"\nextends = "lobby"\n[layout]\nwidth = [14.0, 16.0]\n')
    typo = tmp_path / "typo.toml"
    typo.write_text('name = "t"\n[floor]\nmaterails = { tiles = 1.0 }\n')
    folder = tmp_path / "folder.toml"
    folder.mkdir()
    files = [good, typo, folder, tmp_path / "gone.json"]
    assert main(["domains", "validate", *map(str, files), "--seeds", "0,1", "--json"]) == 2
    captured = capsys.readouterr()
    lines = captured.out.strip().splitlines()
    assert len(lines) == len(files) + 2  # one per file, the JSON summary, then the JSON error
    assert lines[0].startswith(f"OK      {good}: atrium (hall, 14-16 x") and "seed 1:" in lines[0]
    assert lines[1].startswith("INVALID") and "unknown key 'floor.materails'" in lines[1]
    assert lines[2] == f"INVALID {folder} is a directory, not a domain file (a .toml or .json file)"
    assert lines[3] == f"INVALID domain file not found: {tmp_path / 'gone.json'}"
    summary = json.loads(lines[-2])
    assert "3 of 4 domain files are invalid" in json.loads(lines[-1])["error"]
    assert summary["invalid"] == 3 and [r["ok"] for r in summary["files"]] == [True, False, False, False]
    assert [b["seed"] for b in summary["files"][0]["buildings"]] == [0, 1]
    assert summary["files"][0]["buildings"][0]["objects"] > 0
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and "3 of 4 domain files are invalid" in err
    assert main(["domains", "validate", str(good)]) == 0
    assert main(["domains", "validate", str(good), "--seeds", "-1"]) == 2
    assert "--seeds -1" in capsys.readouterr().err


def test_validate_says_when_doors_cut_rooms_off(tmp_path, capsys):
    narrow = tmp_path / "narrow.toml"
    narrow.write_text('name = "narrow"\nextends = "office"\n[layout]\ndoor_width = [0.9, 1.0]\nopen_fraction = 0.0\n')
    assert main(["domains", "validate", str(narrow)]) == 0
    line = capsys.readouterr().out.strip()
    assert "reached (" in line and "doors or gaps under 1.11 m cut off the rest" in line


@pytest.mark.parametrize("spec", [*GROUPS["all"], "file"])
def test_show_prints_toml_that_reads_back_to_the_same_domain(tmp_path, capsys, spec):
    if spec == "file":
        path = tmp_path / "atrium.toml"
        path.write_text(
            'name = "atrium"\nextends = "lobby"\ndescription = "a \\"glass\\" hall"\n[lidar]\npreset = "tim571"\n'
        )
        spec = str(path)
    assert main(["domains", "show", spec]) == 0
    text = capsys.readouterr().out
    want = resolve_domains(spec)[0]
    again = domain_from_dict(tomllib.loads(text), source=want.source)
    assert again == want


def test_show_draws_a_plan_and_names_bad_input(tmp_path, capsys):
    png = tmp_path / "plan.png"
    assert main(["domains", "show", "lab", "--out", str(png), "--seed", "2", "--json"]) == 0
    summary = _last_json(capsys.readouterr().out)
    img = cv2.imread(str(png))
    assert summary["out"] == str(png) and img is not None and min(img.shape[:2]) > 100
    assert summary["domains"][0]["name"] == "lab"
    assert main(["domains", "show", "base", "--out", str(tmp_path / "b.png")]) == 2
    assert "--out draws one domain; 'base' names 4" in capsys.readouterr().err
    assert main(["domains", "show", "lab", "--out", str(tmp_path / "plan.jpg")]) == 2
    assert ".png" in capsys.readouterr().err
    assert main(["domains", "show", "offcie"]) == 2
    assert "unknown domain 'offcie'" in capsys.readouterr().err
