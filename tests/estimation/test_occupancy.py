"""Occupancy log-odds grid: ray updates, dropped rays, incremental entropy (Sec. 4.1, 4.2)."""

import copy

import numpy as np
import pytest

from ucmesl_cli.config import MapConfig
from ucmesl_cli.estimation.entropy import entropy_from_logodds, logodds
from ucmesl_cli.estimation.occupancy import GAIN_BLOCK, LOGODDS_CLAMP, OccupancyGrid


@pytest.fixture
def cfg():
    return MapConfig()


def one_ray(grid, pose, angle, rng_m, max_range=5.0, missing=False, b=0):
    """Integrate a single-ray scan into episode ``b`` of ``grid``."""
    n = grid.n
    poses = np.zeros((n, 3))
    poses[b] = pose
    active = np.zeros(n, dtype=bool)
    active[b] = True
    grid.integrate(poses, np.array([angle]), np.full((n, 1), rng_m),
                   np.full((n, 1), missing), np.full(n, max_range), active, ray_stride=1)


def test_ray_marks_free_cells_then_occupied_endpoint(cfg):
    grid = OccupancyGrid(1, [(40, 50)], cfg)
    l_occ, l_free = logodds(cfg.p_occ), logodds(cfg.p_free)
    # Robot in cell (10, 10) facing +x; the return at x = 3.05 m lies in cell ix = 30.
    one_ray(grid, (1.05, 1.05, 0.0), 0.0, 2.0)
    lv = grid.logodds[0]
    np.testing.assert_allclose(lv[10, 10:30], l_free, rtol=1e-6)
    assert lv[10, 30] == pytest.approx(l_occ, rel=1e-6)
    touched = np.zeros_like(lv, dtype=bool)
    touched[10, 10:31] = True
    assert (lv[~touched] == 0).all()
    # The ray angle is relative to the heading: heading +y, ray at -90 deg goes +x again.
    grid2 = OccupancyGrid(1, [(40, 50)], cfg)
    one_ray(grid2, (1.05, 1.05, np.pi / 2), -np.pi / 2, 2.0)
    np.testing.assert_allclose(grid2.logodds, grid.logodds, atol=1e-6)
    # Heading +y, ray along the heading: a column of free cells and a hit at iy = 30.
    grid3 = OccupancyGrid(1, [(40, 50)], cfg)
    one_ray(grid3, (1.05, 1.05, np.pi / 2), 0.0, 2.0)
    assert grid3.logodds[0, 30, 10] == pytest.approx(l_occ, rel=1e-6)
    np.testing.assert_allclose(grid3.logodds[0, 10:30, 10], l_free, rtol=1e-6)


def test_diagonal_ray_walks_connected_cells(cfg):
    grid = OccupancyGrid(1, [(60, 60)], cfg)
    one_ray(grid, (0.55, 0.52, 0.3), 0.0, 4.0, max_range=10.0)
    free = np.argwhere(grid.logodds[0] < 0)
    hit = np.argwhere(grid.logodds[0] > 0)
    assert len(hit) == 1
    end = np.array([0.52 + 4.0 * np.sin(0.3), 0.55 + 4.0 * np.cos(0.3)]) / cfg.resolution
    assert tuple(hit[0]) == tuple(np.floor(end).astype(int))
    # Amanatides-Woo visits 4-connected cells: every free cell has a free or hit neighbour.
    cells = {tuple(c) for c in free} | {tuple(hit[0])}
    for y, x in cells:
        assert any((y + dy, x + dx) in cells for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)))


def test_no_return_marks_free_up_to_max_range(cfg):
    grid = OccupancyGrid(1, [(40, 50)], cfg)
    one_ray(grid, (1.05, 1.05, 0.0), 0.0, 2.0, max_range=2.0)
    lv = grid.logodds[0]
    assert (lv <= 0).all()
    np.testing.assert_allclose(lv[10, 10:31], logodds(cfg.p_free), rtol=1e-6)
    assert (lv[10, 31:] == 0).all()


