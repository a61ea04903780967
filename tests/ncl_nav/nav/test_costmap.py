"""The rolling costmap's lidar layer: what a beam clears and marks."""

import numpy as np

from ncl_nav.nav.costmap import FREE, LETHAL, UNKNOWN, RollingCostmap


def _reference(cm: RollingCostmap, origin, end, hit) -> np.ndarray:
    """Beam by beam: samples every half cell from the origin up to a cell short of the end clear
    their cells; a beam with a return marks its end cell."""
    layer = np.full_like(cm.lidar, UNKNOWN)
    for e in end:
        length = float(np.hypot(*(e - origin)))
        for s in np.arange(0.0, length, cm.resolution / 2):
            if s < length - cm.resolution:
                r, c, _ = cm._index((origin + s / max(length, 1e-9) * (e - origin))[None])
                layer[r, c] = FREE
    r, c, _ = cm._index(end[hit])
    layer[r, c] = LETHAL
    return layer


def test_each_beam_clears_the_cells_it_crosses_and_marks_its_end():
    rng = np.random.default_rng(0)
    angles = np.linspace(0.0, 2 * np.pi, 90, endpoint=False)
    for _ in range(5):
        origin = rng.uniform(-0.5, 0.5, 2)
        length = rng.uniform(0.0, 5.5, 90) * (rng.random(90) > 0.1)  # some zero-length beams
        end = origin + np.c_[length * np.cos(angles), length * np.sin(angles)]
        hit = length < 4.5
        cm = RollingCostmap(8.0, 0.05)
        cm.reset((0.0, 0.0))
        cm.update_lidar(origin, end, hit)
        assert (cm.lidar == _reference(cm, origin, end, hit)).all()
        assert (cm.camera == UNKNOWN).all()  # a ray passing over a low box says nothing about it


def test_a_beam_shorter_than_a_cell_clears_nothing():
    cm = RollingCostmap(4.0, 0.05)
    cm.reset((0.0, 0.0))
    cm.update_lidar((0.0, 0.0), np.array([[0.04, 0.0]]), np.array([True]))
    assert (cm.lidar == FREE).sum() == 0 and (cm.lidar == LETHAL).sum() == 1
