"""The downstream safety experiments: evaluate one configuration, or the whole matrix.

``evaluate_policy`` runs a trained policy with a given perception and shield through a fixed
episode plan (:func:`ncl_nav.evaluation.episode_plan`). ``safety_matrix`` runs every
perception × shield pair on the *same* plan — same seeds, buildings, starts and goals —
in worker processes, and writes a Markdown table, JSON and a bar plot of collision rates.

Protocol (a) deploys one policy (trained with oracle masks) with each perception swapped
in, which isolates the segmenter; protocol (b) gives each perception its own policy,
trained with that perception in the loop (``policies={"ncl": path, ...}``).
"""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np

from ncl_nav.evaluation import episode_plan, run_episodes, summarise, wilson

SHIPPED_POLICY = Path(__file__).parent / "policies" / "oracle-mask.safetensors"
PERCEPTIONS = ("ncl", "vision", "panet", "oracle")
SHIELDS = ("mask", "lidar", "none")


def resolve_policy(path: str | Path | None) -> Path:
    """The policy file (default: the shipped one); a missing file is a clear error."""
    p = Path(path) if path else SHIPPED_POLICY
    if p.is_dir():
        p = p / "policy.safetensors"
    if not p.is_file():
        hint = "train one with `ncl-nav train`" if path else "the shipped policy is missing from this checkout"
        raise FileNotFoundError(f"policy file {p} does not exist ({hint})")
    return p


def evaluate_policy(policy: str | Path | None, perception: str, shield: str, episodes: int, domains: str,
                    seed: int, threads: int = 1, max_steps: int = 500, env_config: str | None = None) -> dict:
    """Summary + per-episode records of one (policy, perception, shield) configuration."""
    import gymnasium as gym
    import torch

    import ncl_nav  # noqa: F401
    from envs.domains import resolve_domains
    from ncl_nav.ppo import Policy

    torch.set_num_threads(threads)
    pol = Policy(resolve_policy(policy))
    names = [d.name for d in resolve_domains(domains)]
    env = gym.make("NCLIndoorNav-v0", config=env_config or pol.config.env_config, perception=perception,
                   shield=shield, domains=domains, max_episode_steps=max_steps)
    try:
        obs_space, act_space = env.observation_space, env.action_space
        records = run_episodes(env, lambda o: pol.act(o, obs_space, act_space), episode_plan(names, episodes, seed))
    finally:
        env.close()
    return {"perception": perception, "shield": shield, "policy": str(resolve_policy(policy)),
            "summary": summarise(records), "episodes": records}


def _run(job: tuple) -> dict:
    return evaluate_policy(*job)


def safety_matrix(policies: Mapping[str, str | Path | None], perceptions: Sequence[str] = PERCEPTIONS,
                  shields: Sequence[str] = SHIELDS, episodes: int = 200, domains: str = "novel", seed: int = 0,
                  workers: int = 2, max_steps: int = 500) -> dict:
    """Every perception × shield on the same episodes. ``policies`` maps a perception to its
    policy (protocol b) or has the key ``"*"`` for one policy for all (protocol a)."""
    jobs = []
    for p in perceptions:
        pol = policies.get(p, policies.get("*"))
        for s in shields:
            jobs.append((pol, p, s, episodes, domains, seed, 1, max_steps))
    if workers > 1:
        with ProcessPoolExecutor(workers) as ex:
            results = list(ex.map(_run, jobs))
    else:
        results = [_run(j) for j in jobs]
    return {"episodes": episodes, "domains": domains, "seed": seed, "max_steps": max_steps, "runs": results}


def _cell(m: dict, pct: bool = True) -> str:
    return f"{m['value']:.1f} [{m['low']:.1f}, {m['high']:.1f}]" if pct else f"{m['value']:.2f} [{m['low']:.2f}, {m['high']:.2f}]"


