"""Domains: built-ins, groups, user files, and validation errors that name the field."""

import json
import re

import pytest

from envs.config import ConfigError
from envs.domains import BASE_DOMAINS, GROUPS, NOVEL_DOMAINS, builtin_domain, load_domain_file, resolve_domains


def test_seven_builtins_split_into_base_and_novel():
    assert len(GROUPS["all"]) >= 7
    assert not set(BASE_DOMAINS) & set(NOVEL_DOMAINS)
    for name in GROUPS["all"]:
        d = builtin_domain(name)
        assert d.name == name and d.description


def test_groups_and_commas_expand_in_order_without_duplicates():
    assert [d.name for d in resolve_domains("novel")] == list(NOVEL_DOMAINS)
    assert [d.name for d in resolve_domains("office,lab,office")] == ["office", "lab"]
    assert len(resolve_domains("all")) == len(GROUPS["all"])


def test_unknown_domain_lists_the_valid_ones():
    with pytest.raises(KeyError) as exc:
        resolve_domains("offcie")
    msg = str(exc.value)
    assert "offcie" in msg and "office" in msg and "warehouse" in msg and "novel" in msg


def test_empty_spec_is_an_error():
    with pytest.raises(ValueError, match="no domains"):
        resolve_domains(" , ")


def test_toml_domain_file_with_extends(tmp_path):
    path = tmp_path / "atrium.toml"
    path.write_text('name = "atrium"\nextends = "lobby"\n[floor]\nmaterials = { tiles = 1.0 }\n')
    d = resolve_domains(f"{path},office")[0]
    assert d.name == "atrium" and d.floor.materials == {"tiles": 1.0}
    assert d.layout.pillars is True  # inherited from lobby
    assert d.source == str(path)


def test_json_domain_file(tmp_path):
    path = tmp_path / "d.json"
    path.write_text(json.dumps({"name": "shop", "layout": {"style": "hall"}, "furniture": {"mix": {"shelf": 1.0}}}))
    d = load_domain_file(path)
    assert d.layout.style == "hall" and d.furniture.mix == {"shelf": 1.0}


@pytest.mark.parametrize(
    "body, field",
    [
        ('name = "x"\n[floor]\nmaterails = { tiles = 1.0 }\n', "materails"),
        ('name = "x"\n[floor]\nmaterials = { parquet = 1.0 }\n', "parquet"),
        ('name = "x"\n[layout]\nstyle = "maze"\n', "layout.style"),
        ('name = "x"\n[layout]\nwidth = [20.0, 10.0]\n', "layout.width"),
        ('name = "x"\n[lighting]\nshadows = 1.5\n', "lighting.shadows"),
        ('name = "x"\n[walls]\ncolors = [[1.2, 0.5, 0.5]]\n', "walls.colors[0][0]"),
        ('name = "x"\n[furniture]\ndensity = "high"\n', "furniture.density"),
        ('name = "x"\ncolour = 3\n', "colour"),
        ("[floor]\nper_room = 0.5\n", "name"),
        ('name = "x"\n[floor]\nmaterials = { tiles = 0.0 }\n', "floor.materials"),
        ('name = "x"\n[furniture]\nmix = { chair = 0.0 }\n', "furniture.mix"),
        ('name = "x"\n[layout]\nwidth = [nan, 12.0]\n', "layout.width[0]"),
        ('name = "x"\n[layout]\nroom_size = [2.5, 4.0]\ndoor_width = [3.5, 4.0]\n', "layout.door_width"),
        ('name = "x"\n[layout]\nstyle = "corridor"\nwidth = [8.0, 9.0]\ndepth = [8.0, 9.0]\n', "corridor_width"),
        ('extends = "lobby"\n', "name"),
    ],
)
def test_malformed_domain_file_names_the_field(tmp_path, body, field):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(ConfigError) as exc:
        load_domain_file(path)
    assert field in str(exc.value)
    assert str(path) in str(exc.value)


def test_invalid_toml_and_missing_file(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("name = ")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_domain_file(bad)
    with pytest.raises(FileNotFoundError):
        resolve_domains(str(tmp_path / "nope.toml"))


def test_non_table_json_and_duplicate_names(tmp_path):
    bad = tmp_path / "list.json"
    bad.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="table/object"):
        load_domain_file(bad)
    twin = tmp_path / "lobby2.toml"
    twin.write_text('name = "lobby"\nextends = "lobby"\n[lighting]\nshadows = 0.0\n')
    with pytest.raises(ConfigError, match="two domains are named 'lobby'"):
        resolve_domains(f"lobby,{twin}")


def test_key_order_does_not_change_the_building(tmp_path):
    from envs.building import generate_building

    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(
        'name = "t"\n[furniture]\nmix = { chair = 1.0, table = 1.0 }\n'
        "[floor]\nmaterials = { wood = 1.0, carpet = 1.0 }\n"
    )
    b.write_text(
        'name = "t"\n[furniture]\nmix = { table = 1.0, chair = 1.0 }\n'
        "[floor]\nmaterials = { carpet = 1.0, wood = 1.0 }\n"
    )
    ba, bb = generate_building(load_domain_file(a), 5), generate_building(load_domain_file(b), 5)
    assert [o.kind for o in ba.objects] == [o.kind for o in bb.objects]
    assert [f.material for f in ba.floors] == [f.material for f in bb.floors]


def test_a_domain_file_that_is_not_utf8_is_named(tmp_path):
    for suffix in (".toml", ".json"):
        bad = tmp_path / f"latin1{suffix}"
        bad.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
        with pytest.raises(
            ConfigError, match=re.escape(f"{bad}: not UTF-8 text (byte 11: invalid continuation byte)")
        ) as err:
            resolve_domains(str(bad))
        assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    "spec, match", [(None, "domains = None"), (7, "domains = 7"), (["lab", None], "domain None in")]
)
def test_a_spec_of_the_wrong_type_lists_the_valid_kinds(spec, match):
    with pytest.raises(ConfigError, match=match) as err:
        resolve_domains(spec)
    assert "randomized[:N[:SEED]]" in str(err.value)
