"""Frontier+PID baseline: frontier detection, the grid planner and the PID path follower."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import ndimage

from ucmesl_cli.baselines.frontier_pid import EXPLORE, FrontierPID, frontier_pid_controller
from ucmesl_cli.baselines.frontiers import (
    classify,
    clearance,
    cost_grid,
    dijkstra,
    distance_within,
    frontier_cells,
    plan_path,
)
from ucmesl_cli.config import load_config
from ucmesl_cli.estimation.occupancy import OccupancyGrid
from ucmesl_cli.mission.controllers import ControllerSpec, build_controller
from ucmesl_cli.mission.mission import Scan

CFG = load_config("smoke")
L_LO, L_HI = -0.7, 0.7
LEVELS = {"F": -2.0, "O": 2.0, "U": 0.0}


def grid(rows: list[str]) -> np.ndarray:
    """Log-odds grid from text rows (row 0 = iy 0): F free, O occupied, U unknown."""
    return np.array([[LEVELS[c] for c in row] for row in rows], dtype=np.float32)


ROOM = grid([
    "OOOOOOOOO",
    "OFFFFFUUU",
    "OFFFFFUUU",
    "OFUFFFUUU",
    "OFFFFFUUU",
    "OOOOOOOOO",
])


def cells(mask: np.ndarray) -> set[tuple[int, int]]:
    return {(int(y), int(x)) for y, x in np.argwhere(mask)}


def test_frontier_cells_are_free_cells_next_to_unknown_space():
    free, occupied, unknown = classify(ROOM, L_LO, L_HI)
    frontier, labels = frontier_cells(free, unknown, min_cluster=2)
    # The one-cell hole at (3, 2) is a gap between rays, filled as free: no frontier there.
    assert cells(frontier) == {(1, 5), (2, 5), (3, 5), (4, 5)}
    assert free[3, 2] and not unknown[3, 2]
    assert set(np.unique(labels[frontier])) == {1}


def test_frontier_without_hole_filling_and_small_clusters_dropped():
    free, _, unknown = classify(ROOM, L_LO, L_HI, hole_cells=1)
    frontier, labels = frontier_cells(free, unknown, min_cluster=2)
    ring = {(2, 1), (2, 2), (2, 3), (3, 1), (3, 3), (4, 1), (4, 2), (4, 3)}
    assert cells(frontier) == ring | {(1, 5), (2, 5), (3, 5), (4, 5)}
    assert len(np.unique(labels[frontier])) == 2
    # The 4-cell edge cluster is dropped at min_cluster 5, the 8-cell ring is kept.
    frontier, _ = frontier_cells(free, unknown, min_cluster=5)
    assert cells(frontier) == ring


def test_no_frontier_in_a_fully_known_map():
    known = grid(["OOOO", "OFFO", "OFFO", "OOOO"])
    free, _, unknown = classify(known, L_LO, L_HI)
    frontier, _ = frontier_cells(free, unknown, min_cluster=1)
    assert not frontier.any()


def test_bounded_distance_matches_scipy_edt():
    rng = np.random.default_rng(3)
    occ = rng.random((60, 70)) < 0.03
    occ[20:30, 10:50] = True
    ref = ndimage.distance_transform_edt(~occ)
    got = distance_within(occ, 6.5)
    near = ref <= 6.5
    np.testing.assert_allclose(got[near], ref[near])
    assert np.isinf(got[~near]).all()
    np.testing.assert_allclose(clearance(occ, 0.1, 0.6)[near & (ref * 0.1 - 0.05 <= 0.6)],
                               (ref * 0.1 - 0.05)[near & (ref * 0.1 - 0.05 <= 0.6)])


def wall_world(gap: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """30 x 30 free cells (0.1 m) with a wall at ix 15, open above iy 20 when ``gap``."""
    occupied = np.zeros((30, 30), dtype=bool)
    occupied[: 20 if gap else 30, 15] = True
    return ~occupied, occupied, np.zeros_like(occupied)


def costs(free, occupied, unknown, start=None):
    return cost_grid(free, occupied, unknown, 0.1, hard_radius=0.3, penalty_radius=0.4,
                     soft_radius=0.9, soft_weight=4.0, start=start)


def test_planner_goes_around_the_obstacle_with_clearance():
    free, occupied, unknown = wall_world(gap=True)
    path = plan_path(costs(free, occupied, unknown), (5, 5), (5, 25))
    assert path is not None
    assert tuple(path[0]) == (5, 5) and tuple(path[-1]) == (5, 25)
    steps = np.abs(np.diff(path, axis=0))
    assert (steps.max(axis=1) == 1).all(), "8-connected unit moves"
    # It crosses the wall's column above the wall's end, never through it ...
    crossing = path[path[:, 1] == 15]
    assert len(crossing) and (crossing[:, 0] >= 20).all()
    # ... and keeps the hard clearance everywhere (reference: scipy's exact transform).
    clear = ndimage.distance_transform_edt(~occupied) * 0.1 - 0.05
    assert clear[path[:, 0], path[:, 1]].min() >= 0.3 - 1e-9


def test_planner_refuses_to_go_through_walls():
    free, occupied, unknown = wall_world(gap=False)
    cost = costs(free, occupied, unknown)
    assert plan_path(cost, (5, 5), (5, 25)) is None
    targets = np.zeros_like(free)
    targets[:, 20:] = True
    dist, _, found = dijkstra(cost, (5, 5), targets)
    assert found == -1
    assert np.isinf(dist.reshape(30, 30)[:, 16:]).all()


def test_planner_does_not_enter_unknown_cells():
    free, occupied, unknown = wall_world(gap=True)
    unknown[:, 22:24] = True
    free &= ~unknown
    assert plan_path(costs(free, occupied, unknown), (5, 5), (5, 27)) is None


def test_a_start_inside_the_margin_can_still_plan_out():
    free, occupied, unknown = wall_world(gap=True)
    start = (5, 13)  # 0.15 m from the wall: inside the hard margin
    cost = costs(free, occupied, unknown, start=start)
    path = plan_path(cost, start, (5, 5))
    assert path is not None and tuple(path[-1]) == (5, 5)
    assert plan_path(costs(free, occupied, unknown), start, (5, 5)) is None


# ---------------------------------------------------------------- the controller


def fake_mission(cfg, logodds: np.ndarray, pose: np.ndarray):
    """The robot's side a FrontierPID reads, on a hand-built belief map (free-space scan)."""
    ny, nx = logodds.shape
    occ = OccupancyGrid(1, [(ny, nx)], cfg.maps)
    occ.logodds[0] = logodds
    angles = np.linspace(-math.pi / 2, math.pi / 2, cfg.lidar.n_rays)
    scan = Scan(angles=angles, ranges=np.full((1, len(angles)), 10.0),
                missing=np.zeros((1, len(angles)), dtype=bool), max_range=np.array([10.0]))
    belief = SimpleNamespace(occ=occ, est_pose=pose.reshape(1, 3).copy())
    return SimpleNamespace(n=1, belief=belief, scan=scan, t=0.0, done=np.zeros(1, dtype=bool))


