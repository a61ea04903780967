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


def test_a_reader_that_goes_away_is_not_an_error(tmp_path):
    """`ncl-nav ... | head`: a closed stdout ends the command quietly, with status 0."""
    import subprocess
    import sys

    script = tmp_path / "flood.py"
    script.write_text(
        "import argparse, sys\n"
        "import ncl_nav.cli as cli\n"
        "args = argparse.Namespace(json=False, func=lambda a: [print('x' * 100) for _ in range(100_000)])\n"
        "cli.build_parser = lambda: argparse.Namespace(parse_args=lambda argv: args)\n"
        "sys.exit(cli.main([]))\n"
    )
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.readline()
    proc.stdout.close()
    assert proc.wait(timeout=120) == 0
    assert proc.stderr.read() == b""


def test_a_broken_pipe_that_is_not_stdout_keeps_its_traceback(monkeypatch):
    """A worker's or subprocess's pipe breaking is a failure, not a reader that went away."""
    import argparse

    import pytest

    import ncl_nav.cli as cli

    def boom(args):
        raise BrokenPipeError(32, "Broken pipe (a worker's)")

    args = argparse.Namespace(json=False, func=boom)
    monkeypatch.setattr(cli, "build_parser", lambda: argparse.Namespace(parse_args=lambda argv: args))
    with pytest.raises(BrokenPipeError, match="a worker's"):
        cli.main([])
