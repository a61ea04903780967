"""Texture benchmark: seconds to synthesise one floor texture per material (median of seeds).

A building draws a floor and wall texture per room, so this bounds world-generation cost.
Timings are machine-dependent and reported here, never asserted in tests.

    python benchmarks/bench_textures.py            # 5 seeds per material
    python benchmarks/bench_textures.py --json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from envs.textures import MATERIALS, floor_texture


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="textures timed per material")
    parser.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    args = parser.parse_args()
    base = (0.55, 0.45, 0.35)
    results = {}
    for material in MATERIALS:
        floor_texture(material, base, np.random.default_rng(0))  # warm-up: one-off FFT / OpenCV setup
        times = []
        for seed in range(args.seeds):
            start = time.perf_counter()
            floor_texture(material, base, np.random.default_rng(seed))
            times.append(time.perf_counter() - start)
        results[material] = float(np.median(times))
        print(f"{material:<10} {1000 * results[material]:7.1f} ms (median of {args.seeds})")
    if args.json:
        print(json.dumps({"benchmark": "textures", "median_seconds": results}))


if __name__ == "__main__":
    main()