def test_dropped_rays_change_nothing(cfg):
    rng = np.random.default_rng(3)
    grid = OccupancyGrid(2, [(40, 40), (30, 50)], cfg)
    poses = np.array([[2.0, 2.0, 0.3], [2.5, 1.5, -1.0]])
    angles = np.linspace(-np.pi / 2, np.pi / 2, 37)
    ranges = rng.uniform(0.2, 3.0, (2, 37))
    grid.integrate(poses, angles, ranges, np.zeros((2, 37), bool), np.full(2, 5.0), ray_stride=1)
    before = copy.deepcopy(grid.__dict__)
    grid.integrate(poses + 0.3, angles, ranges, np.ones((2, 37), bool), np.full(2, 5.0),
                   ray_stride=1)
    for key in ("logodds", "cell_h", "h_sum", "n_known", "block_gain", "block_occ"):
        np.testing.assert_array_equal(getattr(grid, key), before[key])
    # A scan with some rays dropped equals the same scan without those rays.
    drop = rng.random((2, 37)) < 0.4
    a = OccupancyGrid(2, [(40, 40), (30, 50)], cfg)
    a.integrate(poses, angles, ranges, drop, np.full(2, 5.0), ray_stride=1)
    for b in range(2):
        keep = ~drop[b]
        single = OccupancyGrid(1, [a.shapes[b]], cfg)
        single.integrate(poses[b:b + 1], angles[keep], ranges[b:b + 1, keep],
                         np.zeros((1, keep.sum()), bool), np.array([5.0]), ray_stride=1)
        ny, nx = a.shapes[b]
        np.testing.assert_array_equal(a.logodds[b, :ny, :nx], single.logodds[0, :ny, :nx])


def test_inactive_episode_untouched(cfg):
    grid = OccupancyGrid(2, [(40, 40), (40, 40)], cfg)
    one_ray(grid, (1.0, 1.0, 0.0), 0.0, 2.0, b=1)
    assert (grid.logodds[0] == 0).all()
    assert (grid.logodds[1] != 0).any()
    assert grid.scan_id.tolist() == [0, 1]


def test_return_wins_over_a_crossing_ray_in_the_same_scan(cfg):
    grid = OccupancyGrid(1, [(40, 60)], cfg)
    # Ray 0 ends in cell (10, 30); ray 1 passes through that cell on its way to x = 5 m.
    grid.integrate(np.array([[1.05, 1.05, 0.0]]), np.array([0.0, 0.0]),
                   np.array([[2.0, 4.0]]), np.zeros((1, 2), bool), np.array([8.0]),
                   ray_stride=1)
    assert grid.logodds[0, 10, 30] == pytest.approx(logodds(cfg.p_occ), rel=1e-6)
    assert grid.logodds[0, 10, 50] == pytest.approx(logodds(cfg.p_occ), rel=1e-6)
    # Every touched cell was updated once despite two rays sharing the first 20 cells.
    np.testing.assert_allclose(grid.logodds[0, 10, 10:30], logodds(cfg.p_free), rtol=1e-6)


def test_incremental_bookkeeping_equals_full_rescan(cfg):
    rng = np.random.default_rng(11)
    shapes = [(35, 47), (50, 30), (20, 20)]
    masks = [rng.random(s) < 0.7 for s in shapes]
    grid = OccupancyGrid(3, shapes, cfg, free_masks=masks)
    angles = np.linspace(-np.pi / 2, np.pi / 2, 45)
    for _ in range(300):
        poses = np.c_[rng.uniform(-0.5, 5.0, 3), rng.uniform(-0.5, 5.0, 3),
                      rng.uniform(-np.pi, np.pi, 3)]
        max_range = rng.uniform(1.0, 4.0, 3)
        ranges = rng.uniform(0.0, 4.5, (3, 45))
        grid.integrate(poses, angles, ranges, rng.random((3, 45)) < 0.2, max_range,
                       rng.random(3) < 0.8, ray_stride=int(rng.integers(1, 4)))
    assert np.abs(grid.logodds).max() <= LOGODDS_CLAMP + 1e-6
    assert grid.n_known.min() > 0
    for b, (ny, nx) in enumerate(shapes):
        lv = grid.logodds[b, :ny, :nx].astype(np.float64)
        exact = entropy_from_logodds(lv)
        assert grid.h_sum[b] == pytest.approx(exact.sum(), abs=1e-3)
        np.testing.assert_allclose(grid.cell_h[b, :ny, :nx], exact, atol=1e-6)
        assert grid.entropy_global()[b] == pytest.approx(exact.mean(), abs=1e-6)
        assert grid.n_known[b] == grid.known_mask(b).sum()
        assert grid.n_known_free[b] == (grid.known_mask(b) & masks[b]).sum()
        assert (grid.logodds[b, ny:, :] == 0).all() and (grid.logodds[b, :, nx:] == 0).all()
    incremental = {k: getattr(grid, k).copy()
                   for k in ("h_sum", "n_known", "n_known_free", "block_gain", "block_occ")}
    for b in range(3):
        grid.recompute(b)
    for key, value in incremental.items():
        np.testing.assert_allclose(value, getattr(grid, key), rtol=1e-5, atol=1e-3)


