"""Grid paths to the o_t goal (Sec. 5.1, 5.4.4): the coarse window, the Dijkstra, the
reachable targets and the look-ahead waypoint, against pure-Python references."""

from __future__ import annotations

import heapq
import math
from collections import deque

import numpy as np
import pytest

from ucmesl_cli.config import MapConfig
from ucmesl_cli.estimation import goalpath as gp
from ucmesl_cli.estimation.infogain import (
    best_candidate,
    direction_to,
    goal_direction,
    information_gain,
)
from ucmesl_cli.estimation.occupancy import LOGODDS_CLAMP, OccupancyGrid

# --- pure-Python references -------------------------------------------------------------


def ref_states(logodds, shape, corner, w, f, l_hi, l_lo, k):
    """Planning-cell states cell by cell, from the module docstring's rules."""
    ny, nx = shape
    oy, ox = corner
    st = np.empty((w, w), dtype=np.uint8)
    for wy in range(w):
        for wx in range(w):
            vals = [float(logodds[fy, fx])
                    for fy in range((oy + wy) * f, (oy + wy) * f + f)
                    for fx in range((ox + wx) * f, (ox + wx) * f + f)
                    if 0 <= fy < ny and 0 <= fx < nx]
            if not vals or any(v > l_hi for v in vals):
                st[wy, wx] = gp.HARD
            elif not any(v < l_lo for v in vals):
                st[wy, wx] = gp.UNKNOWN
            else:
                st[wy, wx] = gp.FREE
    hard = st == gp.HARD
    out = st.copy()
    for wy in range(w):
        for wx in range(w):
            if st[wy, wx] == gp.FREE and hard[max(wy - k, 0):wy + k + 1,
                                              max(wx - k, 0):wx + k + 1].any():
                out[wy, wx] = gp.SOFT
    return out


def ref_passable(st, start, y, x, escape):
    s = st[y, x]
    return (s == gp.FREE or (y, x) == tuple(start)
            or (s == gp.SOFT and abs(y - start[0]) <= escape and abs(x - start[1]) <= escape))


def ref_bfs(st, start, escape):
    """Cells reachable from ``start`` by 8-connected moves (no corner cutting): plain BFS."""
    w = st.shape[0]
    seen = np.zeros((w, w), dtype=bool)
    seen[start] = True
    queue = deque([tuple(start)])
    while queue:
        y, x = queue.popleft()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                jy, jx = y + dy, x + dx
                if (dy, dx) == (0, 0) or not (0 <= jy < w and 0 <= jx < w) or seen[jy, jx]:
                    continue
                if not ref_passable(st, start, jy, jx, escape):
                    continue
                if dy and dx and not (ref_passable(st, start, y, jx, escape)
                                      and ref_passable(st, start, jy, x, escape)):
                    continue
                seen[jy, jx] = True
                queue.append((jy, jx))
    return seen


def ref_dijkstra(st, start, escape):
    """Path lengths (1 per straight move, sqrt 2 per diagonal) by heapq Dijkstra."""
    w = st.shape[0]
    dist = np.full((w, w), np.inf)
    dist[start] = 0.0
    heap = [(0.0, tuple(start))]
    while heap:
        d, (y, x) = heapq.heappop(heap)
        if d > dist[y, x]:
            continue
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                jy, jx = y + dy, x + dx
                if (dy, dx) == (0, 0) or not (0 <= jy < w and 0 <= jx < w):
                    continue
                if not ref_passable(st, start, jy, jx, escape):
                    continue
                if dy and dx and not (ref_passable(st, start, y, jx, escape)
                                      and ref_passable(st, start, jy, x, escape)):
                    continue
                nd = d + (math.sqrt(2.0) if dy and dx else 1.0)
                if nd < dist[jy, jx]:
                    dist[jy, jx] = nd
                    heapq.heappush(heap, (nd, (jy, jx)))
    return dist


def random_states(rng, w, p_hard=0.25, p_unknown=0.1, p_soft=0.1):
    u = rng.random((w, w))
    st = np.full((w, w), gp.FREE, dtype=np.uint8)
    st[u < p_hard + p_unknown + p_soft] = gp.SOFT
    st[u < p_hard + p_unknown] = gp.UNKNOWN
    st[u < p_hard] = gp.HARD
    return st


def room(shape=(100, 100), free_below_x=None):
    """One belief map, known free everywhere (or west of ``free_below_x`` m)."""
    grid = OccupancyGrid(1, [shape], MapConfig())
    ix = shape[1] if free_below_x is None else int(round(free_below_x / grid.res))
    grid.logodds[0, :, :ix] = -LOGODDS_CLAMP
    return grid


