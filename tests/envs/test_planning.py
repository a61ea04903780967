"""Occupancy grids and A*: precise coarsened clearance, free space, shortest paths, distance fields."""

import numpy as np
import pytest

from envs.planning import OccupancyGrid, astar, descend, distance_field, field_at, floor_grid, map_free_space


def test_coarsen_keeps_the_fine_clearance_as_a_block_minimum():
    fine = OccupancyGrid.empty(5, 4, 0.025)
    fine.occupied[37:45, 50:53] = True
    coarse = fine.coarsen(4)
    h, w = fine.occupied.shape
    ref = np.zeros((-(-h // 4) * 4, -(-w // 4) * 4), np.float32)
    ref[:h, :w] = fine.clearance()
    ref = ref.reshape(ref.shape[0] // 4, 4, ref.shape[1] // 4, 4).min(axis=(1, 3))
    assert coarse.resolution == 0.1 and np.allclose(coarse.clearance(), ref)
    assert np.array_equal(coarse.occupied, ref <= 0)


def test_clearance_of_a_wall_is_metric_and_a_lower_bound():
    from envs.layout import Rect

    _, grid = floor_grid(6.0, 4.0, [Rect(2.9, 0.0, 3.1, 4.0)])
    c = grid.clearance()[grid.world_to_cell(4.0, 2.0)]
    # The cell holding (4.0, 2.0) spans 4.0..4.1: its nearest point is 0.9 m from the wall face.
    assert 0.85 <= c <= 0.9 + 1e-6


def test_astar_finds_the_way_round_a_wall_and_never_cuts_corners():
    free = np.ones((10, 10), dtype=bool)
    free[5, :8] = False
    path = astar(free, (0, 0), (9, 0))
    assert path[0] == (0, 0) and path[-1] == (9, 0)
    assert all(free[c] for c in path) and any(c[1] >= 8 for c in path)
    diag = np.array([[1, 0], [0, 1]], dtype=bool)
    assert astar(diag, (0, 0), (1, 1)) is None  # touching only at a corner is no passage


def test_nearest_free_snaps_to_the_closest_free_cell():
    from envs.planning import nearest_free

    free = np.zeros((5, 5), dtype=bool)
    free[4, 4] = free[0, 3] = True
    assert nearest_free(free, (0, 0)) == (0, 3)
    assert nearest_free(free, (4, 4)) == (4, 4)


def test_field_at_is_exact_at_cell_centres_and_linear_between():
    grid = OccupancyGrid.empty(1.0, 1.0, 0.1, margin=0.0)
    rows, cols = np.mgrid[0:10, 0:10]
    field = 2.0 * cols + 3.0 * rows  # linear: bilinear interpolation reproduces it
    x, y = grid.cell_to_world(4, 6)
    assert field_at(field, grid, x, y) == pytest.approx(field[4, 6])
    assert field_at(field, grid, x + 0.03, y - 0.07) == pytest.approx(field[4, 6] + 0.6 - 2.1)
    assert field_at(field, grid, -5.0, -5.0) == pytest.approx(field[0, 0])  # clamped outside the grid


def test_distance_field_is_geodesic_and_descend_walks_it_to_the_goal():
    free = np.ones((10, 10), dtype=bool)
    free[5, :8] = False  # a wall with a gap on the right
    field = distance_field(free, (9, 0), 0.1)
    assert field[9, 0] == 0.0 and field[0, 0] > 0.9  # round the wall, not 0.9 m straight through it
    cell, path = (0, 0), [(0, 0)]
    for _ in range(40):
        cell = descend(field, cell, 1)
        path.append(cell)
    assert path[-1] == (9, 0) and all(free[c] for c in path)
    assert descend(field, (0, 0), 40) == (9, 0)
    assert descend(field, (9, 0), 5) == (9, 0)  # a minimum stays put
    assert descend(field, (0, 0), 3) == path[3]


def test_map_free_space_ignores_what_is_not_on_the_map():
    from envs.layout import Rect

    walls = [Rect(2.9, 0.0, 3.1, 2.5)]  # a wall with a passage above it
    box = np.array([[1.0, 1.0], [1.6, 1.0], [1.6, 1.6], [1.0, 1.6]])
    _, grid = floor_grid(6.0, 4.0, walls, [box])
    walls_only = map_free_space(6.0, 4.0, walls, [], grid.resolution, 0.4)
    with_box = map_free_space(6.0, 4.0, walls, [box], grid.resolution, 0.4)
    assert walls_only.shape == grid.occupied.shape and np.array_equal(with_box, grid.free_space(0.4))
    centre = grid.world_to_cell(1.3, 1.3)
    assert walls_only[centre] and not with_box[centre]
    assert not walls_only[grid.world_to_cell(3.0, 1.0)] and walls_only[grid.world_to_cell(4.5, 1.0)]
