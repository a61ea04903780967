"""``ncl-nav fss tables`` end to end at toy scale: every table pretrained on demand, evaluated,
written as Markdown + JSON beside the paper's numbers (a few seconds on the tiny dataset)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from ncl_nav.cli import main

REPO = Path(__file__).resolve().parents[3]
TOY = [
    "--workers",  # in process: a pool's start-up would dominate these toy sweeps (the pool and Ray
    "1",  # paths have their own tests in tests/ncl_nav/experiments/test_execution.py)
    "--steps",
    "2",
    "--batch",
    "2",
    "--seeds",
    "2",
    "--episodes",
    "1",
    "--queries",
    "2",
    "--epochs",
    "1",
    "--min-gap",
    "2",
    "--threads",
    "1",
    "--quiet",
]


@pytest.fixture(scope="module")
def tables_run(tiny_dataset, tmp_path_factory):
    root, _ = tiny_dataset
    tmp = tmp_path_factory.mktemp("tables")
    wdir, out = tmp / "w", tmp / "out"
    cmd = [
        sys.executable,
        "-m",
        "ncl_nav.cli",
        "fss",
        "tables",
        "--table",
        "all",
        "--data",
        str(root),
        "--base-data",
        str(root),
        "--weights-dir",
        str(wdir),
        "--out",
        str(out),
        "--shots",
        "1,2",
        "--figure",
        str(out / "fig5.png"),
        "--figure-rows",
        "2",
        "--json",
        *TOY,
    ]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return root, wdir, out, json.loads(proc.stdout.strip().splitlines()[-1])


def test_every_table_is_written_with_ours_beside_the_papers(tables_run):
    _, wdir, out, summary = tables_run
    names = ("main", "depth", "contrastive", "pooling", "misregistration", "cross")
    assert summary["command"] == "fss tables" and set(summary["tables"]) == set(names)
    reports = {}
    for t in names:
        md = (out / f"{t}.md").read_text()
        reports[t] = json.loads((out / f"{t}.json").read_text())
        assert md.startswith("### ") and "ours 1-shot mIoU" in md and "Trainable / Total" in md
        assert "Evaluation wall time" in md and reports[t]["protocol"]["eval_seconds"] >= 0
        assert reports[t]["protocol"]["threads"] == 1
    main_rep = reports["main"]
    assert [r["method"] for r in main_rep["rows"]] == [
        "panet",
        "cwt",
        "bam",
        "ncl",
        "panet@dformer",
        "cwt@dformer",
        "bam@dformer",
        "ncl@dformer",
    ]
    for r in main_rep["rows"]:
        assert set(r["results"]["same"]) == {"1", "2"}
        row = r["results"]["same"]["1"]
        assert 0 <= row["miou"] <= 100 and len(row["per_seed_miou"]) == 2
        assert 0 < row["trainable_params"] < row["total_params"]
        assert r["paper"]["same_backbone"] and r["weights"]["source"] == "pretrain"
    assert main_rep["rows"][-1]["paper"]["numbers"]["1"][2] == 88.95
    md = (out / "main.md").read_text()
    assert "| CMX | panet | PANet |" in md and "| DFormer | ncl@dformer | NCL (ours) |" in md
    assert "76.45 / 53.16 / **64.8**" in md and "4.4M / 29.6M" in md and "paper 1-shot F / O / mIoU" in md
    depth = reports["depth"]
    assert [r["method"] for r in depth["rows"]] == [
        "ncl_-h-w@dformer",
        "ncl_-h+w@dformer",
        "ncl_+h-w@dformer",
        "ncl@dformer",
    ]
    assert [r["paper"]["numbers"]["1"][2] for r in depth["rows"]] == [77.47, 80.03, 83.53, 88.95]
    assert reports["contrastive"]["rows"][0]["paper"]["numbers"]["1"][2] == 80.66
    misreg, cross = reports["misregistration"], reports["cross"]
    assert misreg["settings"] == [0.0, 5.0, 10.0, 20.0] and cross["settings"] == ["same", "cross", "cross-domain"]
    assert "ours 1-shot mIoU, 20°" in (out / "misregistration.md").read_text()
    assert "other domain" in (out / "cross.md").read_text()
    # one evaluation of ncl@dformer, shared by every table that shows it
    ncl = main_rep["rows"][-1]["results"]["same"]["1"]["per_seed_miou"]
    for t, key in (
        ("depth", "same"),
        ("contrastive", "same"),
        ("pooling", "same"),
        ("misregistration", "0.0"),
        ("cross", "same"),
    ):
        row = next(r for r in reports[t]["rows"] if r["method"] == "ncl@dformer")
        assert row["results"][key]["1"]["per_seed_miou"] == ncl, t
    # vision: no fusion, one row; pretrained weights have provenance
    assert [r["method"] for r in cross["rows"]][-1] == "vision"
    files = {p.name for p in wdir.glob("*.safetensors")}
    assert len(files) == 15 and "vision_p2p.safetensors" in files and "ncl_p2p@dformer.safetensors" in files
    prov = json.loads((wdir / "ncl_-h-w@dformer.json").read_text())
    assert prov["pretrain"]["steps"] == 2 and prov["model"]["fusion"] == "dformer" and not prov["model"]["vertical"]
    fig = summary["figure"]
    assert (out / "fig5.png").is_file() and len(fig["frames"]) == 2
    cols = fig["frames"][0]["columns"]  # (the JSON summary sorts keys: go by the column order)
    assert [cols[c]["method"] for c in fig["columns"]] == ["vision_p2p", "ncl_p2p", "ncl"]


def test_plan_reuses_the_weights_and_figure_reads_them(tables_run, tmp_path, capsys):
    root, wdir, _, _ = tables_run
    assert (
        main(
            [
                "fss",
                "tables",
                "--plan",
                "--data",
                str(root),
                "--base-data",
                str(root),
                "--weights-dir",
                str(wdir),
                "--json",
                *TOY,
            ]
        )
        == 0
    )
    plan = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert plan["to_pretrain"] == [] and {p["source"] for p in plan["weights"].values()} == {"weights-dir"}
    assert plan["tables"]["contrastive"] == ["ncl_p2p@dformer", "ncl@dformer"]
    out = tmp_path / "f.png"
    assert (
        main(
            [
                "fss",
                "figure",
                "--layout",
                "fig5",
                "--methods",
                "vision_p2p,ncl_p2p@dformer,ncl@dformer",
                "--weights",
                str(wdir),
                "--data",
                str(root),
                "--rows",
                "1",
                "--out",
                str(out),
                "--threads",
                "1",
                "--quiet",
            ]
        )
        == 0
    )
    assert out.is_file()
    # --fusion cmx puts every table on CMX
    assert (
        main(
            [
                "fss",
                "tables",
                "--plan",
                "--table",
                "depth",
                "--fusion",
                "cmx",
                "--data",
                str(root),
                "--weights-dir",
                str(wdir),
                "--no-shipped",
                "--json",
                *TOY,
            ]
        )
        == 0
    )
    plan = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert plan["tables"]["depth"] == ["ncl_-h-w", "ncl_-h+w", "ncl_+h-w", "ncl"]
    assert plan["to_pretrain"] == ["ncl_-h-w", "ncl_-h+w", "ncl_+h-w"]  # ncl (CMX) was trained for main


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--table", "nope"], "valid: all, main"),
        (["--table", "depth", "--steps", "3"], "pretrained differently"),
        (["--table", "misregistration", "--yaw-offsets", "200"], "yaw_offset_deg"),
        (["--shots", "0"], "--shots"),
    ],
)
def test_bad_table_arguments_exit_2(tables_run, extra, message, capsys):
    root, wdir, _, _ = tables_run
    args = ["fss", "tables", "--data", str(root), "--base-data", str(root), "--weights-dir", str(wdir), *TOY, *extra]
    assert main(args) == 2
    assert message in capsys.readouterr().err


def test_fig5_layout_needs_three_methods(capsys):
    assert main(["fss", "figure", "--layout", "fig5", "--methods", "ncl,vision"]) == 2
    assert "three" in capsys.readouterr().err


def test_orderings_reads_the_reports_and_pairs_the_seeds(tables_run, tmp_path, capsys):
    _, _, out, _ = tables_run
    md = tmp_path / "orderings.md"
    main(["fss", "orderings", str(out), "--out", str(md), "--json"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    claims = summary["claims"]
    main_claims = [c for c in claims if c["table"] == "main"]
    # 2 fusions x 2 shot counts x (NCL>BAM, BAM>CWT, CWT>PANet)
    assert len(main_claims) == 12 and {c["fusion"] for c in main_claims} == {"CMX", "DFormer"}
    assert {c["claim"] for c in main_claims} == {"NCL > BAM", "BAM > CWT", "CWT > PANet"}
    assert sum(c["table"] == "depth" for c in claims) == 5
    assert any(c["claim"] == "n2p lifts obstacle IoU more than freespace IoU" for c in claims)
    reports = {t: json.loads((out / f"{t}.json").read_text()) for t in ("main",)}
    ncl, bam = (
        next(r for r in reports["main"]["rows"] if r["method"] == m)["results"]["same"]["1"] for m in ("ncl", "bam")
    )
    first = next(c for c in main_claims if c["claim"] == "NCL > BAM" and c["fusion"] == "CMX" and c["shots"] == 1)
    assert first["diff"] == pytest.approx(ncl["miou"] - bam["miou"])
    assert first["wins"] == sum(a > b for a, b in zip(ncl["per_seed_miou"], bam["per_seed_miou"]))
    assert md.read_text().startswith("| Table | Fusion |") and summary["total"] == len(claims)


def test_orderings_of_a_directory_without_reports_is_an_error(tmp_path, capsys):
    assert main(["fss", "orderings", str(tmp_path)]) == 2
    assert "no fss tables report" in capsys.readouterr().err


def test_a_rerun_reuses_every_stored_row(tables_run, capsys):
    root, wdir, out, _ = tables_run
    stored = sorted((out / ".rows").glob("*.json"))
    assert stored, "every evaluated row is stored"
    before = json.loads((out / "main.json").read_text())["rows"]
    args = ["fss", "tables", "--table", "main", "--data", str(root), "--base-data", str(root)]
    args += ["--weights-dir", str(wdir), "--out", str(out), "--shots", "1,2", *[a for a in TOY if a != "--quiet"]]
    assert main(args) == 0
    text = capsys.readouterr()
    assert "evaluating" not in text.out + text.err
    after = json.loads((out / "main.json").read_text())["rows"]
    assert [r["results"] for r in after] == [r["results"] for r in before]  # the weights now load, not pretrain
    assert sorted((out / ".rows").glob("*.json")) == stored


def test_methods_splits_a_table_between_processes_and_it_is_written_once_complete(tables_run, tmp_path, capsys):
    root, wdir, _, _ = tables_run
    out = tmp_path / "split"
    base = ["fss", "tables", "--table", "contrastive", "--data", str(root), "--base-data", str(root)]
    base += ["--weights-dir", str(wdir), "--out", str(out), *[a for a in TOY if a != "--quiet"]]
    assert main([*base, "--methods", "ncl"]) == 0  # one process: NCL's row only
    text = capsys.readouterr()
    assert "evaluating ncl@dformer" in text.err and "ncl_p2p" not in text.err.split("not written")[0]
    assert "contrastive: not written" in text.err and not (out / "contrastive.md").exists()
    assert main([*base, "--methods", "ncl_p2p"]) == 0  # the other: its row, then NCL's from the store
    text = capsys.readouterr()
    assert "evaluating ncl_p2p@dformer" in text.err and "evaluating ncl@dformer" not in text.err
    rows = json.loads((out / "contrastive.json").read_text())["rows"]
    assert [r["method"] for r in rows] == ["ncl_p2p@dformer", "ncl@dformer"]


def test_methods_that_name_no_row_are_a_one_line_error(tables_run, tmp_path, capsys):
    root, wdir, _, _ = tables_run
    args = ["fss", "tables", "--table", "contrastive", "--data", str(root), "--base-data", str(root)]
    args += ["--weights-dir", str(wdir), "--out", str(tmp_path), "--methods", "nlc", *TOY]
    assert main(args) == 2
    assert "--methods nlc names no row of these tables" in capsys.readouterr().err
