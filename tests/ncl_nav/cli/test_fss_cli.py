"""``ncl-nav fss pretrain`` and ``fss eval`` end to end on a tiny dataset."""

from __future__ import annotations

import json

import pytest
import torch

from ncl_nav.cli import main


def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_pretrain_then_eval(tiny_dataset, tmp_path, capsys):
    root, _ = tiny_dataset
    wdir = tmp_path / "w"
    for method in ("ncl", "panet"):
        rc = main(
            [
                "fss",
                "pretrain",
                "--method",
                method,
                "--data",
                str(root),
                "--steps",
                "3",
                "--batch",
                "2",
                "--threads",
                "1",
                "--out",
                str(wdir),
                "--quiet",
                "--json",
            ]
        )
        assert rc == 0
        s = _last_json(capsys)
        assert s["method"] == method and 0 < s["trainable"] < s["total"]
        prov = json.loads((wdir / f"{method}.json").read_text())
        assert (
            prov["data"]["samples"] == 60 and prov["pretrain"]["steps"] == 3 and prov["params"]["total"] == s["total"]
        )
    out = tmp_path / "eval"
    rc = main(
        [
            "fss",
            "eval",
            "--methods",
            "ncl,panet",
            "--shots",
            "1,2",
            "--seeds",
            "2",
            "--data",
            str(root),
            "--weights",
            str(wdir),
            "--episodes",
            "1",
            "--queries",
            "4",
            "--epochs",
            "2",
            "--threads",
            "1",
            "--min-gap",
            "2",
            "--workers",
            "1",
            "--out",
            str(out),
            "--quiet",
            "--json",
        ]
    )
    assert rc == 0
    report = _last_json(capsys)
    row = report["results"]["ncl"]["1"]
    for key in (
        "freespace_iou",
        "obstacle_iou",
        "miou",
        "miou_std",
        "chair_leg_recall",
        "boundary_iou",
        "adapt_seconds",
        "infer_ms",
        "trainable_params",
        "total_params",
    ):
        assert key in row
    assert 0 <= row["miou"] <= 100 and len(row["per_seed_miou"]) == 2
    assert report["episodes_per_seed"] == 2  # one building in each of the two domains
    table = (out / "fss_eval.md").read_text()
    assert "1-shot mIoU" in table and "| CMX | panet |" in table and "Chair-leg recall" in table


def test_pretrain_several_methods_in_one_sweep_gives_the_weights_of_separate_runs(
    tiny_dataset, tmp_path, capsys, monkeypatch
):
    root, _ = tiny_dataset
    common = ["--data", str(root), "--steps", "2", "--batch", "2", "--quiet", "--json"]
    assert (
        main(["fss", "pretrain", "--method", "vision", "--threads", "1", "--out", str(tmp_path / "one"), *common]) == 0
    )
    capsys.readouterr()
    argv = ["fss", "pretrain", "--method", "vision,panet", "--workers", "2", "--out", str(tmp_path / "two"), *common]
    monkeypatch.setattr("sys.argv", ["ncl-nav", *argv])  # as the console script sees it
    assert main(argv) == 0
    report = _last_json(capsys)
    assert [r["method"] for r in report["runs"]] == ["vision", "panet"]
    assert (tmp_path / "two" / "panet.safetensors").is_file()
    prov = json.loads((tmp_path / "two" / "panet.json").read_text())
    assert prov["command"] == "ncl-nav " + " ".join(argv)  # the driver's command, not the worker's argv
    # A work item trains what a single run does. Not always to the bit: CPU kernels (oneDNN)
    # reduce in an order that can change from run to run, even in one process on one thread.
    from safetensors.torch import load_file

    one, two = (load_file(str(tmp_path / d / "vision.safetensors")) for d in ("one", "two"))
    assert one.keys() == two.keys()
    assert all(torch.allclose(one[k], two[k], rtol=1e-4, atol=1e-6) for k in one)


@pytest.mark.parametrize(
    "args, message",
    [
        (["fss", "eval", "--methods", "ncl,nope"], "valid: "),
        (["fss", "eval", "--shots", "0"], "--shots"),
        (["fss", "eval", "--shots", "one"], "comma-separated"),
        (["fss", "pretrain", "--method", "cwtt"], "valid: "),
        (["fss", "pretrain", "--method", "ncl,vision", "--out", "x.safetensors"], "give a directory"),
        (["fss", "eval", "--weights", "/nonexistent", "--data", "/nonexistent"], "does not exist"),
        (["fss", "eval", "--queries", "0"], "queries = 0"),
        (["fss", "eval", "--epochs", "-3"], "epochs = -3"),
        (["fss", "pretrain", "--batch", "0", "--data", "/nonexistent"], "batch = 0"),
        (["fss", "figure", "--rows", "0"], "--rows 0"),
        (["fss", "table", "/nonexistent.json"], "cannot read"),
    ],
)
def test_bad_arguments_exit_2(args, message, capsys):
    assert main(args) == 2
    assert message in capsys.readouterr().err
