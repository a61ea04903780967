"""Floor plans and furniture: deterministic, connected, with doorways and thin-legged chairs."""

import numpy as np
import pytest

from envs import semantics as sem
from envs.building import generate_building
from envs.domains import GROUPS, builtin_domain
from envs.planning import OccupancyGrid, astar


def _grid(building, res=0.1):
    plan = building.plan
    grid = OccupancyGrid.empty(plan.width, plan.depth, res)
    for w in plan.walls:
        grid.fill_rect(w.x0, w.y0, w.x1, w.y1)
    return grid


@pytest.mark.parametrize("name", GROUPS["all"])
def test_every_room_is_reachable_with_furniture_in_place(name):
    """Over many buildings: doors (not sealed by openings) and furniture (never cutting the
    floor in two) leave almost all clear floor reachable for the recording robot."""
    from envs.recording import DriveConfig
    from envs.world import World

    for seed in range(6):
        b = generate_building(builtin_domain(name), 100 + seed)
        with World(b) as w:
            grid = w.grid
            radius = w.robot.config.radius + DriveConfig().clearance
            reach = grid.free_space(radius)
            ok = grid.clearance() > radius
            cut_off = ok & ~reach
            assert cut_off.sum() <= 0.02 * ok.sum(), f"{name}/{100 + seed}: {cut_off.sum()} of {ok.sum()} cells cut off"


@pytest.mark.parametrize("name", GROUPS["all"])
def test_plan_is_connected_and_deterministic(name):
    d = builtin_domain(name)
    a, b = generate_building(d, 11), generate_building(d, 11)
    assert a.plan.walls == b.plan.walls and [o.parts for o in a.objects] == [o.parts for o in b.objects]
    assert generate_building(d, 12).plan.walls != a.plan.walls
    assert 2.0 <= a.plan.wall_height <= 3.6
    grid = _grid(a)
    free = ~grid.occupied
    # Every room centre that is free must be reachable from the first: doors connect rooms.
    centres = [grid.world_to_cell(*r.rect.center) for r in a.plan.rooms]
    centres = [c for c in centres if free[c]]
    for c in centres[1:]:
        assert astar(free, centres[0], c) is not None, f"room at {c} unreachable in {name}"


def test_rooms_style_has_doors_and_several_rooms():
    b = generate_building(builtin_domain("office"), 3)
    assert len(b.plan.rooms) >= 3 and len(b.plan.doors) >= len(b.plan.rooms) - 1


def test_chairs_have_four_thin_legs_and_a_seat_at_045():
    b = generate_building(builtin_domain("classroom"), 5)
    chairs = [o for o in b.objects if o.kind == "chair"]
    assert chairs
    for c in chairs:
        legs = [p for p in c.parts if p.cls == sem.CHAIR_LEG]
        assert len(legs) == 4 and all(0.010 <= p.size[0] <= 0.015 for p in legs)
        seat = c.parts[0]
        assert 0.40 <= seat.pos[2] + seat.size[2] <= 0.50


def test_low_obstacles_are_below_the_lidar_plane():
    for seed in range(5):
        for o in generate_building(builtin_domain("warehouse"), seed).objects:
            if o.kind == "low_obstacle":
                assert 0.08 - 1e-9 <= o.height <= 0.20 + 1e-9


def test_hard_cases_occur_across_buildings():
    """Walls the floor's colour and legs the floor's colour both happen in the built-ins."""
    wall_like, leg_like = 0, 0
    for seed in range(12):
        b = generate_building(builtin_domain("corridor"), seed)
        floor = np.array(b.floor_mean_rgb)
        wall_like += np.abs(np.array(b.wall_rgb) - floor).max() < 0.12
        for o in b.objects:
            for p in o.parts:
                if p.cls == sem.CHAIR_LEG and np.abs(np.array(p.color) - floor).max() < 0.12:
                    leg_like += 1
    assert wall_like >= 2 and leg_like >= 4


def test_white_walls_over_light_tiles_and_strong_light_changes():
    """The paper's hard cases: classroom walls and tiles both near white; lobby rooms lit
    very differently from each other."""
    white_on_white = 0
    for seed in range(10):
        b = generate_building(builtin_domain("classroom"), seed)
        base = b.floors[0]
        if base.material == "tiles" and min(b.floor_mean_rgb) > 0.7 and min(b.wall_rgb) > 0.8:
            white_on_white += 1
    assert white_on_white >= 3
    spreads = []
    for seed in range(10):
        b = generate_building(builtin_domain("lobby"), seed)
        bright = [max(light.color) for light in b.room_lights.values()]
        spreads.append(max(bright) / min(bright))
    assert max(spreads) > 1.8
