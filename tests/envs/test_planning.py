"""Occupancy grids and A*: precise coarsened clearance, free space, shortest paths."""

import numpy as np

from envs.planning import OccupancyGrid, astar, floor_grid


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