def wall(grid, x0, y0, x1, y1):
    """Believed-occupied fine cells over the box [x0, x1) x [y0, y1) m."""
    r = grid.res
    grid.logodds[0, int(round(y0 / r)):int(round(y1 / r)),
                 int(round(x0 / r)):int(round(x1 / r))] = LOGODDS_CLAMP


def crosses_occupied(grid, a, b, step=0.02):
    """Whether the segment a -> b (m) passes through a believed-occupied fine cell."""
    n = max(int(np.linalg.norm(np.subtract(b, a)) / step), 1)
    for t in np.linspace(0.0, 1.0, n + 1):
        x, y = np.add(a, t * np.subtract(b, a))
        if grid.logodds[0, int(y / grid.res), int(x / grid.res)] > grid.l_hi:
            return True
    return False


# --- the kernels against the references -------------------------------------------------


def test_dilation_keeps_the_clearance():
    for res, cells, clear in ((0.1, 2, 0.25), (0.1, 3, 0.25), (0.1, 2, 0.35), (0.1, 2, 0.05)):
        k = gp.dilation_cells(res, cells, clear)
        c = res * cells
        assert (k + 0.5) * c >= clear - 1e-12
        assert k == 0 or (k - 0.5) * c < clear
    assert gp.dilation_cells(0.1) == 1


@pytest.mark.parametrize("seed", range(6))
def test_window_states_are_the_reference(seed):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(20, 60)), int(rng.integers(20, 60)))
    grid = OccupancyGrid(1, [shape], MapConfig())
    u = rng.random(shape)
    grid.logodds[0][:] = np.where(u < 0.01, LOGODDS_CLAMP,
                                  np.where(u < 0.4, 0.0, -LOGODDS_CLAMP)).astype(np.float32)
    # Exactly at the thresholds: neither free nor occupied.
    grid.logodds[0, 0, :4] = np.float32(grid.l_hi)
    grid.logodds[0, 1, :4] = np.float32(grid.l_lo)
    seen = set()
    for cells, window in ((2, 1.0), (3, 0.9), (2, 2.5)):
        pose = np.array([rng.uniform(0, shape[1] * grid.res), rng.uniform(0, shape[0] * grid.res)])
        st, corner = gp.window_states(grid, 0, pose, cells=cells, window=window)
        k = gp.dilation_cells(grid.res, cells)
        want = ref_states(grid.logodds[0], shape, corner, st.shape[0], cells,
                          np.float32(grid.l_hi), np.float32(grid.l_lo), k)
        np.testing.assert_array_equal(st, want)
        seen |= set(st.ravel().tolist())
    assert seen == {gp.FREE, gp.SOFT, gp.HARD, gp.UNKNOWN}


@pytest.mark.parametrize("seed", range(10))
def test_dijkstra_is_the_reference(seed):
    rng = np.random.default_rng(100 + seed)
    w = int(rng.integers(5, 25))
    st = random_states(rng, w)
    start = (int(rng.integers(w)), int(rng.integers(w)))
    st[start] = rng.choice([gp.FREE, gp.SOFT, gp.HARD])
    escape = int(rng.integers(0, 3))
    dist, parent = gp.grid_dijkstra(st, start, escape)
    want = ref_dijkstra(st, start, escape)
    np.testing.assert_allclose(dist, want, rtol=1e-12)
    np.testing.assert_array_equal(np.isfinite(dist), ref_bfs(st, start, escape))
    # Every reached cell but the start has a neighbour parent one move closer.
    for i in np.flatnonzero(np.isfinite(dist.ravel())):
        p = parent.ravel()[i]
        if i == start[0] * w + start[1]:
            assert p == -1
            continue
        (y, x), (py, px) = divmod(int(i), w), divmod(int(p), w)
        assert max(abs(y - py), abs(x - px)) == 1
        step = math.sqrt(2.0) if (y != py and x != px) else 1.0
        assert dist[y, x] == pytest.approx(dist[py, px] + step)


def test_dijkstra_never_cuts_a_corner():
    st = np.full((3, 3), gp.FREE, dtype=np.uint8)
    st[0, 1] = gp.HARD
    st[1, 0] = gp.HARD
    dist, _ = gp.grid_dijkstra(st, (0, 0), 0)
    assert np.isinf(dist[1, 1]) and np.isinf(dist[2, 2])


