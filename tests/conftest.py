"""Shared fixtures: small worlds and a tiny generated dataset (built once per session)."""

from __future__ import annotations

import pytest

from envs.dataset import DatasetConfig, generate

TINY = DatasetConfig(domains="office,lab", samples=60, resolution=(64, 48), seed=7, samples_per_shard=15)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """A 60-frame, 4-shard dataset at 64x48 in two domains."""
    out = tmp_path_factory.mktemp("tiny") / "ds"
    manifest = generate(TINY, out, workers=1)
    return out, manifest
