"""Semantic Dirichlet layer: truth raster, detector confusion, posterior, patch (Sec. 4.1, 4.2)."""

import numpy as np
import pytest

from ucmesl_cli.config import DegradationConfig, MapConfig
from ucmesl_cli.estimation.entropy import dirichlet_entropy
from ucmesl_cli.estimation.occupancy import OccupancyGrid
from ucmesl_cli.estimation.semantic import (
    CONFUSION_GAIN,
    SEM_DOORWAY,
    SEM_FACTOR,
    SEM_FIRE,
    SEM_FREE,
    SEM_RUBBLE,
    SEM_VICTIM,
    SEM_WATER,
    SemanticMap,
    confusion_matrix,
    semantic_truth,
)
from ucmesl_cli.sim.world import BLOCKED_DOOR, RUBBLE, WALL, World, box


def make_world():
    walls = [box(0, 0, 10, 0.2), box(0, 9.8, 10, 10), box(0, 0, 0.2, 10), box(9.8, 0, 10, 10)]
    obstacles = walls + [box(2.0, 2.0, 3.0, 3.0), box(6.0, 8.0, 6.4, 9.8)]
    kinds = np.array([WALL] * 4 + [RUBBLE, BLOCKED_DOOR])
    water = np.zeros((40, 40))
    water[:8, 28:] = 0.2  # a pool at x >= 7 m, y < 2 m (0.25 m cells)
    return World(
        family="rubble", seed=0, size=(10.0, 10.0), obstacles=obstacles, obstacle_kind=kinds,
        obstacle_reflective=np.zeros(6, bool), start_pose=np.array([1.0, 1.0, 0.0]),
        victims=np.array([[5.0, 5.0]]), victim_signature=np.ones((1, 3)),
        rooms=np.zeros((0, 4)), doorways=np.array([[4.0, 8.0, 0.0, 0.0], [6.2, 9.0, 0.0, 1.0]]),
        heat_pockets=np.array([[8.0, 5.0, 1.0, 0.8], [2.0, 7.0, 1.0, 0.25]]),
        unstable_zones=np.zeros((0, 4)), plumes=np.zeros((0, 4)), water_res=0.25,
        water_depth=water)


def at(truth, x, y, res):
    return truth[int(y / res), int(x / res)]


def test_semantic_truth_classes():
    res = 0.2
    truth = semantic_truth(make_world(), res)
    assert truth.shape == (50, 50) and truth.dtype == np.int8
    assert at(truth, 1.0, 5.0, res) == SEM_FREE
    assert at(truth, 0.1, 5.0, res) == SEM_FREE  # walls are background for the class layer
    assert at(truth, 2.5, 2.5, res) == SEM_RUBBLE
    assert at(truth, 8.5, 1.0, res) == SEM_WATER
    assert at(truth, 4.1, 8.1, res) == SEM_DOORWAY
    assert at(truth, 6.2, 9.0, res) == SEM_RUBBLE  # blocked doorway: rubble wins
    assert at(truth, 8.1, 5.1, res) == SEM_FIRE
    assert at(truth, 2.0, 7.0, res) == SEM_FREE  # pocket too weak to count as fire
    assert at(truth, 5.1, 5.1, res) == SEM_VICTIM
    assert at(truth, 5.9, 5.0, res) == SEM_FREE
    assert (truth == SEM_VICTIM).sum() == pytest.approx(np.pi * 0.25 / res ** 2, rel=0.3)


def test_confusion_matrix_rows():
    for fp in (0.0, 0.05, 0.3):
        m = confusion_matrix(fp)
        np.testing.assert_allclose(m.sum(axis=1), 1.0)
        np.testing.assert_allclose(np.diag(m), 1.0 - CONFUSION_GAIN * fp)
        assert (m >= 0).all()
    assert confusion_matrix(0.3)[0, 0] < confusion_matrix(0.05)[0, 0]
    with pytest.raises(ValueError):
        confusion_matrix(0.45)


def observed_scene(level_fp, seed=0, scans=20, n=1):
    """A 6 x 6 m open scene of rubble and water seen from its centre, facing +x."""
    cfg = MapConfig()
    shape = (60, 60)
    truth = np.full((30, 30), SEM_RUBBLE, dtype=np.int8)
    truth[:15] = SEM_WATER
    occ = OccupancyGrid(n, [shape] * n, cfg)
    sem = SemanticMap(n, [shape] * n, cfg, truths=[truth] * n, vision_range=5.0)
    rng = np.random.default_rng(seed)
    angles = np.linspace(-np.pi / 2, np.pi / 2, 181)
    poses = np.tile([3.0, 3.0, 0.0], (n, 1))
    conf = confusion_matrix(level_fp)
    for _ in range(scans):
        occ.integrate(poses, angles, np.full((n, 181), 2.5), np.zeros((n, 181), bool),
                      np.full(n, 2.5), ray_stride=1)
        sem.observe(poses, occ, conf, rng)
    return sem, occ, truth