@pytest.mark.parametrize("seed", range(6))
def test_nearest_frontier_is_the_reference(seed):
    rng = np.random.default_rng(200 + seed)
    w = 15
    st = random_states(rng, w, p_hard=0.15, p_unknown=0.15)
    start = (7, 7)
    dist, _ = gp.grid_dijkstra(st, start, 2)
    py, px, min_d = 7.4, 7.6, 1.5
    got = gp._nearest_frontier(st, dist.ravel(), 7, 7, py, px, min_d)
    best, want = np.inf, -1
    for i in range(w * w):
        y, x = divmod(i, w)
        if not np.isfinite(dist[y, x]) or (y + 0.5 - py) ** 2 + (x + 0.5 - px) ** 2 < min_d ** 2:
            continue
        nbrs = [(y + dy, x + dx) for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= y + dy < w and 0 <= x + dx < w]
        if any(st[n] == gp.UNKNOWN for n in nbrs) and dist[y, x] < best:
            best, want = dist[y, x], i
    assert got == want


# --- targets and directions -------------------------------------------------------------


def walled_room():
    """Known free; a wall x in [6.0, 6.2), y in [2, 8) m, 1 m east of a robot at (5, 5)."""
    grid = room()
    wall(grid, 6.0, 2.0, 6.2, 8.0)
    grid.recompute(0)
    return grid, np.array([[5.0, 5.0, 0.0]])


def test_the_best_candidate_behind_a_wall_is_reached_around_it():
    grid, pose = walled_room()
    ig, cand = information_gain(grid, pose, 4.0)
    straight, _ = best_candidate(ig, cand, pose)
    assert straight[0, 0] > 6.2  # the most informative viewpoint is behind the wall
    planner = gp.GoalPlanner(1, grid.res)
    planner.plan(grid, pose, np.array([True]), np.array([True]), ig, cand)
    assert planner.valid[0]
    np.testing.assert_allclose(planner.target, straight)
    path = planner.path[0, :planner.plen[0]]
    np.testing.assert_allclose(path[-1], straight[0])
    for a, b in zip(path[:-1], path[1:], strict=True):
        assert not crosses_occupied(grid, a, b)
    # The goal points along the path: the way ahead to its waypoint is open ...
    d = goal_direction(grid, pose, np.array([True]), max_range=4.0)
    assert np.linalg.norm(d) == pytest.approx(1.0)
    assert not crosses_occupied(grid, pose[0, :2], pose[0, :2] + 2.0 * d[0])
    # ... where the straight line runs into the wall.
    s = direction_to(pose, straight, np.array([True]))
    assert crosses_occupied(grid, pose[0, :2], pose[0, :2] + 2.0 * s[0])


def test_a_point_following_the_goal_gets_round_the_wall():
    # Step 0.1 m along the goal direction, re-planned every 2 m and re-aimed every step:
    # the point reaches the target without entering the wall.
    grid, pose = walled_room()
    ig, cand = information_gain(grid, pose, 4.0)
    target = best_candidate(ig, cand, pose)[0][0]
    planner = gp.GoalPlanner(1, grid.res)
    p = pose.copy()
    rows = np.array([True])
    for step in range(120):
        if step % 20 == 0:
            # The candidates of the start, as if the IG refresh kept them.
            planner.plan(grid, p, rows, rows, ig, cand)
        wp, ok = planner.aim(grid, p, rows)
        assert ok[0]
        d = direction_to(p, wp, ok)[0]
        nxt = p[0, :2] + 0.1 * d
        assert not crosses_occupied(grid, p[0, :2], nxt)
        p[0, :2] = nxt
        if np.linalg.norm(p[0, :2] - target) < 0.2:
            break
    assert np.linalg.norm(p[0, :2] - target) < 0.2


def test_unreachable_candidates_score_minus_infinity():
    # The robot in a closed 2 m box: every candidate outside it is out of reach.
    grid = room()
    wall(grid, 4.0, 4.0, 6.2, 4.2)
    wall(grid, 4.0, 6.0, 6.2, 6.2)
    wall(grid, 4.0, 4.0, 4.2, 6.2)
    wall(grid, 6.0, 4.0, 6.2, 6.2)
    grid.recompute(0)
    pose = np.array([[5.1, 5.1, 0.0]])
    ig, cand = information_gain(grid, pose, 4.0)
    outside = np.abs(cand[0] - 5.1).max(axis=1) > 1.0
    assert np.isfinite(ig[0, outside]).sum() > 10
    planner = gp.GoalPlanner(1, grid.res)
    planner.plan(grid, pose, np.array([True]), np.array([True]), ig, cand)
    assert np.isneginf(planner.score[0, outside]).all()
    assert np.isfinite(planner.score[0, ~outside]).all()
    # The only candidate inside is under the robot: no target, and no frontier either.
    assert not planner.valid[0]
    d = goal_direction(grid, pose, np.array([True]), max_range=4.0)
    np.testing.assert_array_equal(d, 0.0)
    d = goal_direction(grid, pose, np.array([False]))
    np.testing.assert_array_equal(d, 0.0)


