"""The shield's fallback: what checking its candidates in batches of ``FALLBACK_CHUNK`` costs.

A rejected command makes the shield rank ~30 candidates and take the nearest admissible one
(:meth:`ncl_nav.nav.shield.Shield._fallback`). One at a time, each check builds its sweep and
tests it against the costmap's points; in batches the arcs and the point test are vectorised,
but a batch that holds the answer early wastes the checks after it. This benchmark records the
shield's real states at every rejection on gauntlet episodes (oracle masks, mask shield, the
shipped policy), then times the fallback on those same states for each batch size, interleaved
over rounds, and checks that every batch size picks the same command.

    python benchmarks/bench_shield.py --episodes 8 --out docs/results/shield-bench   # .json + .md

The figure to compare is the ratio to one-at-a-time checking, measured side by side in one run.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np

from ncl_nav.experiments.gauntlet import load_suite
from ncl_nav.experiments.provenance import run_record
from ncl_nav.experiments.safety import evaluate_policy
from ncl_nav.nav import shield as shield_module

CHUNKS = (1, 3, 6, 12, 64)  # 64: every candidate in one batch


def record_rejections(episodes: int, seed: int) -> tuple[list, float]:
    """(shield snapshot, (v, ω, pose, goal)) at every fallback call — a rejected command, or a
    slowed one rejected on its re-check — taken as the call is made, from ``episodes`` gauntlet
    episodes spread over its domains; and the seconds those episodes took."""
    suite = load_suite("gauntlet")
    step = max(1, len(suite["episodes"]) // episodes)
    suite = {**suite, "episodes": suite["episodes"][::step][:episodes]}
    states = []
    original = shield_module.Shield._fallback

    def recording(self, v, omega, pose, goal_xy):
        # What the fallback reads: velocity, _points (replaced, never mutated, by observe), the
        # costmap (read only; copied, as the next observe mutates it) and _look (latched by it).
        snap = copy.copy(self)
        snap.costmap = copy.deepcopy(self.costmap)
        states.append((snap, (float(v), float(omega), tuple(float(p) for p in pose), tuple(goal_xy))))
        return original(self, v, omega, pose, goal_xy)

    shield_module.Shield._fallback = recording
    t0 = time.perf_counter()
    try:
        evaluate_policy(None, "oracle", "mask", 0, "novel", seed, suite=suite)
    finally:
        shield_module.Shield._fallback = original
    return states, time.perf_counter() - t0


def _fallback(snap, args) -> tuple[float, float]:
    s = copy.copy(snap)  # _look may latch: each run starts from the recorded state
    return s._fallback(*args)


def time_chunks(states: list, rounds: int) -> dict:
    """Mean µs per fallback for each batch size over the same states, and whether each picked
    the same commands as one-at-a-time checking."""
    picks = {}
    shipped = shield_module.FALLBACK_CHUNK
    seconds = {c: [] for c in CHUNKS}  # per round
    for r in range(rounds):
        order = CHUNKS if r % 2 == 0 else CHUNKS[::-1]  # interleaved: drift hits every size alike
        for chunk in order:
            shield_module.FALLBACK_CHUNK = chunk
            t0 = time.perf_counter()
            got = [_fallback(snap, args) for snap, args in states]
            seconds[chunk].append(time.perf_counter() - t0)
            picks.setdefault(chunk, got)
    shield_module.FALLBACK_CHUNK = shipped
    n = len(states)
    ratios = {c: np.array(seconds[c]) / np.array(seconds[1]) for c in CHUNKS}  # round by round
    return {
        str(c): {
            "us_per_fallback": 1e6 * sum(seconds[c]) / (rounds * n),
            "ratio_to_one_at_a_time": sum(seconds[c]) / sum(seconds[1]),
            "ratio_range_over_rounds": [float(ratios[c].min()), float(ratios[c].max())],
            "same_picks_as_one_at_a_time": picks[c] == picks[1],
        }
        for c in CHUNKS
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=8, help="gauntlet episodes to record rejections on")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/shield-bench", help="writes <out>.json and <out>.md")
    args = ap.parse_args()
    states, drive_s = record_rejections(args.episodes, args.seed)
    if not states:
        raise SystemExit("no rejected commands on these episodes: nothing to time (try more --episodes)")
    rows = time_chunks(states, args.rounds)
    result = {
        **run_record(),  # commit, machine, date
        "command": f"python benchmarks/bench_shield.py --episodes {args.episodes} --rounds {args.rounds} "
        f"--seed {args.seed} --out {args.out}",
        "episodes": args.episodes,
        "rejections": len(states),
        "episode_seconds": round(drive_s, 1),
        "shipped_chunk": shield_module.FALLBACK_CHUNK,
        "chunks": rows,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# The shield's fallback: batch size of the candidate checks",
        "",
        f"`{result['command']}` — commit `{result['commit']}`, {result['date']}, {result['machine']}.",
        "",
        f"{len(states)} fallback calls recorded on {args.episodes} gauntlet episodes (oracle masks, mask "
        f"shield, shipped policy; {drive_s:.0f} s), each fallback timed on the same states for every batch "
        f"size, {args.rounds} interleaved rounds. Shipped: `FALLBACK_CHUNK = {shield_module.FALLBACK_CHUNK}`.",
        "",
        "| batch size | µs per fallback | ratio to one at a time | its range over rounds | same picks |",
        "|---|---|---|---|---|",
    ]
    for c, row in rows.items():
        lines.append(
            f"| {'all' if c == str(CHUNKS[-1]) else c} | {row['us_per_fallback']:,.0f} | "
            f"{row['ratio_to_one_at_a_time']:.2f} | {row['ratio_range_over_rounds'][0]:.2f}–"
            f"{row['ratio_range_over_rounds'][1]:.2f} | {'yes' if row['same_picks_as_one_at_a_time'] else '**no**'} |"
        )
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
