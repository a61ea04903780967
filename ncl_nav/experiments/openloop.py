"""The open-loop fixture: stored frames and observations, and what the shipped perceptions and
policies make of them.

The determinism contract (docs/determinism.md) checks across machines what can be checked without
closing the loop: each shipped perception's masks on stored frames, and each shipped policy's
actions on stored observations. :func:`record_inputs` makes the inputs, per novel domain the
support frame(s) the env adapts from (the same drive as the env's,
:func:`ncl_nav.nav.support.support_frames`) and query frames from another building of the domain,
then policy observations from short drives of the shipped policy behind oracle masks and the mask
shield. They are simulator output (no torch), the same on every x86-64 machine.
:func:`compute_outputs` runs the perceptions and policies on them; those outputs differ across CPUs
in the last bits, and :func:`agreement` says by how much. ``benchmarks/openloop_fixture.py``
writes and compares the fixture in ``tests/data/openloop``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

DOMAINS = ("lab", "lobby", "warehouse")
ENV_CONFIG = "fast"  # the env preset every shipped policy was trained on (its mask size and scan bins)
QUERY_SEED = 777  # the query building of each domain (the support building's seed is the env's)
QUERIES = 3  # query frames per domain
DRIVES = ((0, "lab"), (1, "lobby"), (2, "warehouse"))  # (reset seed, domain) of the policy drives
DRIVE_STEPS = 60
OBS_EVERY = 10


#: The contract's tolerances across machines: the largest fraction of a mask's pixels that may
#: differ from the stored mask (per frame), and the largest difference of a normalised action.
#: Measured between oneDNN's AVX-512, AVX2 and SSE4.1 kernels: 0 pixels and 6.4e-7
#: (docs/determinism.md); a pixel or two at a threshold tie and 150x that leave room for other CPUs.
MASK_TOLERANCE = 0.005
ACTION_TOLERANCE = 1e-4

#: The checkout's root: the shipped policies are the package's and the benchmark's kept seeds.
ROOT = Path(__file__).resolve().parents[2]


def policy_files() -> list[Path]:
    """Every shipped policy: the package's and the benchmark's kept seeds."""
    root = ROOT
    return sorted((root / "ncl_nav" / "policies").glob("*.safetensors")) + sorted(
        (root / "benchmarks" / "policies").glob("*/*.safetensors")
    )


def record_inputs() -> dict[str, np.ndarray]:
    """The fixture's frames and observations (simulator output only)."""
    import gymnasium as gym

    import ncl_nav  # noqa: F401  (registers the env)
    from envs.domains import resolve_domains
    from ncl_nav.nav.config import make_config
    from ncl_nav.nav.support import support_frames, support_seed
    from ncl_nav.rl.policy import load_policy

    c = make_config(ENV_CONFIG)  # the default (realistic) sensors, as the benchmark runs them
    out: dict[str, np.ndarray] = {}
    for name in DOMAINS:
        (domain,) = resolve_domains(name)
        support = support_frames(domain, c.support_shots, support_seed(domain.name), c.camera, c.lidar, c.robot)
        query = support_frames(domain, QUERIES, QUERY_SEED, c.camera, c.lidar, c.robot)
        for part, frames in (("support", support), ("query", query)):
            out[f"{name}/{part}/rgb"] = np.stack([f.rgb for f in frames])
            out[f"{name}/{part}/scan"] = np.stack([f.scan for f in frames]).astype(np.float32)
            out[f"{name}/{part}/mask"] = np.stack([f.mask for f in frames]).astype(np.uint8)
    pol = load_policy(None)
    env = gym.make(
        "NCLIndoorNav-v0",
        config=ENV_CONFIG,
        perception="oracle",
        shield="mask",
        domains=",".join(DOMAINS),
        sensors=pol.config.sensors,
    )
    observations: list[dict] = []
    try:
        space, act_space = env.observation_space, env.action_space
        for seed, name in DRIVES:
            obs, _ = env.reset(seed=seed, options={"domain": name})
            for t in range(DRIVE_STEPS):
                if t % OBS_EVERY == 0:
                    observations.append(obs)
                obs, _, term, trunc, _ = env.step(pol.act(obs, space, act_space))
                if term or trunc:
                    break
    finally:
        env.close()
    for key in observations[0]:
        out[f"obs/{key}"] = np.stack([o[key] for o in observations])
    return out


def observations(inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The stored policy observations as one batched observation dict."""
    return {k.removeprefix("obs/"): v for k, v in inputs.items() if k.startswith("obs/")}


def compute_outputs(inputs: dict[str, np.ndarray], threads: int = 1) -> dict[str, np.ndarray]:
    """Each learned perception's masks on the query frames (after adapting to the support frames)
    and each shipped policy's deterministic actions on the observations."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _outputs(inputs)
    finally:
        torch.set_num_threads(before)


def _outputs(inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    import gymnasium as gym

    import ncl_nav  # noqa: F401
    from ncl_nav.nav.perception import LEARNED, SupportFrame, make_perception
    from ncl_nav.rl.policy import load_policy

    out: dict[str, np.ndarray] = {}
    for method in LEARNED:
        perception = make_perception(method)
        for name in DOMAINS:
            support = [
                SupportFrame(rgb, scan, mask)
                for rgb, scan, mask in zip(*(inputs[f"{name}/support/{k}"] for k in ("rgb", "scan", "mask")))
            ]
            perception.adapt(support, key=name)
            rgb, scan = inputs[f"{name}/query/rgb"], inputs[f"{name}/query/scan"]
            out[f"mask/{method}/{name}"] = np.stack(
                [perception.predict(rgb[i], scan[i]) for i in range(len(rgb))]
            ).astype(np.uint8)
    env = gym.make("NCLIndoorNav-v0", config=ENV_CONFIG, perception="none")  # only for its spaces
    space, act_space = env.observation_space, env.action_space
    env.close()
    obs = observations(inputs)
    for path in policy_files():
        pol = load_policy(path)
        key = path.relative_to(ROOT).with_suffix("").as_posix()
        out[f"action/{key}"] = np.asarray(pol.act(obs, space, act_space), np.float32)
    return out


def agreement(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> dict:
    """Largest per-frame fraction of mask pixels that differ (per method), and largest action
    difference (per policy)."""
    worst: dict[str, float] = {}
    for k in want:
        if k.startswith("mask/"):
            method = k.split("/")[1]
            frac = float(np.max(np.mean(got[k] != want[k], axis=(1, 2))))
            worst[method] = max(worst.get(method, 0.0), frac)
    actions = {
        k.removeprefix("action/"): float(np.max(np.abs(got[k] - want[k]))) for k in want if k.startswith("action/")
    }
    return {"mask_pixels_differing": worst, "action_abs_diff": actions}


def load_fixture(folder: str | Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The stored inputs (``frames.npz``) and outputs (``expected.npz``) of a fixture folder."""
    folder = Path(folder)
    with np.load(folder / "frames.npz") as f:
        inputs = dict(f)
    with np.load(folder / "expected.npz") as f:
        expected = dict(f)
    return inputs, expected