def test_the_fallback_frontier_is_the_nearest_reachable_one():
    # Unknown space 1.5 m east behind a long wall, and 4 m west in the open: the goal
    # heads west, although the straight-line frontier search picks the east.
    from ucmesl_cli.estimation.infogain import nearest_frontier

    grid = room()
    grid.logodds[0, :, 66:] = 0.0
    grid.logodds[0, :, :10] = 0.0
    wall(grid, 6.0, 0.0, 6.2, 10.0)
    grid.logodds[0, :, 62:66] = -LOGODDS_CLAMP  # known free strip behind the wall
    grid.recompute(0)
    pose = np.array([[5.0, 5.0, 0.0]])
    straight, found = nearest_frontier(grid, pose)
    assert found[0] and straight[0, 0] > 6.0
    planner = gp.GoalPlanner(1, grid.res)
    planner.plan(grid, pose, np.array([True]), np.array([False]))
    assert planner.valid[0] and planner.target[0, 0] < 1.5
    d = goal_direction(grid, pose, np.array([False]))
    np.testing.assert_allclose(d, [[-1.0, 0.0]], atol=0.15)


def test_a_robot_beside_a_wall_can_plan_out():
    # 0.15 m from a wall (inside the clearance margin): the escape cells let it leave.
    grid = room(free_below_x=8.0)
    wall(grid, 4.0, 0.0, 4.2, 10.0)
    grid.recompute(0)
    pose = np.array([[4.35, 5.0, 0.0]])
    planner = gp.GoalPlanner(1, grid.res)
    planner.plan(grid, pose, np.array([True]), np.array([False]))
    assert planner.valid[0] and planner.target[0, 0] > 7.5
    d = goal_direction(grid, pose, np.array([False]))
    assert d[0, 0] > 0.9


def test_the_waypoint_is_the_lookahead_along_the_path():
    grid = room()
    grid.recompute(0)
    planner = gp.GoalPlanner(1, 0.1, lookahead=0.8)
    pts = 3.0 + np.array([[0.1 + 0.2 * i, 0.1] for i in range(10)]
                         + [[1.9, 0.1 + 0.2 * j] for j in range(1, 6)])
    planner.path[0, :len(pts)] = pts
    planner.plen[0] = len(pts)
    rows = np.array([True])

    def aim(x, y):
        return planner.aim(grid, np.array([[3.0 + x, 3.0 + y, 0.0]]), rows)

    wp, ok = aim(0.12, 0.1)
    assert ok[0]
    np.testing.assert_allclose(wp[0], pts[4])
    # Further on, the look-ahead turns the corner; the progress never goes back.
    wp, _ = aim(1.5, 0.1)
    np.testing.assert_allclose(wp[0], pts[11])
    assert planner.progress[0] == 7
    aim(0.1, 0.1)
    assert planner.progress[0] == 7
    # A believed-occupied cell inside the corner: the waypoint is the last point in sight.
    grid.logodds[0, 33, 49] = LOGODDS_CLAMP  # (4.95, 3.35)
    wp, _ = aim(1.5, 0.1)
    np.testing.assert_allclose(wp[0], pts[9])
    assert not crosses_occupied(grid, [4.5, 3.1], wp[0])
    # The end of the path is the last waypoint; no path, no waypoint.
    wp, _ = aim(1.9, 1.0)
    np.testing.assert_allclose(wp[0], pts[-1])
    planner.reset(np.array([0]))
    wp, ok = aim(1.9, 1.0)
    assert not ok[0]


def test_planning_a_row_does_not_depend_on_the_others():
    grids = OccupancyGrid(3, [(100, 100), (80, 120), (100, 100)], MapConfig())
    rng = np.random.default_rng(3)
    for b in range(3):
        ny, nx = grids.shapes[b]
        u = rng.random((ny, nx))
        grids.logodds[b, :ny, :nx] = np.where(u < 0.003, LOGODDS_CLAMP,
                                              np.where(u < 0.2, 0.0, -LOGODDS_CLAMP))
        grids.recompute(b)
    poses = np.array([[5.0, 5.0, 0.3], [6.0, 4.0, -1.0], [2.0, 8.0, 2.0]])
    search = np.array([True, False, True])
    ig, cand = information_gain(grids, poses, 4.0)
    together = gp.GoalPlanner(3, grids.res)
    together.plan(grids, poses, np.ones(3, dtype=bool), search, ig, cand)
    for b in range(3):
        alone = gp.GoalPlanner(3, grids.res)
        rows = np.zeros(3, dtype=bool)
        rows[b] = True
        alone.plan(grids, poses, rows, search, ig, cand)
        assert alone.valid[b] == together.valid[b]
        np.testing.assert_array_equal(alone.path[b], together.path[b])
        np.testing.assert_array_equal(alone.score[b], together.score[b])
        assert alone.plen[b] == together.plen[b] > 0
