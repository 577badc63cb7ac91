"""Coverage |F_explored| / |F| of the belief map (Sec. 5.2.2)."""

import numpy as np
import pytest

from ucmesl_cli.config import MapConfig
from ucmesl_cli.estimation.coverage import coverage, explored_free_cells
from ucmesl_cli.estimation.occupancy import OccupancyGrid

RES = 0.1


def room(ny=60, nx=80):
    """A walled rectangular room: free interior, one-cell walls on the border."""
    free = np.zeros((ny, nx), dtype=bool)
    free[1:-1, 1:-1] = True
    return free


def ranges_in_room(pose, angles, shape, max_range):
    """Exact ranges from ``pose`` to the inner faces of the room's walls (plus half a cell)."""
    ny, nx = shape
    x0, y0, x1, y1 = RES, RES, (nx - 1) * RES, (ny - 1) * RES
    a = pose[2] + angles
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (x1 - pose[0]) / c, np.where(c < 0, (x0 - pose[0]) / c, np.inf))
        ty = np.where(s > 0, (y1 - pose[1]) / s, np.where(s < 0, (y0 - pose[1]) / s, np.inf))
    return np.minimum(np.minimum(tx, ty) + 0.5 * RES, max_range)


def scan(grid, poses, n_rays, shape, max_range=10.0):
    angles = np.linspace(-np.pi / 2, np.pi / 2, n_rays)
    ranges = np.stack([ranges_in_room(p, angles, shape, max_range) for p in poses])
    grid.integrate(poses, angles, ranges, np.zeros(ranges.shape, bool),
                   np.full(len(poses), max_range), ray_stride=1)


def test_coverage_grows_with_more_rays():
    cfg = MapConfig()
    free = room()
    poses = np.array([[4.0, 3.0, 0.0], [4.0, 3.0, 0.0]])
    few = OccupancyGrid(2, [free.shape] * 2, cfg, free_masks=[free, free])
    many = OccupancyGrid(2, [free.shape] * 2, cfg, free_masks=[free, free])
    scan(few, poses, 9, free.shape)
    scan(many, poses, 181, free.shape)
    c_few, c_many = coverage(few, [free, free]), coverage(many, [free, free])
    assert (c_few > 0).all()
    assert (c_many > c_few).all()
    # A second viewpoint facing the other way adds the rest of the room.
    scan(many, np.array([[4.0, 3.0, np.pi], [4.0, 3.0, np.pi]]), 181, free.shape)
    c_both = coverage(many, [free, free])
    assert (c_both > c_many).all()
    assert (c_both <= 1.0).all()


def test_incremental_counters_equal_recount():
    cfg = MapConfig()
    rng = np.random.default_rng(2)
    masks = [room(), room(40, 50)]
    grid = OccupancyGrid(2, [m.shape for m in masks], cfg, free_masks=masks)
    for _ in range(30):
        poses = np.c_[rng.uniform(0.5, 4.5, 2), rng.uniform(0.5, 3.5, 2),
                      rng.uniform(-np.pi, np.pi, 2)]
        angles = np.linspace(-np.pi / 2, np.pi / 2, 31)
        ranges = rng.uniform(0.1, 6.0, (2, 31))
        grid.integrate(poses, angles, ranges, rng.random((2, 31)) < 0.1, np.full(2, 5.0))
    fast = coverage(grid, masks)
    np.testing.assert_allclose(fast, coverage(grid, masks, rescan=True))
    np.testing.assert_allclose(fast, coverage(grid))
    # Copies of the masks are not the grid's own arrays: the recount path answers the same.
    np.testing.assert_allclose(fast, coverage(grid, [m.copy() for m in masks]))
    np.testing.assert_array_equal(explored_free_cells(grid), explored_free_cells(grid, rescan=True))


def test_coverage_without_registered_masks_recounts():
    cfg = MapConfig()
    free = room()
    grid = OccupancyGrid(1, [free.shape], cfg)
    scan(grid, np.array([[4.0, 3.0, 0.0]]), 91, free.shape)
    expected = (grid.known_mask(0) & free).sum() / free.sum()
    assert coverage(grid, [free])[0] == pytest.approx(expected)
    with pytest.raises(ValueError):
        coverage(grid)
    assert coverage(grid, [np.zeros_like(free)])[0] == 0.0
