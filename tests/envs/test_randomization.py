"""Randomised domains: drawn the same for the same count and seed, valid, wide, buildable; and
the unseen domain files the generalisation checks use load and build."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from envs.building import generate_building
from envs.config import ConfigError
from envs.domains import GROUPS, domain_from_dict, randomized_domains, resolve_domains
from envs.randomization import parse_token

_FILES = Path(__file__).resolve().parents[2] / "benchmarks" / "domains"
UNSEEN = sorted((_FILES / "unseen").glob("*.toml"))
HELDOUT = sorted((_FILES / "heldout").glob("*.toml"))


def test_a_count_and_seed_give_the_same_domains_and_another_seed_others():
    a = resolve_domains("randomized:6:3")
    assert [d.name for d in a] == [f"rand3-{i}" for i in range(6)]
    assert [d.to_dict() for d in a] == [d.to_dict() for d in randomized_domains(6, 3)]
    assert [d.to_dict() for d in randomized_domains(6, 4)] != [d.to_dict() for d in a]
    assert len(resolve_domains("randomized")) == 32
    assert [d.name for d in resolve_domains("randomized:2,office")] == ["rand0-0", "rand0-1", "office"]


def test_the_draws_span_and_exceed_the_built_ins():
    drawn = randomized_domains(64, 0)
    builtin = resolve_domains("all")
    assert {d.layout.style for d in drawn} == {"rooms", "corridor", "hall"}
    ambient = [d.lighting.ambient[0] for d in drawn]
    assert min(ambient) < min(d.lighting.ambient[0] for d in builtin)  # dimmer than any built-in
    density = [d.furniture.density[1] for d in drawn]
    assert max(density) > max(d.furniture.density[1] for d in builtin)  # denser
    yaw = [d.lidar.yaw_offset_deg[1] for d in drawn]
    assert max(yaw) > 12.0 > min(yaw)  # mount errors past the built-ins' few degrees
    assert len({tuple(sorted(d.furniture.mix)) for d in drawn}) > 20


def test_a_drawn_domain_round_trips_through_its_file_form_and_builds():
    for d in randomized_domains(3, 1):
        assert domain_from_dict(d.to_dict(), source=d.source) == d
        building = generate_building(d, 0)
        assert building.objects and building.legs()


@pytest.mark.parametrize("token", ["randomized:0", "randomized:x", "randomized:2:-1", "randomized:1:2:3"])
def test_bad_tokens_are_one_line_errors_naming_the_forms(token):
    with pytest.raises(ConfigError, match="valid: randomized, randomized:N or randomized:N:SEED"):
        resolve_domains(token)
    assert parse_token("random") is None and "randomized" not in GROUPS


@pytest.mark.parametrize("path", UNSEEN + HELDOUT, ids=[f"{p.parent.name}-{p.stem}" for p in UNSEEN + HELDOUT])
def test_unseen_and_heldout_domain_files_load_and_build(path):
    (d,) = resolve_domains(str(path))
    assert d.name == path.stem and d.name not in GROUPS["all"]
    building = generate_building(d, 0)
    assert building.objects and np.isfinite([o.x for o in building.objects]).all()


def test_there_are_several_unseen_files_and_one_has_the_fifteen_degree_mount():
    assert len(UNSEEN) >= 5
    yaws = [resolve_domains(str(p))[0].lidar.yaw_offset_deg for p in UNSEEN]
    assert any(lo >= 12.0 and hi <= 18.0 for lo, hi in yaws)
