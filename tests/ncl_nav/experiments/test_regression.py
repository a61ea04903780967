"""Fixed-seed regression: the same seeds give the same numbers.

The shipped policy drives three novel-building episodes on the ``ideal`` sensors (the ones it
was trained on) with oracle and with NCL perception behind the mask shield. Recorded on
2026-12-17 (this project's 2-core x86_64 machine, torch 2.13.0 CPU, one torch thread) after the
base controller's anti-windup (clamped and leaking) and the movable chairs and boxes (step 6: the
top speed fell from 1.15 to 1.0 m/s; NCL's warehouse episode, which used to hit a low box its
mask calls free at 1 m/s, now reaches the goal on a longer path), with the NCL weights
re-shipped on 2026-12-16 (pretrained on realistic sensors). NCL's episodes were re-recorded on
2026-12-21 when a domain's support building came to be seeded by the domain's name instead of
its place in the visit order (results version 9): NCL adapts to lab, lobby and warehouse from
other frames, and its lobby episode now ends on a low box. Both were re-recorded on 2026-12-21
when the shield came to cap its speed near obstacles and to turn to look behind before a refused
reverse (results version 10), and NCL's again when a stuck robot came to back up before
replanning (versions 11 and 12: its warehouse episode took 113 steps, now 135; its lobby one ends
on the box at step 180, not 186), and NCL's again under version 13 (the sweep's slide, the slow
zone's look-ahead, boxes seen over marked: its lobby episode ends on the same box at step 211,
nothing held where it touched; the oracle's three are unchanged). A refactor that changes any step
of the env, the shield, the perception or the policy changes them.

The episodes are not bit-exact across machines: the policy (and NCL) are torch networks, and
torch's CPU kernels pick their vector width from the processor (AVX2, AVX-512), so actions
differ in the last bits and over a hundred steps the path drifts by millimetres (measured: 1 mm
with oracle and 5 mm with NCL in 12 m between two CI hosts, with the same discrete outcomes). The
test therefore pins the discrete outcome exactly and path length and SPL to a tolerance.
"""

from __future__ import annotations

import math

import pytest
import torch

from ncl_nav.experiments.safety import evaluate_policy

RECORDED = {
    "oracle": [
        {
            "seed": 0,
            "domain": "lab",
            "success": True,
            "collision": False,
            "collision_classes": [],
            "path_length": 5.32962165390245,
            "spl": 0.8301272315404223,
            "interventions": 0,
            "steps": 54,
        },
        {
            "seed": 1,
            "domain": "lobby",
            "success": True,
            "collision": False,
            "collision_classes": [],
            "path_length": 11.976343876917783,
            "spl": 0.8517807634551107,
            "interventions": 11,
            "steps": 134,
        },
        {
            "seed": 2,
            "domain": "warehouse",
            "success": True,
            "collision": False,
            "collision_classes": [],
            "path_length": 8.631943521051523,
            "spl": 1.0,
            "interventions": 24,
            "steps": 112,
        },
    ],
    "ncl": [  # the shipped NCL weights of 2026-12-16; results version 13
        {
            "seed": 0,
            "domain": "lab",
            "success": True,
            "collision": False,
            "collision_classes": [],
            "path_length": 5.090611239840246,
            "spl": 0.8691027187632521,
            "interventions": 0,
            "steps": 52,
        },
        {
            "seed": 1,
            "domain": "lobby",
            "success": False,
            "collision": True,
            "collision_classes": ["low_obstacle"],
            "path_length": 10.877949597801935,
            "spl": 0.0,
            "interventions": 46,
            "steps": 211,
        },
        {
            "seed": 2,
            "domain": "warehouse",
            "success": True,
            "collision": False,
            "collision_classes": [],
            "path_length": 8.955523556258827,
            "spl": 1.0,
            "interventions": 46,
            "steps": 135,
        },
    ],
}


# Metres of path (and SPL units): 4x the largest cross-machine drift measured.
TOLERANCE = 0.02


@pytest.mark.parametrize("perception", sorted(RECORDED))
def test_three_episode_evaluate_is_unchanged(perception):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        result = evaluate_policy(None, perception, "mask", 3, "novel", 0, threads=1, max_steps=500, sensors="ideal")
    finally:
        torch.set_num_threads(threads)
    for got, want in zip(result["episodes"], RECORDED[perception], strict=True):
        for key in ("seed", "domain", "success", "collision", "collision_classes", "steps", "interventions"):
            assert got[key] == want[key], f"{perception} episode {want['seed']}: {key} {got[key]!r} != {want[key]!r}"
        assert math.isclose(got["path_length"], want["path_length"], abs_tol=TOLERANCE)
        assert math.isclose(got["spl"], want["spl"], abs_tol=TOLERANCE)
