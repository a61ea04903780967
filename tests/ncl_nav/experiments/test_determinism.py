"""The same-machine half of the determinism contract (docs/determinism.md): the same commit, seed
and machine give the same episodes and report, byte for byte (timing and provenance aside), in one
process and in another."""

from __future__ import annotations

import json
import subprocess
import sys

from ncl_nav.experiments.safety import EvaluateConfig, evaluate
from ncl_nav.experiments.store import without_timing

# A learned perception (adaptation + forward passes), two short episodes in two novel domains.
ARGS = {"perception": "ncl", "episodes": 2, "domains": "novel", "seed": 3, "threads": 1, "max_steps": 40}


def report_bytes(path) -> str:
    return json.dumps(without_timing(json.loads(path.read_text())), sort_keys=True)


def test_same_seed_evaluate_gives_identical_json_in_one_process_and_in_another(tmp_path):
    a, b, c = (tmp_path / f"{x}.json" for x in "abc")
    evaluate(EvaluateConfig(**ARGS, out=str(a)))
    evaluate(EvaluateConfig(**ARGS, out=str(b)))
    flags = [f"--{k.replace('_', '-')}={v}" for k, v in ARGS.items()]
    subprocess.run([sys.executable, "-m", "ncl_nav.cli", "evaluate", *flags, "--out", str(c)], check=True)
    first = report_bytes(a)
    assert json.loads(first)["episodes"] and all(e["steps"] > 0 for e in json.loads(first)["episodes"])
    assert report_bytes(b) == first
    assert report_bytes(c) == first


def test_a_different_seed_gives_a_different_report(tmp_path):
    """The comparison above can fail: another seed is another pair of episodes."""
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    evaluate(EvaluateConfig(**{**ARGS, "episodes": 1, "max_steps": 10}, out=str(a)))
    evaluate(EvaluateConfig(**{**ARGS, "episodes": 1, "max_steps": 10, "seed": 4}, out=str(b)))
    assert report_bytes(a) != report_bytes(b)
