"""Information gain of candidate viewpoints and the goal direction (Sec. 5.1, 5.4.4)."""

import numpy as np
import pytest

from ucmesl_cli.config import MapConfig
from ucmesl_cli.estimation.infogain import (
    FRONTIER_MIN_DISTANCE,
    IG_GRID,
    IG_SPACING,
    best_candidate,
    candidate_grid,
    direction_to,
    goal_direction,
    information_gain,
    nearest_frontier,
)
from ucmesl_cli.estimation.occupancy import LOGODDS_CLAMP, OccupancyGrid


def half_mapped(n=1, shape=(100, 100), known_below_x=5.0):
    """Cells with x < ``known_below_x`` are known free, the rest unknown."""
    grid = OccupancyGrid(n, [shape] * n, MapConfig())
    ix = int(round(known_below_x / grid.res))
    for b in range(n):
        grid.logodds[b, :, :ix] = -LOGODDS_CLAMP
        grid.recompute(b)
    return grid


def test_candidates_form_a_grid_around_the_robot():
    cand = candidate_grid(np.array([[5.0, 4.0, 1.0]]))
    assert cand.shape == (1, IG_GRID ** 2, 2)
    np.testing.assert_allclose(cand[0].mean(axis=0), [5.0, 4.0])
    np.testing.assert_allclose(cand[0, 1] - cand[0, 0], [IG_SPACING, 0.0])
    np.testing.assert_allclose(cand[0, IG_GRID] - cand[0, 0], [0.0, IG_SPACING])


def test_ig_is_larger_towards_unknown_space():
    grid = half_mapped(known_below_x=8.0)
    pose = np.array([[6.0, 5.0, 0.0]])
    ig, cand = information_gain(grid, pose, 4.0)
    assert ig.shape == (1, 25) and cand.shape == (1, 25, 2)
    east = ig[0, (cand[0, :, 0] > 7.0) & (cand[0, :, 0] < 8.0)]
    west = ig[0, cand[0, :, 0] < 5.0]
    assert np.isfinite(east).all() and np.isfinite(west).all()
    assert east.min() > west.max()
    # Viewpoints must be believed free: none in the unknown half.
    assert np.isneginf(ig[0, cand[0, :, 0] > 8.0]).all()
    # A fully mapped map offers almost nothing.
    mapped = half_mapped(known_below_x=10.0)
    ig_mapped = information_gain(mapped, pose, 4.0)[0]
    assert ig_mapped.max() < 0.05 * ig.max()


def test_ig_rays_stop_at_believed_walls():
    pose = np.array([[5.0, 5.0, 0.0]])
    open_map = half_mapped(known_below_x=6.0)
    walled = half_mapped(known_below_x=6.0)
    walled.logodds[0, :, 56:58] = LOGODDS_CLAMP  # a wall at x = 5.6 m, before the unknown half
    walled.recompute(0)
    ig_open = information_gain(open_map, pose, 4.0)[0]
    ig_wall = information_gain(walled, pose, 4.0)[0]
    assert ig_wall[0, 12] < 0.5 * ig_open[0, 12]


def test_invalid_candidates_score_minus_infinity():
    grid = half_mapped()
    # Off-map: a robot in the corner has candidates at negative coordinates.
    ig, cand = information_gain(grid, np.array([[0.5, 0.5, 0.0]]), 4.0)
    off = (cand[0] < 0).any(axis=1)
    assert np.isneginf(ig[0, off]).all() and np.isfinite(ig[0, ~off]).all()
    # A candidate inside a believed-occupied cell.
    ix, iy = int(6.5 / grid.res), int(5.0 / grid.res)
    grid.logodds[0, iy, ix] = LOGODDS_CLAMP
    grid.recompute(0)
    ig, cand = information_gain(grid, np.array([[5.0, 5.0, 0.0]]), 4.0)
    k = np.argmin(np.linalg.norm(cand[0] - [6.5, 5.0], axis=1))
    assert np.isneginf(ig[0, k])
    ig, _ = information_gain(grid, np.array([[5.0, 5.0, 0.0]]), 4.0, active=np.array([False]))
    assert np.isneginf(ig).all()