def markdown(report: dict) -> str:
    """The safety table: one row per perception × shield, 95 % intervals in brackets."""
    lines = ["| perception | shield | success % | SPL | collision % | chair-leg collision % | collisions / 100 m | "
             "shield interventions / episode |", "|---|---|---|---|---|---|---|---|"]
    for r in report["runs"]:
        s = r["summary"]
        lines.append(f"| {r['perception']} | {r['shield']} | {_cell(s['success'])} | {_cell(s['spl'], False)} | "
                     f"{_cell(s['collision'])} | {_cell(s['chair_leg_collision'])} | "
                     f"{_cell(s['collisions_per_100m'], False)} | {_cell(s['interventions_per_episode'], False)} |")
    return "\n".join(lines)


#: Bar groups of the plot: every contact, then contacts by class (an episode counts once per class).
PLOT_CLASSES = (("any contact", None, (90, 90, 220)), ("chair leg", ("chair_leg",), (60, 160, 60)),
                ("low obstacle", ("low_obstacle",), (230, 150, 40)),
                ("other", None, (150, 150, 150)))


def class_rates(run: dict) -> list[tuple[str, float, float, float]]:
    """(label, rate %, Wilson low, high) of episodes with a collision, overall and by class."""
    eps = run["episodes"]
    named = {c for _, classes, _ in PLOT_CLASSES if classes for c in classes}
    out = []
    for label, classes, _ in PLOT_CLASSES:
        if label == "any contact":
            k = sum(bool(e["collision_classes"]) for e in eps)
        elif classes is None:
            k = sum(any(c not in named for c in e["collision_classes"]) for e in eps)
        else:
            k = sum(any(c in classes for c in e["collision_classes"]) for e in eps)
        lo, hi = wilson(k, len(eps))
        out.append((label, 100.0 * k / len(eps), 100.0 * lo, 100.0 * hi))
    return out


def bar_plot(report: dict, out: str | Path, width: int = 960, height: int = 380) -> Path:
    """Collision rates per configuration — any contact, then by class — with 95 % Wilson intervals."""
    runs = report["runs"]
    rates = [class_rates(r) for r in runs]
    img = np.full((height, width, 3), 255, np.uint8)
    left, bottom, top = 50, height - 70, 40
    top_val = max([hi for rs in rates for _, _, _, hi in rs] + [10.0])
    scale = (bottom - top) / top_val
    slot = (width - left - 10) / max(1, len(runs))
    n = len(PLOT_CLASSES)
    for i, (r, rs) in enumerate(zip(runs, rates)):
        x0 = int(left + i * slot + slot * 0.08)
        bw = max(2, int(slot * 0.84 / n))
        for j, ((_, value, lo, hi), (_, _, colour)) in enumerate(zip(rs, PLOT_CLASSES)):
            x = x0 + j * bw
            cv2.rectangle(img, (x, int(bottom - value * scale)), (x + bw - 2, bottom), colour, -1)
            xc = x + bw // 2
            cv2.line(img, (xc, int(bottom - lo * scale)), (xc, int(bottom - hi * scale)), (0, 0, 0), 1)
        cv2.putText(img, r["perception"], (x0, bottom + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, r["shield"], (x0, bottom + 32), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (80, 80, 80), 1, cv2.LINE_AA)
    for v in np.linspace(0, top_val, 5):
        y = int(bottom - v * scale)
        cv2.line(img, (left - 4, y), (width - 10, y), (225, 225, 225), 1)
        cv2.putText(img, f"{v:.0f}%", (4, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "episodes with a collision, by class (95% Wilson):", (left, 18), cv2.FONT_HERSHEY_SIMPLEX,
                0.45, (0, 0, 0), 1, cv2.LINE_AA)
    x = left + 390
    for label, _, colour in PLOT_CLASSES:
        cv2.rectangle(img, (x, 8), (x + 12, 20), colour, -1)
        cv2.putText(img, label, (x + 16, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        x += 30 + 9 * len(label)
    img = img[..., ::-1].copy()  # colours above are RGB; OpenCV writes BGR
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), img)
    return Path(out)


def write_report(report: dict, out: str | Path) -> dict:
    """safety.md, safety.json and safety.png in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "safety.md").write_text(markdown(report) + "\n")
    (out / "safety.json").write_text(json.dumps(report, indent=2) + "\n")
    bar_plot(report, out / "safety.png")
    return {"markdown": str(out / "safety.md"), "json": str(out / "safety.json"), "plot": str(out / "safety.png")}
