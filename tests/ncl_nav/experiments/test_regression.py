"""Fixed-seed regression: the closed-loop half of the determinism contract (docs/determinism.md).

The shipped policy drives three novel-building episodes on the ``ideal`` sensors (the ones it was
trained on) behind oracle and NCL masks and the mask shield, one torch thread
(``tests/data/regression.json`` holds the setup). A closed-loop episode is chaotic: torch's and
oneDNN's CPU kernels pick their vector width from the processor, a last-bit difference in one
action or mask pixel moves the robot by a micrometre, and a hundred steps later it is another
trajectory (NCL's lobby episode: 211 steps with oneDNN's AVX-512 or SSE4.1 kernels, 218 with its
AVX2 ones). So:

* the exact episodes are pinned per CPU kind (:func:`~ncl_nav.experiments.provenance.cpu_kind`: the
  processor model, torch's capability and ``ONEDNN_MAX_CPU_ISA``), recorded by
  ``benchmarks/record_regression.py``, and checked only on a kind that was recorded — there any
  change to a step of the env, the shield, the perception or the policy shows;
* everywhere, the aggregates of the three episodes must hold every recorded kind's within their
  95 % intervals.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from ncl_nav.experiments.provenance import cpu_kind
from ncl_nav.experiments.safety import evaluate_policy
from ncl_nav.experiments.stats import mean_interval, wilson

FIXTURE = json.loads((Path(__file__).resolve().parents[2] / "data" / "regression.json").read_text())
PERCEPTIONS = sorted(FIXTURE["kinds"][0]["episodes"])


@pytest.fixture(scope="module", params=PERCEPTIONS)
def run(request):
    threads = torch.get_num_threads()
    try:
        result = evaluate_policy(perception=request.param, **FIXTURE["setup"])
    finally:
        torch.set_num_threads(threads)
    return request.param, [{k: ep[k] for k in FIXTURE["fields"]} for ep in result["episodes"]]


def recorded_here() -> dict | None:
    kind = cpu_kind()
    return next((k for k in FIXTURE["kinds"] if k["cpu"] == kind), None)


def test_episodes_are_unchanged_on_a_recorded_cpu_kind(run):
    perception, got = run
    entry = recorded_here()
    if entry is None:
        pytest.skip(f"no episodes recorded for CPU kind {cpu_kind()} (benchmarks/record_regression.py adds it)")
    for g, want in zip(got, entry["episodes"][perception], strict=True):
        for key, value in want.items():
            assert g[key] == value, f"{perception} episode {want['seed']}: {key} {g[key]!r} != {value!r}"


def aggregates(episodes: list[dict]) -> dict:
    return {
        "success": sum(e["success"] for e in episodes),
        "collision": sum(e["collision"] for e in episodes),
        "spl": [e["spl"] for e in episodes],
        "path_length": [e["path_length"] for e in episodes],
    }


def within(value: float, interval: tuple[float, float], slack: float = 0.0) -> bool:
    lo, hi = interval
    return lo - slack <= value <= hi + slack


def test_aggregates_agree_with_every_recorded_kind_within_their_intervals(run):
    perception, got = run
    n, here = len(got), aggregates(got)
    for entry in FIXTURE["kinds"]:
        want = aggregates(entry["episodes"][perception])
        where = f"{perception} against {entry['cpu']}"
        for key in ("success", "collision"):
            assert within(want[key] / n, wilson(here[key], n)), f"{where}: {key} {here[key]}/{n} vs {want[key]}/{n}"
        for key, slack in (("spl", 0.02), ("path_length", 0.05)):  # a zero-width interval: the drift measured
            _, lo, hi = mean_interval(here[key])
            mean = sum(want[key]) / n
            assert within(mean, (lo, hi), slack), f"{where}: mean {key} {mean:.3f} outside [{lo:.3f}, {hi:.3f}]"


def test_the_aggregate_check_can_fail():
    """Three collisions where one was recorded, or all goals missed, fall outside the intervals."""
    assert not within(1 / 3, wilson(3, 3))
    assert not within(2 / 3, wilson(0, 3))
    _, lo, hi = mean_interval([5.0, 5.1, 5.05])
    assert not within(8.0, (lo, hi), 0.05) and not math.isnan(lo)
