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


def test_a_directory_is_named_as_one(tmp_path):
    folder = tmp_path / "mine.toml"  # a folder, even with a domain file's suffix
    folder.mkdir()
    for spec in (str(folder), str(tmp_path) + "/"):
        with pytest.raises(ConfigError, match="is a directory, not a domain file") as err:
            resolve_domains(spec)
        assert "\n" not in str(err.value)


# Each built-in's building 0, pinned: furniture placement tests connectivity on a window around
# each group, which must decide as the whole grid would, so that no building changes.
_BUILDING_0 = {
    "office": ("555718ea2a8dd27a", 16),
    "classroom": ("f7aa8605bdd993ba", 40),
    "cafeteria": ("2026bb605555e61b", 57),
    "corridor": ("58b9a407b3f94c7e", 14),
    "lab": ("4569e42b6d5cb71c", 18),
    "lobby": ("3147c0afbaac64de", 29),
    "warehouse": ("9b65e1fed44ae37a", 31),
}


def _fingerprint(b) -> str:
    import hashlib

    h = hashlib.sha256()
    for o in b.objects:
        h.update(f"{o.kind} {o.x:.9f} {o.y:.9f} {o.yaw:.9f} {o.half_extents[0]:.9f} {o.half_extents[1]:.9f}\n".encode())
    h.update(b.grid.occupied.tobytes())
    h.update(b.grid.clearance().round(6).tobytes())
    return h.hexdigest()[:16]


@pytest.mark.parametrize("name", sorted(_BUILDING_0))
def test_builtin_buildings_are_unchanged(name):
    from envs.building import generate_building

    b = generate_building(builtin_domain(name), 0)
    assert (_fingerprint(b), len(b.objects)) == _BUILDING_0[name]


def _whole_grid_decision(placer, group) -> tuple[bool, object]:
    """The connectivity test as a distance transform of the whole fine grid decides it."""
    from envs import furnish
    from envs.planning import OccupancyGrid

    fine = OccupancyGrid(placer.fine.occupied.copy(), placer.fine.resolution, placer.fine.origin)
    for o in group:
        fine.fill_polygon(o.footprint_corners())
    grid = fine.coarsen(furnish.OVERSAMPLE)
    reach = grid.free_space(furnish.PASSAGE_RADIUS)
    cut_off = (grid.clearance() > furnish.PASSAGE_RADIUS) & placer.reach & ~reach
    return int(cut_off.sum()) <= furnish._POCKET_CELLS, (grid, reach)


def test_windowed_connectivity_decides_as_the_whole_grid(tmp_path, monkeypatch):
    """Dense buildings, where groups often cut pockets off or would split the floor: every
    decision, and the state after each accepted group, is the whole-grid computation's, whether
    the window told it (no cut, a pocket cut off) or the whole coarse grid had to."""
    from envs import furnish
    from envs.building import generate_building

    real, real_split = furnish._Placer.keeps_floor_connected, furnish._Placer._local_split
    seen = {"accepted": 0, "refused": 0, "whole grid": 0, "pocket": 0}

    def checked(self, group):
        want, (grid, reach) = _whole_grid_decision(self, group)
        got = real(self, group)
        assert got == want
        seen["accepted" if got else "refused"] += 1
        if got:
            assert (self.reach == reach).all() and self.reach_cells == int(reach.sum())
            assert (self.passable == (grid.clearance() > furnish.PASSAGE_RADIUS)).all()
        return got

    def split(self, win, lost):
        out = real_split(self, win, lost)
        if out is None:
            seen["whole grid"] += 1
        elif out[1].any():
            seen["pocket"] += 1
        return out

    monkeypatch.setattr(furnish._Placer, "keeps_floor_connected", checked)
    monkeypatch.setattr(furnish._Placer, "_local_split", split)
    for style in ("rooms", "hall"):
        path = tmp_path / f"dense_{style}.toml"
        path.write_text(
            f'name = "dense"\n[layout]\nstyle = "{style}"\nwidth = [18.0, 18.0]\ndepth = [18.0, 18.0]\n'
            "room_size = [3.0, 6.0]\npillars = true\nopen_fraction = 0.3\n"
            "[furniture]\nmix = { chair = 1.0, desk_set = 1.0, cabinet = 1.0, dining_set = 1.0, shelf = 1.0 }\n"
            "density = [4.0, 5.0]\n"
        )
        for seed in (0, 1):
            b = generate_building(load_domain_file(path), seed)
            walls, footprints = b.plan.walls, [o.footprint_corners() for o in b.objects]
            final = furnish.floor_grid(b.plan.width, b.plan.depth, walls, footprints, oversample=furnish.OVERSAMPLE)[1]
            assert (b.grid.occupied == final.occupied).all() and (b.grid.clearance() == final.clearance()).all()
    assert seen["accepted"] > 100 and seen["refused"] > 20  # every kind of decision was met
    assert seen["pocket"] > 5 and seen["whole grid"] > 0


def test_a_large_dense_domain_costs_no_whole_grid_work_per_group(tmp_path, monkeypatch):
    """At the schema's largest density, placing each group labels a window around it, not the
    whole floor: the whole fine grid's distance transform runs once before and once after."""
    import cv2

    from envs.building import generate_building

    path = tmp_path / "big.toml"
    path.write_text(
        'name = "big"\n[layout]\nstyle = "hall"\nwidth = [30.0, 30.0]\ndepth = [30.0, 30.0]\n'
        "[furniture]\nmix = { chair = 1.0 }\ndensity = [5.0, 5.0]\n"
    )
    sizes = []
    real = cv2.distanceTransform

    def counted(src, *args, **kw):
        sizes.append(src.size)
        return real(src, *args, **kw)

    monkeypatch.setattr(cv2, "distanceTransform", counted)
    b = generate_building(load_domain_file(path), 0)
    whole = max(sizes)
    assert len(b.objects) > 150
    assert sum(s == whole for s in sizes) == 2 and sorted(sizes)[-3] < whole / 50
