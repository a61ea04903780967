"""Write or check the open-loop fixture (:mod:`ncl_nav.experiments.openloop`).

    python benchmarks/openloop_fixture.py --out tests/data/openloop
    ONEDNN_MAX_CPU_ISA=AVX2 python benchmarks/openloop_fixture.py --compare tests/data/openloop

``--out`` records the frames and observations and this machine's outputs (with its CPU kind);
``--compare`` recomputes the outputs and prints how far they are from the stored ones (the figures
docs/determinism.md quotes).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ncl_nav.experiments.openloop import agreement, compute_outputs, load_fixture, record_inputs
from ncl_nav.experiments.provenance import cpu_kind


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--out", help="write the fixture into this folder")
    group.add_argument("--compare", help="recompute the outputs and compare them with this fixture's")
    args = parser.parse_args(argv)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        inputs = record_inputs()
        np.savez_compressed(out / "frames.npz", **inputs)
        outputs = compute_outputs(inputs)
        np.savez_compressed(out / "expected.npz", **outputs)
        record = {"recorded_on": cpu_kind(), "command": "python benchmarks/openloop_fixture.py --out " + args.out}
        (out / "expected.json").write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {out}/frames.npz, expected.npz, expected.json ({len(inputs)} inputs, {len(outputs)} outputs)")
        return 0
    inputs, want = load_fixture(args.compare)
    result = {"machine": cpu_kind(), **agreement(compute_outputs(inputs), want)}
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