def corridor_map(cfg) -> np.ndarray:
    """A 6 x 2 m free corridor (0.1 m cells) between walls, unknown beyond x = 5 m."""
    lo = np.full((20, 80), 2.0, dtype=np.float32)
    lo[1:19, 1:50] = -2.0
    lo[1:19, 50:] = 0.0
    return lo


def test_controller_turns_toward_and_drives_to_the_frontier():
    cfg = CFG
    mission = fake_mission(cfg, corridor_map(cfg), np.array([1.0, 1.0, math.pi]))
    ctrl = FrontierPID(cfg, 1)
    ctrl.reset(mission)
    errors, xs = [], []
    for _ in range(120):
        a = ctrl.act(None, None, mission)
        v, w = float(a[0, 0]), float(a[0, 1])
        assert 0.0 <= v <= cfg.robot.v_max and abs(w) <= cfg.robot.omega_max
        pose = mission.belief.est_pose[0]
        if ctrl.tracks[0].mode == EXPLORE:
            errors.append(abs(float(ctrl.heading_error[0])))
        # Unicycle kinematics stand in for the simulator.
        dt = cfg.episode.dt
        pose[0] += v * math.cos(pose[2]) * dt
        pose[1] += v * math.sin(pose[2]) * dt
        pose[2] += w * dt
        mission.t += dt
        xs.append(pose[0])
    tr = ctrl.tracks[0]
    assert tr.frontier is not None and tr.frontier[1] == 49, "the frontier at x = 4.9-5.0 m"
    assert errors[0] > 2.5, "starts facing away from the frontier"
    errors = np.array(errors)
    assert (np.diff(errors[:30]) < 0).all(), "heading error shrinks as the PID turns it around"
    aligned = int(np.argmax(errors < 0.1))
    assert 0 < aligned < 60
    assert errors[aligned:].max() < 0.4 and np.median(errors[aligned:]) < 0.1
    assert xs[-1] > 3.0, "and it drives down the corridor toward the frontier"


def test_controller_looks_around_when_no_frontier_remains():
    cfg = CFG
    known = np.full((20, 30), 2.0, dtype=np.float32)
    known[1:19, 1:29] = -2.0
    mission = fake_mission(cfg, known, np.array([1.5, 1.0, 0.0]))
    ctrl = FrontierPID(cfg, 1)
    ctrl.reset(mission)
    a = ctrl.act(None, None, mission)
    assert ctrl.mode_counts()["look"] == 1
    assert a[0, 0] == 0.0 and a[0, 1] > 0.0


def test_registry_builds_the_baseline():
    ctrl = build_controller(ControllerSpec("frontier-pid"), CFG, 3)
    assert isinstance(ctrl, FrontierPID) and ctrl.n == 3
    with pytest.raises(ValueError, match="cfg.baselines.frontier"):
        frontier_pid_controller(ControllerSpec("frontier-pid", params={"kp": 1}), CFG, 1)