def test_nearest_frontier_and_direction():
    grid = half_mapped()
    targets, found = nearest_frontier(grid, np.array([[3.0, 5.0]]))
    assert found[0]
    # The frontier is the last known column, x in [4.9, 5.0).
    assert targets[0, 0] == pytest.approx(4.95)
    assert targets[0, 1] == pytest.approx(5.0, abs=0.06)
    d = goal_direction(grid, np.array([[3.0, 5.0, 0.0]]), np.array([False]))
    np.testing.assert_allclose(d, [[1.0, 0.0]], atol=0.15)  # along a 0.2 m grid path
    # Robot-frame: facing north, the frontier to the east is on the right (-y).
    d = goal_direction(grid, np.array([[3.0, 5.0, np.pi / 2]]), np.array([False]))
    np.testing.assert_allclose(d, [[0.0, -1.0]], atol=0.15)
    assert np.linalg.norm(d) == pytest.approx(1.0)


def test_nearest_frontier_prefers_the_closer_one():
    grid = OccupancyGrid(1, [(100, 100)], MapConfig())
    grid.logodds[0] = -LOGODDS_CLAMP
    grid.logodds[0, 50, 70] = 0.0  # unknown cell 2 m east
    grid.logodds[0, 35, 50] = 0.0  # unknown cell 1.5 m south
    grid.recompute(0)
    targets, found = nearest_frontier(grid, np.array([[5.05, 5.05]]))
    assert found[0]
    assert targets[0] == pytest.approx([5.05, 3.65])


def test_search_mode_without_a_free_viewpoint_heads_for_the_nearest_frontier():
    grid = half_mapped(known_below_x=5.0)
    grid.logodds[0, :, :15] = 0.0  # unknown west of 1.5 m too
    # Every candidate around a robot at (4, 5) is in unknown space or on a believed-occupied
    # cell (but the robot's own, too near to be a goal).
    pose = np.array([[4.0, 5.0, 0.0]])
    for x, y in candidate_grid(pose)[0]:
        if 0 <= x < 5.0 and 0 <= y < 10.0 and (x, y) != (4.0, 5.0):
            grid.logodds[0, int(y / grid.res), int(x / grid.res)] = LOGODDS_CLAMP
    grid.recompute(0)
    assert not np.isfinite(information_gain(grid, pose, 4.0)[0][0, np.arange(25) != 12]).any()
    # The nearest frontier is the known half's edge, 1 m east.
    d = goal_direction(grid, pose, np.array([True]), max_range=4.0)
    np.testing.assert_allclose(d, [[1.0, 0.0]], atol=0.15)


def test_no_frontier_gives_zeros():
    grid = OccupancyGrid(2, [(60, 60)] * 2, MapConfig())
    grid.logodds[1] = -LOGODDS_CLAMP
    for b in range(2):
        grid.recompute(b)
    d = goal_direction(grid, np.array([[3.0, 3.0, 0.0]] * 2), np.array([False, False]))
    assert (d == 0).all()


def test_search_mode_points_to_the_most_informative_candidate():
    grid = half_mapped(n=2, known_below_x=8.0)
    poses = np.array([[6.0, 5.0, 0.0], [6.0, 5.0, np.pi]])
    d = goal_direction(grid, poses, np.array([True, True]), max_range=4.0)
    assert d[0, 0] > 0.5  # east is ahead for the first robot
    assert d[1, 0] < -0.5  # and behind the second
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    # Reusing precomputed scores gives the same answer.
    ig, cand = information_gain(grid, poses, 4.0)
    d2 = goal_direction(grid, poses, np.array([True, True]), ig=ig, candidates=cand)
    np.testing.assert_allclose(d, d2)
    with pytest.raises(ValueError):
        goal_direction(grid, poses, np.array([True, False]))


