"""Record the fixed-seed regression episodes on this machine's CPU kind.

``tests/ncl_nav/experiments/test_regression.py`` drives three novel-building episodes with the
shipped policy behind oracle and NCL masks. A closed-loop episode is chaotic: a last-bit difference
in one action or mask pixel (torch's and oneDNN's kernels differ by processor) grows into another
trajectory. So the exact values are kept per CPU kind (:func:`ncl_nav.experiments.provenance.cpu_kind`)
and checked only on that kind; elsewhere the test checks the aggregates within their intervals.

    python benchmarks/record_regression.py                          # this machine's kind
    ONEDNN_MAX_CPU_ISA=AVX2 python benchmarks/record_regression.py  # this CPU with oneDNN capped at AVX2

Each run adds (or replaces) its kind's entry in ``tests/data/regression.json``.
"""

from __future__ import annotations

import datetime
import json
import sys
from pathlib import Path

FIXTURE = Path(__file__).resolve().parents[1] / "tests" / "data" / "regression.json"
#: What the test runs: the shipped policy, mask shield, three novel episodes from seed 0, the
#: ``ideal`` sensors (the ones the shipped policy was trained on), one torch thread.
SETUP = {
    "policy": None,
    "shield": "mask",
    "episodes": 3,
    "domains": "novel",
    "seed": 0,
    "threads": 1,
    "max_steps": 500,
    "sensors": "ideal",
}
PERCEPTIONS = ("oracle", "ncl")
#: The per-episode fields kept (and checked exactly on the recorded kind).
FIELDS = ("seed", "domain", "success", "collision", "collision_classes", "steps", "interventions", "path_length", "spl")


def run(perception: str, setup: dict) -> list[dict]:
    """The regression episodes of one perception under ``setup`` (the test calls the same)."""
    import torch

    from ncl_nav.experiments.safety import evaluate_policy

    threads = torch.get_num_threads()
    try:
        result = evaluate_policy(perception=perception, **setup)
    finally:
        torch.set_num_threads(threads)
    return [{k: ep[k] for k in FIELDS} for ep in result["episodes"]]


def main() -> int:
    """Run the regression episodes and store them under this CPU kind; returns the exit status."""
    from ncl_nav.experiments.provenance import cpu_kind, git_commit

    kind = cpu_kind()
    entry = {
        "cpu": kind,
        "commit": git_commit(),
        "date": datetime.date.today().isoformat(),
        "episodes": {p: run(p, SETUP) for p in PERCEPTIONS},
    }
    data = json.loads(FIXTURE.read_text()) if FIXTURE.exists() else {"kinds": []}
    data["setup"], data["fields"] = SETUP, list(FIELDS)
    data["command"] = "python benchmarks/record_regression.py (ONEDNN_MAX_CPU_ISA as in each kind)"
    data["kinds"] = [k for k in data["kinds"] if k["cpu"] != kind] + [entry]
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    FIXTURE.write_text(json.dumps(data, indent=1) + "\n")
    steps = {p: [e["steps"] for e in eps] for p, eps in entry["episodes"].items()}
    print(f"recorded {kind} in {FIXTURE}: steps {steps}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
