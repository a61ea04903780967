"""Write or check the open-loop fixture (:mod:`ncl_nav.experiments.openloop`).

    python benchmarks/openloop_fixture.py --out tests/data/openloop
    ONEDNN_MAX_CPU_ISA=AVX2 python benchmarks/openloop_fixture.py --compare tests/data/openloop

``--out`` records the frames and observations and this machine's outputs (with its CPU kind and
the date) in ``expected.json``; ``--compare`` recomputes the outputs and prints how far they are
from the stored ones, and ``--record`` adds that comparison to ``expected.json``'s ``compared``
list (the figures docs/determinism.md quotes).
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

import numpy as np

from ncl_nav.experiments.openloop import agreement, compute_outputs, load_fixture, record_inputs
from ncl_nav.experiments.provenance import cpu_kind


def main(argv: list[str] | None = None) -> int:
    """Write (``--out``) or check (``--compare``) a fixture folder; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--out", help="write the fixture into this folder")
    group.add_argument("--compare", help="recompute the outputs and compare them with this fixture's")
    parser.add_argument("--record", action="store_true", help="with --compare: add the result to expected.json")
    args = parser.parse_args(argv)
    if args.record and not args.compare:
        parser.error("--record goes with --compare")
    today = datetime.date.today().isoformat()
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        inputs = record_inputs()
        np.savez_compressed(out / "frames.npz", **inputs)
        outputs = compute_outputs(inputs)
        np.savez_compressed(out / "expected.npz", **outputs)
        record = {
            "command": f"python benchmarks/openloop_fixture.py --out {args.out}",
            "date": today,
            "recorded_on": cpu_kind(),
            "compared": [],
        }
        (out / "expected.json").write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {out}/frames.npz, expected.npz, expected.json ({len(inputs)} inputs, {len(outputs)} outputs)")
        return 0
    inputs, want = load_fixture(args.compare)
    found = agreement(compute_outputs(inputs), want)
    print(json.dumps({"cpu": cpu_kind(), **found}, indent=2))
    if args.record:
        path = Path(args.compare) / "expected.json"
        record = json.loads(path.read_text())
        isa = cpu_kind()["onednn_max_cpu_isa"]
        record.setdefault("compared", []).append(
            {
                "command": ("" if isa is None else f"ONEDNN_MAX_CPU_ISA={isa} ")
                + f"python benchmarks/openloop_fixture.py --compare {args.compare} --record",
                "date": today,
                "cpu": cpu_kind(),
                "mask_pixels_differing_max": max(found["mask_pixels_differing"].values()),
                "action_abs_diff_max": max(found["action_abs_diff"].values()),
            }
        )
        path.write_text(json.dumps(record, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