def test_entropy_global_falls_as_the_map_fills(cfg):
    grid = OccupancyGrid(1, [(60, 60)], cfg)
    assert grid.entropy_global()[0] == pytest.approx(1.0)
    angles = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    h = [1.0]
    for x in (1.0, 2.0, 3.0, 4.0, 5.0):
        grid.integrate(np.array([[x, 3.0, 0.0]]), angles, np.full((1, 90), 2.5),
                       np.zeros((1, 90), bool), np.array([2.5]), ray_stride=1)
        h.append(grid.entropy_global()[0])
    assert all(a > b for a, b in zip(h, h[1:], strict=False))


def test_entropy_local_matches_brute_force(cfg):
    rng = np.random.default_rng(5)
    grid = OccupancyGrid(2, [(80, 60), (40, 90)], cfg)
    for b in range(2):
        ny, nx = grid.shapes[b]
        grid.logodds[b, :ny, :nx] = rng.uniform(-4, 4, (ny, nx))
        grid.recompute(b)
    positions = np.array([[0.3, 7.9], [4.4, 2.1]])
    got = grid.entropy_local(positions, 3.0)
    for b in range(2):
        ny, nx = grid.shapes[b]
        cy, cx = np.mgrid[:ny, :nx]
        inside = ((cx + 0.5) * 0.1 - positions[b, 0]) ** 2 + \
                 ((cy + 0.5) * 0.1 - positions[b, 1]) ** 2 <= 9.0
        lv = grid.logodds[b, :ny, :nx].astype(np.float64)
        assert got[b] == pytest.approx(entropy_from_logodds(lv)[inside].mean(), abs=1e-5)
    # Far off the map: no cells, maximal uncertainty.
    assert grid.entropy_local(np.array([[100.0, 100.0], [-50.0, 0.0]]), 3.0).tolist() == [1, 1]


def test_stride_interleaves_rays_across_scans(cfg):
    angles = np.linspace(-np.pi / 2, np.pi / 2, 19)
    ranges = np.full((1, 19), 2.0)
    pose = np.array([[3.0, 3.0, 0.0]])
    full = OccupancyGrid(1, [(60, 60)], cfg)
    full.integrate(pose, angles, ranges, np.zeros((1, 19), bool), np.array([5.0]), ray_stride=1)
    strided = OccupancyGrid(1, [(60, 60)], cfg)
    for _ in range(2):
        strided.integrate(pose, angles, ranges, np.zeros((1, 19), bool), np.array([5.0]),
                          ray_stride=2)
    np.testing.assert_array_equal(full.logodds > 1.0, strided.logodds > 1.0)
    with pytest.raises(ValueError):
        strided.integrate(pose, angles, ranges, np.zeros((1, 19), bool), np.array([5.0]),
                          ray_stride=0)


def test_ray_leaving_the_map_stops_at_the_edge(cfg):
    grid = OccupancyGrid(1, [(20, 20)], cfg)
    one_ray(grid, (1.0, 1.0, 0.0), 0.0, 8.0, max_range=10.0)
    assert (grid.logodds[0, 10, 10:20] < 0).all()
    assert (grid.logodds[0] > 0).sum() == 0


