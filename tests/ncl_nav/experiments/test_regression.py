"""Fixed-seed regression: the same seeds give the same numbers.

The shipped policy drives three novel-building episodes on the ``ideal`` sensors (the ones it
was trained on) with oracle and with NCL perception behind the mask shield. Recorded on
2026-12-17 (this project's 2-core x86_64 machine, torch 2.13.0 CPU, one torch thread) after the
base controller's anti-windup and speed governor and the movable chairs and boxes (step 6: the
top speed fell from 1.15 to 1.0 m/s; NCL's warehouse episode, which used to hit a low box its
mask calls free at 1 m/s, now reaches the goal on a longer path), with the NCL weights
re-shipped on 2026-12-16 (pretrained on realistic sensors). A refactor that changes any step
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
            "path_length": 5.353103308585605,
            "spl": 0.8264858370313994,
            "interventions": 0,
            "steps": 54,
        },
        {
            "seed": 1,
            "domain": "lobby",
            "success": True,
            "collision": False,
            "collision_classes": [],
            "path_length": 11.863032318156217,
            "spl": 0.859916677059805,
            "interventions": 7,
            "steps": 128,
        },
        {
            "seed": 2,
            "domain": "warehouse",
            "success": True,
            "collision": False,
            "collision_classes": [],
            "path_length": 8.512580763502244,
            "spl": 1.0,
            "interventions": 14,
            "steps": 101,
        },
    ],
    "ncl": [  # the shipped NCL weights of 2026-12-16 (pretrained on realistic sensors)
        {
            "seed": 0,
            "domain": "lab",
            "success": True,
            "collision": False,
            "collision_classes": [],
            "path_length": 5.251210191559942,
            "spl": 0.8425227532927303,
            "interventions": 0,
            "steps": 53,
        },
        {
            "seed": 1,
            "domain": "lobby",
            "success": True,
            "collision": False,
            "collision_classes": [],
            "path_length": 11.841719351378826,
            "spl": 0.8614643725443603,
            "interventions": 6,
            "steps": 128,
        },
        {
            "seed": 2,
            "domain": "warehouse",
            "success": True,
            "collision": False,
            "collision_classes": [],
            "path_length": 11.426253310732507,
            "spl": 0.7853853133632706,
            "interventions": 17,
            "steps": 137,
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