def test_posterior_concentrates_more_in_clean_conditions():
    deg = DegradationConfig()
    clean, _, truth = observed_scene(deg.none.victim_fp_rate)
    noisy, _, _ = observed_scene(deg.high.victim_fp_rate)
    seen = clean.counts[0].sum(axis=-1) > 0
    assert seen.sum() > 50
    rows = truth[seen]
    p_clean = clean.posterior(0)[seen][np.arange(rows.size), rows]
    p_noisy = noisy.posterior(0)[seen][np.arange(rows.size), rows]
    assert p_clean.mean() > 0.7  # the limit is the detector diagonal, 0.9
    assert p_noisy.mean() < p_clean.mean() - 0.2
    # The true class stays the most likely one even at high degradation (about 90% of the
    # cells after 20 scans; over several scenes, since one scene of ~120 cells varies by +-5%).
    right = [(observed_scene(deg.high.victim_fp_rate, seed=s)[0].posterior(0)[seen]
              .argmax(axis=-1) == rows).mean() for s in range(6)]
    assert np.mean(right) > 0.85 and min(right) > 0.75
    assert noisy.entropy_global()[0] > clean.entropy_global()[0]


def test_only_cells_seen_in_range_and_fov_get_labels():
    sem, occ, _ = observed_scene(0.05, scans=1)
    counts = sem.counts[0].sum(axis=-1)
    jy, jx = np.nonzero(counts)
    cx, cy = (jx + 0.5) * sem.res - 3.0, (jy + 0.5) * sem.res - 3.0
    assert (cx > 0).all()  # nothing behind the robot
    assert (np.abs(np.arctan2(cy, cx)) <= sem.fov / 2 + 1e-9).all()
    assert (np.hypot(cx, cy) <= 2.6 + sem.res).all()  # the LiDAR reached 2.5 m only
    assert counts.max() == 1
    # Every labelled cell holds an occupancy cell touched by the scan.
    seen = (occ.stamp[0] == occ.scan_id[0])
    for y, x in zip(jy, jx, strict=True):
        assert seen[y * SEM_FACTOR:(y + 1) * SEM_FACTOR, x * SEM_FACTOR:(x + 1) * SEM_FACTOR].any()


def test_incremental_entropy_equals_rescan_and_is_deterministic():
    sem, _, _ = observed_scene(0.18, seed=4, scans=15, n=2)
    again, _, _ = observed_scene(0.18, seed=4, scans=15, n=2)
    other, _, _ = observed_scene(0.18, seed=5, scans=15, n=2)
    np.testing.assert_array_equal(sem.counts, again.counts)
    assert (sem.counts != other.counts).any()
    assert (sem.counts[0] != sem.counts[1]).any()  # episodes draw independently
    for b in range(2):
        rescan = dirichlet_entropy(sem.alpha(b)).mean()
        assert sem.entropy_global()[b] == pytest.approx(rescan, abs=1e-9)
        cost = (sem.posterior(b) * sem.class_cost).sum(axis=-1)
        np.testing.assert_allclose(sem.cost_grid[b], cost, atol=1e-6)
    fresh = SemanticMap(1, [(60, 60)], MapConfig())
    assert fresh.entropy_global()[0] == pytest.approx(1.0)


def test_patch_is_heading_aligned():
    cfg = MapConfig()
    sem = SemanticMap(2, [(100, 100), (100, 100)], cfg)
    # Rubble everywhere east of x = 5 m, free elsewhere, as if observed many times.
    sem.counts[:, :, 25:, SEM_RUBBLE] = 500
    sem.counts[:, :, :25, SEM_FREE] = 500
    for b in range(2):
        sem.cost_grid[b] = (sem.posterior(b) * sem.class_cost).sum(axis=-1)
    poses = np.array([[5.0, 5.0, 0.0], [5.0, 5.0, np.pi]])
    patch = sem.patch(poses).reshape(2, 6, 7)
    assert patch.shape == (2, 6, 7)
    # Facing east, the front rows (row 0) are rubble; facing west, the back rows are.
    assert patch[0, :3].min() > 0.95 and patch[0, 3:].max() < 0.05
    assert patch[1, 3:].min() > 0.95 and patch[1, :3].max() < 0.05
    # Facing north, rubble lies on the right: the last columns.
    north = sem.patch(np.array([[5.0, 5.0, np.pi / 2]] * 2)).reshape(2, 6, 7)
    assert north[0, :, -1].min() > 0.95 and north[0, :, 0].max() < 0.05
    # Off the map the patch reads the maximal cost.
    corner = sem.patch(np.array([[0.2, 0.2, np.pi]] * 2)).reshape(2, 6, 7)
    assert corner[0, 0, 0] == pytest.approx(1.0)


def test_cumulative_confusion_follows_the_values():
    sem = SemanticMap(3, [(10, 10)] * 3, MapConfig())
    conf = np.stack([confusion_matrix(f) for f in (0.0, 0.05, 0.1)])

    def plain(c):
        cum = np.cumsum(np.broadcast_to(c, (3, 6, 6)), axis=2)
        cum[:, :, -1] = 1.0
        return cum

    np.testing.assert_array_equal(sem._cumulative(conf), plain(conf))
    first = sem._cumulative(conf)
    assert sem._cumulative(conf) is first  # kept
    conf[1] = confusion_matrix(0.2)  # an episode restarted with another detector
    np.testing.assert_array_equal(sem._cumulative(conf), plain(conf))
    one = confusion_matrix(0.05)  # one (C, C) for every episode
    np.testing.assert_array_equal(sem._cumulative(one), plain(one))


