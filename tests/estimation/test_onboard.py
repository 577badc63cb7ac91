"""The onboard estimator end to end: o_t / g_t sizes and ranges, maps against ground truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.estimation.onboard import OnboardEstimator, episode_specs, footprint_distance
from ucmesl_cli.layout import G_DIM, OBS_DIM, OBS_SLICES
from ucmesl_cli.mission.episode import random_policy, run_episodes
from ucmesl_cli.sim.batch import BatchSim, Sensing
from ucmesl_cli.sim.generate import generate_world
from ucmesl_cli.sim.raster import rasterize_polygons


def _cfg(t_max: float = 20.0):
    cfg = load_config("smoke")
    return dataclasses.replace(cfg, episode=dataclasses.replace(cfg.episode, t_max=t_max))


def _drive(cfg, worlds, level, steps, seed=0):
    sim = BatchSim(cfg, worlds, sensing=Sensing.for_level(cfg, worlds, level), seed=seed)
    robot = OnboardEstimator(cfg, episode_specs(cfg, sim.worlds, sim.sensing), sim.angles,
                             seed=seed)
    policy = random_policy(cfg, seed)
    frame = sim.reset()
    robot.update(frame, ~sim.done)
    out = []
    for _ in range(steps):
        obs, g = robot.features(frame)
        out.append((obs, g))
        active = ~sim.done
        frame = sim.step(policy(obs, g, frame))
        robot.update(frame, active)
    return sim, robot, out


def test_footprint_distance():
    d = footprint_distance(np.array([0.0, np.pi / 2, np.arctan2(0.2, 0.3)]), 0.6, 0.4)
    assert d == pytest.approx([0.3, 0.2, np.hypot(0.3, 0.2)])


def test_observation_and_mission_state_sizes_and_ranges():
    cfg = _cfg()
    worlds = [generate_world(f, 11, cfg) for f in ("rubble", "flood", "urban")]
    _, _, out = _drive(cfg, worlds, "medium", 60)
    for obs, g in out:
        assert obs.shape == (3, OBS_DIM) and g.shape == (3, G_DIM)
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(g))
        assert obs.min() >= -1.0 - 1e-9 and obs.max() <= 1.0 + 1e-9
        assert g.min() >= 0.0 and g.max() <= 1.0
    obs, g = out[-1]
    lidar = obs[:, OBS_SLICES["lidar_range"]]
    assert (lidar < 1.0).any()  # walls are seen
    # Entropies drop from the unknown map's 1 bit as the robot maps.
    assert np.all(g[:, 1] < 1.0)


def _agreement(robot, worlds) -> np.ndarray:
    """Fraction of known belief cells whose occupied/free state matches ground truth."""
    p = robot.occ.probability()
    out = []
    for b, w in enumerate(worlds):
        ny, nx = w.free_mask.shape
        truth = rasterize_polygons(w.obstacles, (ny, nx), robot.cfg.maps.resolution)
        belief = p[b, :ny, :nx]
        known = (belief > robot.cfg.maps.known_hi) | (belief < robot.cfg.maps.known_lo)
        out.append(np.mean((belief[known] > 0.5) == truth[known]))
    return np.array(out)


def test_map_agreement_drops_under_high_degradation():
    cfg = _cfg(t_max=60.0)
    worlds = [generate_world("rubble", s, cfg) for s in range(6)]
    _, clean, _ = _drive(cfg, worlds, "none", 450, seed=1)
    _, noisy, _ = _drive(cfg, worlds, "high", 450, seed=1)
    a_clean, a_noisy = _agreement(clean, worlds), _agreement(noisy, worlds)
    assert a_clean.mean() > 0.9
    assert a_noisy.mean() < a_clean.mean() - 0.01


def test_map_agreement_is_high_in_clean_conditions():
    cfg = _cfg()
    worlds = [generate_world("rubble", s, cfg) for s in range(3)]
    _, robot, _ = _drive(cfg, worlds, "none", 150, seed=2)
    assert _agreement(robot, worlds).mean() > 0.9


def test_run_episodes_metrics_and_determinism():
    cfg = _cfg(t_max=8.0)
    worlds = [generate_world("urban", s, cfg) for s in (1, 2)]
    sensing = Sensing.for_level(cfg, worlds, "low")
    a = run_episodes(cfg, worlds, sensing, random_policy(cfg, 3), seed=4, record=True)
    b = run_episodes(cfg, worlds, sensing, random_policy(cfg, 3), seed=4)
    for key in ("rho_norm", "eta_norm", "kappa_norm", "Q", "S_coverage", "collisions"):
        assert a.metrics[key].shape == (2,)
        assert np.array_equal(a.metrics[key], b.metrics[key])
    for key in ("rho_norm", "eta_norm", "kappa_norm", "S_coverage"):
        assert np.all((a.metrics[key] >= 0) & (a.metrics[key] <= 1))
    assert a.trace["est_pose"].shape[1:] == (2, 3)
    # The estimate starts at the true start and stays near it over a short episode.
    err = np.hypot(*(a.trace["est_pose"][-1, :, :2] - a.trace["true_pose"][-1, :, :2]).T)
    assert np.all(err < 1.0)


def test_clearance_ignores_a_few_spurious_rays_but_sees_an_obstacle():
    cfg = _cfg()
    world = generate_world("rubble", 11, cfg)
    sim = BatchSim(cfg, [world], sensing=Sensing.for_level(cfg, [world], "none"), seed=0)
    robot = OnboardEstimator(cfg, episode_specs(cfg, sim.worlds, sim.sensing), sim.angles,
                             seed=0)
    frame = sim.reset()
    n = frame.lidar_ranges.shape[1]
    open_scan = np.full((1, n), 5.0)
    frame.lidar_missing = np.zeros((1, n), dtype=bool)
    frame.lidar_ranges = open_scan.copy()
    frame.lidar_ranges[0, [10, 40, 41, 90, 92]] = 0.05  # scattered spurious short returns
    assert robot.clearance(frame)[0] > 4.0
    # An obstacle 0.5 m ahead across 15 deg is real.
    frame.lidar_ranges = open_scan.copy()
    ahead = np.abs(frame.lidar_angles) < np.radians(7.5)
    frame.lidar_ranges[0, ahead] = 0.5
    assert robot.clearance(frame)[0] == pytest.approx(0.5 - cfg.robot.length / 2, abs=0.01)
    # Missing rays see nothing.
    frame.lidar_missing[0, ahead] = True
    assert robot.clearance(frame)[0] > 4.0


@pytest.mark.parametrize("shape", [(1, 180), (7, 180), (3, 1), (4, 37)])
def test_missing_fraction_is_the_row_mean(shape):
    from ucmesl_cli.estimation.onboard import missing_fraction

    rng = np.random.default_rng(shape[1])
    missing = rng.random(shape) < 0.3
    missing[0] = True
    if shape[0] > 1:
        missing[1] = False
    got = missing_fraction(missing)
    want = missing.mean(axis=1)
    assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
    # A strided view (a column slice of a wider scan) reads the same.
    wide = np.zeros((shape[0], 2 * shape[1]), dtype=bool)
    wide[:, ::2] = missing
    np.testing.assert_array_equal(missing_fraction(wide[:, ::2]), want)


def test_speed_history_shifts_only_the_active_rows():
    from ucmesl_cli.estimation.onboard import _push_history

    rng = np.random.default_rng(4)
    v_hist, w_hist = rng.random((6, 3)), rng.random((6, 3))
    steps = np.arange(6, dtype=np.int64)
    odom, gyro = rng.normal(size=(6, 3)) * 0.05, rng.normal(size=6)
    odom[0, :2] = [-0.0, 0.0]
    odom[2, 0] = np.inf
    odom[3, 1] = np.nan
    dt = 0.1
    active = np.array([True, False, True, True, False, True])
    # The numpy form the kernel replaces: the speed from the odometry increment.
    v = np.hypot(odom[:, 0], odom[:, 1]) / dt
    live = active[:, None]
    want_v = np.where(live, np.column_stack([v, v_hist[:, :2]]), v_hist)
    want_w = np.where(live, np.column_stack([gyro, w_hist[:, :2]]), w_hist)
    _push_history(v_hist, w_hist, odom, dt, gyro, active, steps)
    np.testing.assert_array_equal(v_hist, want_v)
    np.testing.assert_array_equal(w_hist, want_w)
    np.testing.assert_array_equal(steps, np.arange(6) + active)


def test_goal_cadence_masks_are_the_numpy_expressions():
    from ucmesl_cli.estimation.onboard import _cadence

    rng = np.random.default_rng(6)
    n = 40
    h_global = rng.choice([0.2, 0.55, 0.9, np.nan], n)
    done = rng.random(n) < 0.3
    steps = rng.integers(0, 45, n).astype(np.int64)
    steps[:3] = 0  # a step count of 0: (0 - 1) % k is k - 1, as numpy's modulo gives
    out = [np.empty(n, dtype=bool) for _ in range(3)]
    any_wanted, any_due = _cadence(h_global, 0.55, done, steps, 20, 5, *out)
    search = h_global >= 0.55
    wanted = search & ~done & ((steps - 1) % 20 == 0)
    due = ~done & ((steps - 1) % 5 == 0)
    for got, want in zip(out, (search, wanted, due), strict=True):
        np.testing.assert_array_equal(got, want)
    assert (any_wanted, any_due) == (wanted.any(), due.any())
    none = _cadence(h_global, 0.55, np.ones(n, dtype=bool), steps, 20, 5, *out)
    assert none == (False, False) and not out[1].any() and not out[2].any()
