"""What every command prints: a --json summary is strict JSON, its last line."""

import argparse
import json

from ncl_nav.cli.output import emit


def test_json_summary_is_strict_json_with_null_for_undefined_figures(capsys, tmp_path):
    emit(argparse.Namespace(json=True), {"spl": float("nan"), "rate": float("inf"), "out": tmp_path}, ["a line"])
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "a line"
    summary = json.loads(out[-1], parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    assert summary == {"out": str(tmp_path), "rate": None, "spl": None}


def test_without_json_only_the_lines_are_printed(capsys):
    emit(argparse.Namespace(json=False), {"x": 1}, ["one", "two"])
    assert capsys.readouterr().out.splitlines() == ["one", "two"]
