"""The execution layer's overhead: the same sweep in one process, on the local process pool and on
a local Ray cluster, side by side in one run.

    python benchmarks/bench_execution.py                          # 8 safety configurations
    python benchmarks/bench_execution.py --episodes 4 --workers 2 --out runs/bench-execution

The sweep is ``benchmark safety`` with oracle perception on ``--episodes`` drawn novel episodes
per configuration, over shields × seeds (``--configs`` configurations: mask, lidar and none,
each with several episode seeds), so every backend runs identical work items, without a store;
the figures are wall seconds per backend (Ray's cluster start measured separately), the ratio to
the in-process run, and whether the results are identical once timing fields are dropped
(written to ``<out>/bench_execution.json``).
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import time
from pathlib import Path

from ncl_nav.experiments.execution import ExecutionConfig, WorkItem, run_items
from ncl_nav.experiments.store import without_timing


def _items(configs: int, episodes: int, max_steps: int) -> list[WorkItem]:
    shields = ("mask", "lidar", "none")
    items = []
    for i in range(configs):
        shield, seed = shields[i % 3], 1000 * (i // 3)
        args = (None, "oracle", shield, episodes, "novel", seed, 1, max_steps)
        items.append(WorkItem({"shield": shield, "seed": seed}, "ncl_nav.experiments.safety:evaluate_policy", args))
    return items


def _differences(a, b, path: str = "", out: list | None = None, limit: int = 20) -> list[str]:
    """Paths (and values) where two JSON-like results differ (NaN equals NaN), the first ``limit``."""
    out = [] if out is None else out
    if len(out) >= limit:
        return out
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            _differences(a.get(k), b.get(k), f"{path}/{k}", out, limit)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (u, v) in enumerate(zip(a, b)):
            _differences(u, v, f"{path}[{i}]", out, limit)
    elif json.dumps(a, sort_keys=True, default=str) != json.dumps(b, sort_keys=True, default=str):
        out.append(f"{path}: {json.dumps(a, default=str)[:80]} vs {json.dumps(b, default=str)[:80]}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--configs", type=int, default=8, help="work items (safety configurations)")
    ap.add_argument("--episodes", type=int, default=3, help="episodes per configuration")
    ap.add_argument("--max-steps", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2, help="local processes and Ray CPUs")
    ap.add_argument("--out", default="runs/bench-execution")
    args = ap.parse_args()
    items = _items(args.configs, args.episodes, args.max_steps)
    rows, reports = [], {}
    for name, config in (
        ("in process", ExecutionConfig(workers=1)),
        (f"local pool ({args.workers})", ExecutionConfig(workers=args.workers)),
        (f"ray ({args.workers} CPUs)", ExecutionConfig(backend="ray", workers=args.workers)),
    ):
        start = 0.0
        if config.backend == "ray":
            import ray

            t0 = time.perf_counter()
            ray.init(address="local", num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
            start = time.perf_counter() - t0
        t0 = time.perf_counter()
        reports[name] = run_items(items, config, progress=False)
        wall = time.perf_counter() - t0
        if config.backend == "ray":
            ray.shutdown()
        rows.append({"backend": name, "seconds": wall, "cluster_start_seconds": start})
    base = rows[0]["seconds"]
    first = json.dumps(without_timing(reports[rows[0]["backend"]]), sort_keys=True)
    for r in rows:
        r["ratio_to_in_process"] = r["seconds"] / base
        r["identical"] = json.dumps(without_timing(reports[r["backend"]]), sort_keys=True) == first
        if not r["identical"]:  # where they differ, for the record
            r["differences"] = _differences(
                without_timing(reports[rows[0]["backend"]]), without_timing(reports[r["backend"]])
            )
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    result = {
        "command": "python benchmarks/bench_execution.py "
        + f"--configs {args.configs} --episodes {args.episodes} --max-steps {args.max_steps} --workers {args.workers}",
        "commit": commit,
        "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "rows": rows,
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_execution.json").write_text(json.dumps(result, indent=2) + "\n")
    print("| backend | wall s | × in process | Ray start s | report identical |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['backend']} | {r['seconds']:.1f} | {r['ratio_to_in_process']:.2f} | "
            f"{r['cluster_start_seconds']:.1f} | {'yes' if r['identical'] else 'NO'} |"
        )


if __name__ == "__main__":
    main()