def test_direction_to_handles_invalid_and_coincident_targets():
    poses = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, np.pi / 2]])
    targets = np.array([[2.0, 1.0], [1.0, 1.0], [0.0, 3.0]])
    d = direction_to(poses, targets, np.array([False, True, True]))
    np.testing.assert_allclose(d, [[0, 0], [0, 0], [1, 0]], atol=1e-12)


def _numpy_best(ig, candidates, poses):
    """best_candidate as numpy computed it: norm, mask, argmax."""
    dist = np.linalg.norm(candidates - np.asarray(poses)[:, None, :2], axis=2)
    score = np.where(dist >= FRONTIER_MIN_DISTANCE, ig, -np.inf)
    k = np.argmax(score, axis=1)
    rows = np.arange(ig.shape[0])
    return candidates[rows, k], np.isfinite(score[rows, k])


@pytest.mark.parametrize("b", [1, 9])
def test_best_candidate_is_numpys_argmax(b):
    rng = np.random.default_rng(b)
    poses = np.column_stack([rng.uniform(0, 9, b), rng.uniform(0, 9, b), rng.normal(0, 2, b)])
    cand = candidate_grid(poses)
    ig = rng.choice([-np.inf, 0.0, 1.5, 2.5, 3.0], (b, IG_GRID * IG_GRID))
    ig[0, 12] = 99.0  # the one under the robot never wins
    if b > 1:
        ig[1] = -np.inf  # nothing scores
        ig[2, [3, 7]] = np.nan  # the first NaN wins
        ig[3] = 2.5  # ties: the first
        cand[4, 5] = poses[4, :2] + [0.3, 0.0]  # exactly at the minimum distance
        ig[4, 5] = 50.0
    got_t, got_ok = best_candidate(ig, cand, poses)
    want_t, want_ok = _numpy_best(ig, cand, poses)
    np.testing.assert_array_equal(got_t, want_t)
    np.testing.assert_array_equal(got_ok, want_ok)


def _numpy_direction(poses, targets, valid):
    d = targets - poses[:, :2]
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
    norm = np.linalg.norm(local, axis=1, keepdims=True)
    ok = valid[:, None] & (norm > 1e-9)
    return np.where(ok, local / np.where(norm > 0, norm, 1.0), 0.0)


def test_direction_to_is_the_numpy_rotation():
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(0, 9, 40), rng.uniform(0, 9, 40),
                             rng.uniform(-7, 7, 40)])
    targets = poses[:, :2] + rng.normal(0, 2, (40, 2))
    targets[0] = poses[0, :2]  # coincident
    targets[1] = poses[1, :2] + 1e-10  # below the 1e-9 norm
    targets[2] = [np.nan, 1.0]
    valid = rng.random(40) < 0.8
    valid[:3] = True
    got = direction_to(poses, targets, valid)
    want = _numpy_direction(poses, targets, valid)
    assert got.tobytes() == want.tobytes()


def test_information_gain_scores_only_believed_free_viewpoints():
    grid = half_mapped(n=2, known_below_x=6.0)
    grid.logodds[1, 40:60, 40:60] = grid.l_lo  # on the threshold: not believed free
    grid.recompute(1)
    poses = np.array([[5.0, 5.0, 0.0], [5.0, 5.0, 0.0]])
    ig, cand = information_gain(grid, poses, 4.0)
    ix = np.floor(cand[..., 0] / grid.res).astype(np.int64)
    iy = np.floor(cand[..., 1] / grid.res).astype(np.int64)
    inside = (ix >= 0) & (iy >= 0) & (ix < 100) & (iy < 100)
    lv = grid.logodds[np.arange(2)[:, None], iy.clip(0, 99), ix.clip(0, 99)]
    free = inside & (lv < grid.l_lo)
    assert np.isneginf(ig[~free]).all() and np.isfinite(ig[free]).all()
    assert free[0].sum() > free[1].sum() > 0
