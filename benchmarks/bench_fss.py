"""Few-shot segmenter timings: adaptation (120 epochs, the paper's protocol) and inference.

    python benchmarks/bench_fss.py                       # shipped ncl, vision, panet
    python benchmarks/bench_fss.py --methods ncl --repeats 10

Adaptation is timed for 1-shot and 5-shot supports at the weights' resolution (160×120 for
the shipped ones); inference is ms per frame for a batch (``--batch``, after adaptation:
encoder + head) and for single frames, as in the env. Frames come from the standard novel
dataset (generated once under runs/fss/ if missing). Goals from issue 4: 1-shot adaptation
≤ 3 s, batched inference ≤ 5 ms a frame.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from ncl.adapt import AdaptConfig, adapt
from ncl.data import FrameArrays
from ncl.weights import load
from ncl_nav.experiments.fss import standard_data


def bench(method: str, data: FrameArrays, repeats: int, batch: int) -> dict:
    model = load(method)
    idx = data.buildings[sorted(data.buildings)[0]]
    row = {"method": method, "params": model.parameter_counts()}
    for k in (1, 5):
        times = []
        for r in range(repeats):
            s = idx[r * 5 : r * 5 + k]
            times.append(adapt(model, data.rgb[s], data.scan[s], data.mask[s], AdaptConfig()).seconds)
        row[f"adapt_{k}shot_s"] = float(np.median(times))
    adapted = adapt(model, data.rgb[idx[:1]], data.scan[idx[:1]], data.mask[idx[:1]], AdaptConfig(epochs=0))
    q = idx[:batch]
    adapted.predict(data.rgb[q], data.scan[q], batch)  # warm-up
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        adapted.predict(data.rgb[q], data.scan[q], batch)
        t.append((time.perf_counter() - t0) * 1000 / len(q))
    row["infer_batch_ms"] = float(np.median(t))
    t = []
    for i in q[: repeats * 4]:
        t0 = time.perf_counter()
        adapted.predict(data.rgb[[i]], data.scan[[i]])
        t.append((time.perf_counter() - t0) * 1000)
    row["infer_single_ms"] = float(np.median(t))
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="ncl,vision,panet")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    data = FrameArrays(standard_data("novel"), labels=False)
    rows = [bench(m, data, args.repeats, args.batch) for m in args.methods.split(",")]
    print(
        f"{'method':<8} {'trainable/total':>16} {'adapt 1-shot s':>15} {'adapt 5-shot s':>15} "
        f"{'infer ms/frame (batch ' + str(args.batch) + ')':>28} {'infer ms (single)':>18}"
    )
    for r in rows:
        p = f"{r['params'][0]}/{r['params'][1]}"
        print(
            f"{r['method']:<8} {p:>16} {r['adapt_1shot_s']:>15.2f} {r['adapt_5shot_s']:>15.2f} "
            f"{r['infer_batch_ms']:>28.2f} {r['infer_single_ms']:>18.2f}"
        )
    print(json.dumps({"threads": args.threads, "rows": rows}))


if __name__ == "__main__":
    main()