def test_reset_clears_and_grows(cfg):
    grid = OccupancyGrid(2, [(20, 20), (30, 10)], cfg)
    one_ray(grid, (1.0, 1.0, 0.0), 0.0, 0.5, b=0)
    grid.reset(0, shape=(50, 70), free_mask=np.ones((50, 70), bool))
    assert grid.logodds.shape[1:] == (50, 70)
    assert (grid.logodds == 0).all()
    assert grid.h_sum[0] == pytest.approx(50 * 70)
    assert grid.n_free.tolist() == [50 * 70, 0]
    assert grid.block_gain.shape[1:] == (-(-50 // GAIN_BLOCK), -(-70 // GAIN_BLOCK))
    assert grid.entropy_global().tolist() == pytest.approx([1.0, 1.0])
    with pytest.raises(ValueError):
        grid.reset(1, free_mask=np.ones((5, 5), bool))
    with pytest.raises(ValueError):
        OccupancyGrid(2, [(5, 5)], cfg)


def test_a_reset_is_a_recompute_of_the_cleared_grid_bit_for_bit(cfg):
    """A reset takes the cleared grid's entropies, segment sums, blocks and counters from a
    copy kept per grid shape: the same bits as rebuilding them from the cleared log odds."""
    rng = np.random.default_rng(3)
    shapes = [(30, 40), (25, 33), (30, 40)]
    grid = OccupancyGrid(3, shapes, cfg, free_masks=[rng.random(s) < 0.7 for s in shapes])
    angles = np.linspace(-1.5, 1.5, 60)
    for _ in range(5):
        poses = np.column_stack([rng.uniform(1, 2.4, 3), rng.uniform(1, 2.4, 3),
                                 rng.uniform(-3, 3, 3)])
        grid.integrate(poses, angles, rng.uniform(0.3, 3.0, (3, 60)),
                       rng.random((3, 60)) < 0.1, np.full(3, 4.0), ray_stride=1)
    grid.entropy_global()
    for b, shape in ((0, None), (2, None), (1, (30, 40)), (0, (25, 33))):
        mask = rng.random(shape or shapes[b]) < 0.5
        grid.reset(b, shape=shape, free_mask=mask)
        slow = copy.deepcopy(grid)
        slow.recompute(b)
        for name in ("logodds", "cell_h", "seg_h", "block_gain", "block_occ", "h_sum",
                     "n_known", "n_known_free", "n_free", "_inexact"):
            np.testing.assert_array_equal(getattr(grid, name), getattr(slow, name), err_msg=name)
        assert grid.entropy_global().tobytes() == slow.entropy_global().tobytes()
        assert grid.entropy_local(np.full((3, 2), 1.5), 1.0).tobytes() == \
            slow.entropy_local(np.full((3, 2), 1.5), 1.0).tobytes()


def test_probability_and_known_mask(cfg):
    grid = OccupancyGrid(1, [(40, 50)], cfg)
    one_ray(grid, (1.05, 1.05, 0.0), 0.0, 2.0)
    p = grid.probability()
    assert p.dtype == np.float32
    assert p[0, 10, 30] == pytest.approx(cfg.p_occ, rel=1e-5)
    assert p[0, 10, 15] == pytest.approx(cfg.p_free, rel=1e-5)
    assert p[0, 0, 0] == 0.5
    known = grid.known_mask(0)
    assert known.shape == (40, 50)
    assert known.sum() == 21
    assert grid.occupied_mask(0).sum() == 1


def test_h_global_with_observable_cells_ignores_the_rest(cfg):
    observable = np.zeros((50, 50), dtype=bool)
    observable[:, :10] = True
    grid = OccupancyGrid(2, [(50, 50)] * 2, cfg, observable=[observable, np.ones((50, 50), bool)])
    for b in range(2):
        grid.logodds[b, :, :10] = -LOGODDS_CLAMP  # the observable part mapped free
        grid.recompute(b)
    h = grid.entropy_global()
    known = float(entropy_from_logodds(-LOGODDS_CLAMP))
    assert h[0] == pytest.approx(known, abs=1e-4)  # only the mapped, observable cells count
    assert h[1] == pytest.approx(0.2 * known + 0.8, abs=1e-4)  # the whole map