def _plain_patch(cost_grid, shapes, res_c, pose, half, rows=6, cols=7, sub=3):
    """The o_t patch of one pose point by point, in plain Python floats (math.cos/sin as the
    kernel takes them), each sample's world position summed as x + u cos - v sin."""
    import math

    du, dv = 2.0 * half / rows, 2.0 * half / cols
    hx, hy = math.cos(pose[2]), math.sin(pose[2])
    out = np.empty(rows * cols, dtype=np.float32)
    for r in range(rows):
        for c in range(cols):
            acc = 0.0
            for su in range(sub):
                u = half - (r + (su + 0.5) / sub) * du
                for sv in range(sub):
                    v = half - (c + (sv + 0.5) / sub) * dv
                    wx = pose[0] + u * hx - v * hy
                    wy = pose[1] + u * hy + v * hx
                    jx, jy = math.floor(wx / res_c), math.floor(wy / res_c)
                    inside = 0 <= jx < shapes[1] and 0 <= jy < shapes[0]
                    acc += float(cost_grid[jy, jx]) if inside else 1.0
            out[r * cols + c] = acc / (sub * sub)
    return out


def test_patch_is_the_pointwise_sum():
    rng = np.random.default_rng(2)
    shapes = [(40, 60), (60, 30), (10, 10)]
    sem = SemanticMap(3, shapes, MapConfig())
    sem.cost_grid[:] = rng.random(sem.cost_grid.shape).astype(np.float32)
    poses = np.column_stack([rng.uniform(-1.0, 7.0, 3), rng.uniform(-1.0, 7.0, 3),
                             rng.uniform(-7.0, 7.0, 3)])
    poses[2] = [0.0, 0.0, np.pi]  # at the corner: most points off the map
    got = sem.patch(poses)
    for b in range(3):
        want = _plain_patch(sem.cost_grid[b], sem.shapes[b], sem.res, poses[b],
                            sem.local_radius)
        assert got[b].tobytes() == want.tobytes()
    # Rows of the finished episodes are kept.
    out = np.full((3, 42), -1.0, dtype=np.float32)
    sem.patch(poses, rows=np.array([1]), out=out)
    assert (out[[0, 2]] == -1.0).all() and out[1].tobytes() == got[1].tobytes()


@pytest.mark.parametrize("threads", [1, 2, 3, 16])
def test_patch_kernel_chunks_give_the_pointwise_sum(threads):
    """Every chunking of the rows (more chunks than rows too) gives the point-by-point patch,
    also for poses whose points fall on cell edges and for a batch of one."""
    from ucmesl_cli.estimation import semantic

    rng = np.random.default_rng(5)
    shapes = [(40, 60), (60, 30), (10, 10), (35, 35), (50, 50), (25, 40), (40, 40)]
    n = len(shapes)
    sem = SemanticMap(n, shapes, MapConfig())
    # Few distinct values: ties between points and patch cells.
    sem.cost_grid[:] = rng.choice([0.0, 0.25, 0.5, 1.0], sem.cost_grid.shape).astype(np.float32)
    poses = np.column_stack([rng.uniform(-1.0, 7.0, n), rng.uniform(-1.0, 7.0, n),
                             rng.uniform(-7.0, 7.0, n)])
    poses[2] = [0.0, 0.0, np.pi]              # at the corner: most points off the map
    poses[3] = [2.0, 3.0, 0.0]                # on cell edges, heading along x
    poses[4] = [5.0, 5.0, np.pi / 2]          # on cell edges, heading along y
    poses[5] = [7.9, 4.0, -np.pi / 2]         # at the right border
    for rows in (np.arange(n, dtype=np.int64), np.array([4], dtype=np.int64),
                 np.array([6, 0, 3], dtype=np.int64)):
        out = np.full((n, 42), -1.0, dtype=np.float32)
        semantic._patch_kernel(sem.cost_grid, sem.shapes, sem.res, poses, sem.local_radius,
                               6, 7, 3, rows, threads, out)
        for b in range(n):
            if b not in rows:
                assert (out[b] == -1.0).all()
                continue
            want = _plain_patch(sem.cost_grid[b], sem.shapes[b], sem.res, poses[b],
                                sem.local_radius)
            assert out[b].tobytes() == want.tobytes()
    one = SemanticMap(1, shapes[:1], MapConfig())
    ny, nx = one.cost_grid.shape[1:]
    one.cost_grid[0] = sem.cost_grid[0, :ny, :nx]
    assert one.patch(poses[:1])[0].tobytes() == _plain_patch(
        one.cost_grid[0], one.shapes[0], one.res, poses[0], one.local_radius).tobytes()
