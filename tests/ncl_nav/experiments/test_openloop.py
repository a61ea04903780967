"""The open-loop half of the determinism contract (docs/determinism.md): on any machine, each
shipped perception's masks on the stored frames and each shipped policy's actions on the stored
observations agree with the recorded ones within the stated tolerances."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ncl_nav.experiments.openloop import (
    ACTION_TOLERANCE,
    MASK_TOLERANCE,
    agreement,
    compute_outputs,
    load_fixture,
    policy_files,
)
from ncl_nav.nav.perception import LEARNED

FIXTURE = Path(__file__).resolve().parents[2] / "data" / "openloop"


@pytest.fixture(scope="module")
def fixture():
    inputs, expected = load_fixture(FIXTURE)
    return inputs, expected, compute_outputs(inputs)


def test_the_fixture_covers_every_shipped_perception_and_policy(fixture):
    _, expected, got = fixture
    assert {k.split("/")[1] for k in expected if k.startswith("mask/")} == set(LEARNED)
    assert len([k for k in expected if k.startswith("action/")]) == len(policy_files())
    assert set(got) == set(expected)


def test_masks_agree_with_the_recorded_ones(fixture):
    _, expected, got = fixture
    for method, frac in agreement(got, expected)["mask_pixels_differing"].items():
        assert frac <= MASK_TOLERANCE, f"{method}: {100 * frac:.2f} % of a frame's pixels differ"


def test_actions_agree_with_the_recorded_ones(fixture):
    _, expected, got = fixture
    for policy, diff in agreement(got, expected)["action_abs_diff"].items():
        assert diff <= ACTION_TOLERANCE, f"{policy}: actions differ by {diff:.2e}"


def test_the_comparison_can_fail(fixture):
    """Another method's masks, or the policies' actions nudged, are far outside the tolerances."""
    _, expected, _ = fixture
    swapped = {k: expected[k.replace("/ncl/", "/vision/")] if "/ncl/" in k else v for k, v in expected.items()}
    assert agreement(swapped, expected)["mask_pixels_differing"]["ncl"] > 20 * MASK_TOLERANCE
    nudged = {k: v + 0.01 if k.startswith("action/") else v for k, v in expected.items()}
    assert min(agreement(nudged, expected)["action_abs_diff"].values()) > 10 * ACTION_TOLERANCE


def test_the_stored_frames_are_those_the_recorder_makes_first():
    """The inputs are simulator output: re-rendering one domain's support frame gives its bytes."""
    from envs.domains import resolve_domains
    from ncl_nav.experiments.openloop import ENV_CONFIG
    from ncl_nav.nav.config import make_config
    from ncl_nav.nav.support import support_frames, support_seed

    inputs, _ = load_fixture(FIXTURE)
    c = make_config(ENV_CONFIG)
    (domain,) = resolve_domains("lab")
    (frame,) = support_frames(domain, 1, support_seed(domain.name), c.camera, c.lidar, c.robot)
    assert np.array_equal(frame.rgb, inputs["lab/support/rgb"][0])
    assert np.array_equal(frame.mask, inputs["lab/support/mask"][0])
