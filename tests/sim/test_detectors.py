"""Victim detectors (Sec. 4.4) and point hazard readings (Sec. 4.5)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ucmesl_cli.config import DetectorConfig, HazardConfig
from ucmesl_cli.sim.detectors import (
    VictimDetectors,
    co2_range,
    hazard_readings,
    thermal_sample_points,
)
from ucmesl_cli.sim.frame import (
    DET_BATCH,
    DET_BEARING,
    DET_COLUMNS,
    DET_CONFIDENCE,
    DET_MODALITY,
    DET_RANGE,
    DET_VICTIM,
    MOD_ACOUSTIC,
    MOD_CO2,
    MOD_THERMAL,
    MOD_VISUAL,
)
from ucmesl_cli.sim.hazards import HazardField
from ucmesl_cli.sim.raster import rasterize_polygons
from ucmesl_cli.sim.world import World, box

SMOKE_LOSS = 0.6
NO_FP = {"thermal_fp": 0.0, "acoustic_fp": 0.0, "visual_fp": 0.0, "co2_fp": 0.0}


def make_world(victims=(), signature=None, smoke=0.0, heat=None, plumes=None, depth=0.0,
               size=(20.0, 20.0), res=0.25, distractors=None, inner=()) -> World:
    """A walled arena with victims (V, 2), distractors (K, 3), inner walls, uniform smoke and
    water depth; every cell off the inner walls is free."""
    w, h = size
    walls = [box(0, 0, w, 0.1), box(0, h - 0.1, w, h), box(0, 0, 0.1, h), box(w - 0.1, 0, w, h)]
    victims = np.asarray(victims, dtype=float).reshape(-1, 2)
    sig = np.ones((len(victims), 3)) if signature is None else np.asarray(signature, float)
    grid = (int(round(h / res)), int(round(w / res)))
    walls += list(inner)
    free = ~rasterize_polygons(list(inner), (int(round(h / 0.1)), int(round(w / 0.1))), 0.1)
    return World(
        family="rubble", seed=0, size=size, obstacles=walls,
        obstacle_kind=np.zeros(len(walls), dtype=int),
        obstacle_reflective=np.zeros(len(walls), dtype=bool), free_mask=free,
        distractors=np.zeros((0, 3)) if distractors is None else np.asarray(distractors, float),
        start_pose=np.array([1.0, 1.0, 0.0]), victims=victims, victim_signature=sig,
        rooms=np.zeros((0, 4)), doorways=np.zeros((0, 4)),
        heat_pockets=np.zeros((0, 4)) if heat is None else np.asarray(heat, float),
        unstable_zones=np.zeros((0, 4)),
        plumes=np.zeros((0, 4)) if plumes is None else np.asarray(plumes, float),
        water_res=res, water_depth=np.full(grid, depth), smoke=np.full(grid, smoke))


def run_decisions(det: VictimDetectors, poses, los, decisions: int, active=None) -> np.ndarray:
    """Call detect once per decision period; all rows stacked."""
    active = np.ones(det.n, dtype=bool) if active is None else active
    rows = [det.detect(poses, k * det.period, los, active) for k in range(decisions)]
    return np.concatenate(rows)


def rate(rows: np.ndarray, modality: int, trials: int, victim: int | None = None) -> float:
    sel = rows[:, DET_MODALITY] == modality
    if victim is not None:
        sel &= rows[:, DET_VICTIM] == victim
    return np.count_nonzero(sel) / trials


def binomial_tol(p: float, n: int) -> float:
    return 4 * np.sqrt(p * (1 - p) / n) + 1e-9


def no_fp(**extra) -> DetectorConfig:
    """Config with every FP off (plus overrides), so every row is a true detection."""
    return dataclasses.replace(DetectorConfig(), **{**NO_FP, **extra})


def test_false_positives_come_from_distractors_at_the_modality_rate_times_fp_scale():
    cfg = DetectorConfig()
    n, decisions = 40, 400
    # One distractor of each modality 2 m ahead of the robot (acoustic and CO2 at 1 m).
    dis = [[4.0, 2.0, MOD_THERMAL], [2.0, 3.0, MOD_ACOUSTIC], [4.0, 2.2, MOD_VISUAL],
           [3.0, 2.0, MOD_CO2]]
    worlds = [make_world(victims=[[19.0, 19.0]], signature=[[0.0, 0.0, 0.0]],
                         distractors=dis)] * n
    scale = np.repeat([0.5, 2.0], n // 2)
    det = VictimDetectors(worlds, cfg, HazardConfig(), scale, SMOKE_LOSS,
                          np.random.default_rng(0))
    poses = np.tile([2.0, 2.0, 0.0], (n, 1))
    rows = run_decisions(det, poses, np.ones((n, 5), bool), decisions)
    assert np.all(rows[:, DET_VICTIM] == -1)
    fp = {MOD_THERMAL: cfg.thermal_fp, MOD_ACOUSTIC: cfg.acoustic_fp * (1 - 1 / cfg.acoustic_range),
          MOD_VISUAL: cfg.visual_fp, MOD_CO2: cfg.co2_fp}
    for mod, base in fp.items():
        for s in (0.5, 2.0):
            sub = rows[np.isin(rows[:, DET_BATCH], np.flatnonzero(scale == s))]
            trials = decisions * n // 2
            p = min(base * s, 1.0)
            assert rate(sub, mod, trials) == pytest.approx(p, abs=binomial_tol(p, trials))
    thermal = rows[rows[:, DET_MODALITY] == MOD_THERMAL]
    # Measured at the distractor, with the detections' own noise.
    assert np.abs(np.median(thermal[:, DET_RANGE]) - 2.0) < 0.1
    assert np.abs(np.median(thermal[:, DET_BEARING])) < 0.05
    assert np.all((rows[:, DET_CONFIDENCE] >= 0) & (rows[:, DET_CONFIDENCE] <= 1))
    # Without sight of them, thermal, visual and CO2 distractors fool nothing.
    hidden = run_decisions(det, poses, np.zeros((n, 5), bool), 100)
    assert set(hidden[:, DET_MODALITY].astype(int).tolist()) <= {MOD_ACOUSTIC}


def test_no_false_positive_without_distractors():
    cfg = dataclasses.replace(DetectorConfig(), thermal_fp=1.0, acoustic_fp=1.0, visual_fp=1.0,
                              co2_fp=1.0)
    n = 10
    worlds = [make_world(victims=[[19.0, 19.0]], signature=[[0.0, 0.0, 0.0]])] * n
    det = VictimDetectors(worlds, cfg, HazardConfig(), np.ones(n), SMOKE_LOSS,
                          np.random.default_rng(0))
    rows = run_decisions(det, np.tile([2.0, 2.0, 0.0], (n, 1)), np.ones((n, 1), bool), 50)
    assert len(rows) == 0


def visual_rate(distance: float, los: bool = True, heading: float = 0.0, smoke: float = 0.0,
                n: int = 20, decisions: int = 200) -> float:
    cfg = no_fp()
    world = make_world(victims=[[5.0 + distance, 10.0]], signature=[[0.0, 0.0, 0.0]],
                       smoke=smoke)
    det = VictimDetectors([world] * n, cfg, HazardConfig(), np.ones(n), SMOKE_LOSS,
                          np.random.default_rng(1))
    poses = np.tile([5.0, 10.0, heading], (n, 1))
    rows = run_decisions(det, poses, np.full((n, 1), los), decisions)
    return rate(rows, MOD_VISUAL, n * decisions, victim=0)


def test_visual_true_positive_rate_in_clean_air():
    cfg = DetectorConfig()
    trials = 20 * 200
    for d in (1.0, 3.0, 4.9):
        assert visual_rate(d) == pytest.approx(cfg.visual_tp,
                                               abs=binomial_tol(cfg.visual_tp, trials))
    assert visual_rate(cfg.visual_range + 0.2) == 0.0
    assert visual_rate(3.0, los=False) == 0.0
    assert visual_rate(3.0, heading=np.pi) == 0.0  # behind the camera


def test_smoke_degrades_visual_detection():
    cfg = DetectorConfig()
    expected = cfg.visual_tp * (1 - SMOKE_LOSS)
    assert visual_rate(3.0, smoke=1.0) == pytest.approx(expected,
                                                        abs=binomial_tol(expected, 4000))


def test_thermal_needs_temperature_elevation_and_line_of_sight():
    cfg = no_fp()
    hz = HazardConfig()
    hot = cfg.thermal_delta_t / hz.victim_temp_delta * 1.5
    cold = cfg.thermal_delta_t / hz.victim_temp_delta * 0.5
    world = make_world(victims=[[8.0, 10.0], [8.0, 11.0]],
                       signature=[[hot, 0.0, 0.0], [cold, 0.0, 0.0]])
    n, decisions = 20, 200
    det = VictimDetectors([world] * n, cfg, hz, np.ones(n), SMOKE_LOSS, np.random.default_rng(2))
    poses = np.tile([5.0, 10.0, 0.0], (n, 1))
    rows = run_decisions(det, poses, np.ones((n, 2), bool), decisions)
    trials = n * decisions
    assert rate(rows, MOD_THERMAL, trials, 0) == pytest.approx(
        cfg.thermal_tp, abs=binomial_tol(cfg.thermal_tp, trials))
    assert rate(rows, MOD_THERMAL, trials, 1) == 0.0
    blocked = run_decisions(det, poses, np.zeros((n, 2), bool), 50)
    assert rate(blocked, MOD_THERMAL, n * 50) == 0.0


def test_acoustic_is_omnidirectional_attenuated_by_walls_and_falls_with_range():
    cfg = no_fp()
    n, decisions = 20, 300
    trials = n * decisions

    def acoustic(distance: float, los: bool) -> float:
        world = make_world(victims=[[10.0 - distance, 10.0]], signature=[[0.0, 1.0, 0.0]])
        det = VictimDetectors([world] * n, cfg, HazardConfig(), np.ones(n), SMOKE_LOSS,
                              np.random.default_rng(3))
        rows = run_decisions(det, np.tile([10.0, 10.0, 0.0], (n, 1)), np.full((n, 1), los),
                             decisions)
        return rate(rows, MOD_ACOUSTIC, trials, 0)

    near, near_wall = acoustic(2.0, True), acoustic(2.0, False)  # victim behind the robot
    expected = cfg.acoustic_tp * (1 - 2.0 / cfg.acoustic_range)
    assert near == pytest.approx(expected, abs=binomial_tol(expected, trials))
    occluded = expected * cfg.acoustic_occluded
    assert near_wall == pytest.approx(occluded, abs=binomial_tol(occluded, trials))
    assert acoustic(6.0, True) < near
    assert acoustic(cfg.acoustic_range + 0.5, True) == 0.0


def test_co2_points_at_the_strongest_source():
    cfg = no_fp()
    n = 10
    world = make_world(victims=[[10.0, 11.0], [10.0, 7.0]], signature=[[0, 0, 1.0], [0, 0, 1.0]])
    det = VictimDetectors([world] * n, cfg, HazardConfig(), np.ones(n), SMOKE_LOSS,
                          np.random.default_rng(4))
    rows = run_decisions(det, np.tile([10.0, 10.0, 0.0], (n, 1)), np.zeros((n, 2), bool), 100)
    co2 = rows[rows[:, DET_MODALITY] == MOD_CO2]
    assert len(co2) == n * 100  # 1 m from a unit source: always above threshold
    assert np.all(co2[:, DET_VICTIM] == 0)
    err = co2[:, DET_BEARING] - np.pi / 2
    assert np.std(err) == pytest.approx(cfg.bearing_noise, rel=0.15)
    far = run_decisions(det, np.tile([2.0, 2.0, 0.0], (n, 1)), np.zeros((n, 2), bool), 50)
    assert not np.any(far[:, DET_MODALITY] == MOD_CO2)
    assert co2_range(cfg) > 1.0


def test_co2_spreads_through_free_space_not_through_walls():
    cfg = no_fp()
    n = 10
    # A wall between robot and victim, 1 m away in a straight line; the way round is long.
    wall = box(9.9, 0.0, 10.1, 19.0)
    world = make_world(victims=[[10.6, 5.0]], signature=[[0, 0, 1.0]], inner=[wall])
    det = VictimDetectors([world] * n, cfg, HazardConfig(), np.ones(n), SMOKE_LOSS,
                          np.random.default_rng(4))
    behind = run_decisions(det, np.tile([9.6, 5.0, 0.0], (n, 1)), np.zeros((n, 1), bool), 50)
    assert not np.any(behind[:, DET_MODALITY] == MOD_CO2)
    det.restart(np.arange(det.n))
    same_room = run_decisions(det, np.tile([11.6, 5.0, 0.0], (n, 1)), np.zeros((n, 1), bool),
                              50)
    assert np.count_nonzero(same_room[:, DET_MODALITY] == MOD_CO2) == n * 50


def test_measured_range_noise():
    cfg = no_fp()
    n = 20
    world = make_world(victims=[[8.0, 10.0]], signature=[[0, 0, 0]])
    det = VictimDetectors([world] * n, cfg, HazardConfig(), np.ones(n), SMOKE_LOSS,
                          np.random.default_rng(5))
    rows = run_decisions(det, np.tile([5.0, 10.0, 0.0], (n, 1)), np.ones((n, 1), bool), 200)
    rel = rows[:, DET_RANGE] / 3.0 - 1.0
    assert np.std(rel) == pytest.approx(cfg.range_noise_frac, rel=0.1)
    assert abs(np.mean(rel)) < 0.01


def test_decisions_happen_at_the_configured_rate():
    cfg = dataclasses.replace(DetectorConfig(), thermal_fp=1.0)
    world = make_world(victims=[[15, 15]], distractors=[[4.0, 2.0, MOD_THERMAL]])
    det = VictimDetectors([world] * 3, cfg, HazardConfig(), np.ones(3),
                          SMOKE_LOSS, np.random.default_rng(6))
    poses = np.tile([2.0, 2.0, 0.0], (3, 1))
    outputs = [det.detect(poses, 0.1 * k, np.array([[False, True]] * 3), np.ones(3, bool))
               for k in range(1, 101)]
    nonempty = [k for k, out in enumerate(outputs, start=1) if len(out)]
    assert len(nonempty) == round(10.0 * cfg.rate_hz)
    assert np.all(np.diff(nonempty) == round(1 / (0.1 * cfg.rate_hz)))
    assert all(out.shape == (0, DET_COLUMNS) for out in outputs if not len(out))


def test_inactive_episodes_and_padding():
    cfg = dataclasses.replace(DetectorConfig(), thermal_fp=1.0, acoustic_fp=1.0)
    worlds = [make_world(victims=[[6.0, 10.0]]), make_world(victims=[[6, 10], [7, 10], [5, 12]]),
              make_world(victims=[[6.0, 10.0]])]
    det = VictimDetectors(worlds, cfg, HazardConfig(), np.ones(3), SMOKE_LOSS,
                          np.random.default_rng(7))
    assert det.victims.shape == (3, 3, 2) and np.isnan(det.victims[0, 1:]).all()
    active = np.array([True, True, False])
    rows = run_decisions(det, np.tile([5.0, 10.0, 0.0], (3, 1)), np.ones((3, 3), bool), 30,
                         active)
    assert not np.any(rows[:, DET_BATCH] == 2)
    for b in (0, 1):
        sub = rows[rows[:, DET_BATCH] == b]
        assert np.all(sub[:, DET_VICTIM] < det.n_victims[b])
        assert np.any(sub[:, DET_VICTIM] >= 0)
    with pytest.raises(ValueError, match="los"):
        det.restart(np.arange(det.n))
        det.detect(np.zeros((3, 3)), 100.0, np.ones((3, 2), bool), active)


def test_rows_sorted_and_same_seed_same_detections():
    cfg = dataclasses.replace(DetectorConfig(), thermal_fp=0.5, acoustic_fp=0.5)
    worlds = [make_world(victims=[[6.0, 10.0]])] * 4
    outs = []
    for _ in range(2):
        det = VictimDetectors(worlds, cfg, HazardConfig(), np.ones(4), SMOKE_LOSS,
                              np.random.default_rng(8))
        outs.append(det.detect(np.tile([5.0, 10.0, 0.0], (4, 1)), 0.0, np.ones((4, 1), bool),
                               np.ones(4, bool)))
    np.testing.assert_array_equal(outs[0], outs[1])
    key = outs[0][:, DET_BATCH] * 10 + outs[0][:, DET_MODALITY]
    assert np.all(np.diff(key) >= 0)


def test_hazard_readings_thermal_gas_water():
    cfg = DetectorConfig()
    hz = HazardConfig()
    worlds = [make_world(heat=[[7.0, 10.0, 1.5, 0.8]], plumes=[[5.0, 10.0, 0.5, 0.0]],
                         depth=0.12)] * 2
    field = HazardField.from_worlds(worlds, hz)
    poses = np.array([[5.0, 10.0, 0.0], [5.0, 10.0, np.pi / 2]])
    angles = np.linspace(-np.pi / 2, np.pi / 2, 180)
    lidar = np.full((2, 180), np.inf)
    lidar[1] = 1.5  # a wall 1.5 m away all around the second robot
    thermal, gas, water = hazard_readings(field, poses, 0.0, lidar, angles, cfg,
                                          np.random.default_rng(9))
    samples = thermal_sample_points(cfg)
    assert thermal.shape == (2, len(samples), 3)
    assert np.isfinite(thermal[0]).all()
    c, s = np.cos(samples[:, 0]), np.sin(samples[:, 0])
    np.testing.assert_allclose(thermal[0, :, 0], samples[:, 1] * c)
    np.testing.assert_allclose(thermal[0, :, 1], samples[:, 1] * s)
    world_pts = poses[0, :2] + thermal[0, :, :2]  # heading 0: robot frame = world axes
    np.testing.assert_allclose(thermal[0, :, 2], field.components_at(0, world_pts, 0.0)["heat"])
    assert thermal[0, :, 2].max() > 0.5
    hidden = samples[:, 1] > 1.5
    assert np.isnan(thermal[1, hidden]).all() and np.isfinite(thermal[1, ~hidden]).all()
    np.testing.assert_allclose(water, 0.12)
    readings = np.array([hazard_readings(field, poses, 0.0, lidar, angles, cfg,
                                         np.random.default_rng(k))[1] for k in range(300)])
    assert np.mean(readings) == pytest.approx(0.5, abs=0.01)
    assert np.std(readings) == pytest.approx(cfg.gas_noise, rel=0.15)


def test_confidence_depends_only_on_modality_and_measured_range():
    cfg = dataclasses.replace(DetectorConfig(), thermal_fp=0.5, acoustic_fp=0.5, visual_fp=0.5,
                              co2_fp=0.5)
    n = 10
    world = make_world(victims=[[6.0, 10.0]], distractors=[[7.0, 10.5, MOD_THERMAL],
                                                           [5.0, 12.0, MOD_ACOUSTIC]])
    det = VictimDetectors([world] * n, cfg, HazardConfig(), np.ones(n), SMOKE_LOSS,
                          np.random.default_rng(10))
    rows = run_decisions(det, np.tile([5.0, 10.0, 0.0], (n, 1)), np.ones((n, 3), bool), 50)
    assert np.any(rows[:, DET_VICTIM] == -1) and np.any(rows[:, DET_VICTIM] == 0)
    np.testing.assert_array_equal(
        rows[:, DET_CONFIDENCE], det.confidence(rows[:, DET_MODALITY], rows[:, DET_RANGE]))


def _reference_readings(field, poses, t, lidar_true, angles, cfg, rng, rows=None, out=None):
    """hazard_readings as array code (the definition the compiled assembly must equal)."""
    samples = thermal_sample_points(cfg)
    local = np.zeros((samples.shape[0] + 1, 2))
    local[:-1, 0] = samples[:, 1] * np.cos(samples[:, 0])
    local[:-1, 1] = samples[:, 1] * np.sin(samples[:, 0])
    wrapped = (angles[None, :] - samples[:, :1] + np.pi) % (2 * np.pi) - np.pi
    ray = np.argmin(np.abs(wrapped), axis=1)
    m = samples.shape[0]
    values = field.evaluate_local(poses, local, t, rows=rows)
    thermal = np.empty((values.shape[0], m, 3))
    thermal[:, :, :2] = local[:m]
    thermal[:, :, 2] = values[:, :m, 0]
    thermal[samples[None, :, 1] > (lidar_true if rows is None else lidar_true[rows])[:, ray]] = (
        np.nan)
    gas = np.clip(values[:, m, 1] + cfg.gas_noise * rng.standard_normal(None, rows=rows), 0, 1)
    water = values[:, m, 4].copy()
    if rows is None:
        return thermal, gas, water
    full = tuple(np.array(a, copy=True) for a in out)
    for whole, part in zip(full, (thermal, gas, water), strict=True):
        whole[rows] = part
    return full


@pytest.mark.parametrize("n", [1, 16])
def test_hazard_readings_equal_their_array_definition_bit_for_bit(n):
    from ucmesl_cli.streams import RowStreams

    cfg, rng = DetectorConfig(), np.random.default_rng(n)
    worlds = [make_world(heat=[[rng.uniform(2, 18), rng.uniform(2, 18), 1.5, 0.9]],
                         plumes=[[10.0, 10.0, 1.0, 0.0]], depth=0.1 * (b % 3))
              for b in range(n)]
    field = HazardField.from_worlds(worlds, HazardConfig())
    angles = np.linspace(-np.pi / 2, np.pi / 2, 180)
    got_rng = RowStreams(np.arange(n, dtype=np.uint64) + 1, 3)
    want_rng = RowStreams(np.arange(n, dtype=np.uint64) + 1, 3)
    previous, gas_read = None, False
    for step in range(6):
        poses = np.column_stack([rng.uniform(1, 19, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
        lidar = rng.choice([0.3, 1.0, 2.5, np.inf, np.nan], (n, 180))
        t = rng.uniform(0, 100, n)
        rows = None if previous is None or step % 2 else np.flatnonzero(rng.random(n) < 0.6)
        got = hazard_readings(field, poses, t, lidar, angles, cfg, got_rng, rows=rows,
                              out=previous)
        want = _reference_readings(field, poses, t, lidar, angles, cfg, want_rng, rows=rows,
                                   out=previous)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
        previous, gas_read = got, gas_read or bool((got[1] > 0).any())
    assert np.isnan(previous[0]).any() and np.isfinite(previous[0]).any() and gas_read


def test_path_distance_is_the_geodesic_lookup():
    from ucmesl_cli.sim import geodesic

    wall = box(9.9, 0.0, 10.1, 15.0)
    worlds = [make_world(victims=[[5.0, 5.0], [15.0, 5.0]], inner=[wall]),
              make_world(), make_world(victims=[[3.0, 17.0]])]
    det = VictimDetectors(worlds, DetectorConfig(), HazardConfig(), np.ones(3), 0.5,
                          np.random.default_rng(0))
    rng = np.random.default_rng(1)
    for _ in range(20):
        poses = np.column_stack([rng.uniform(-1, 21, (3, 2)), np.zeros(3)])
        rows = np.flatnonzero(rng.random(3) < 0.7)
        got = det._path_distance(poses, rows)
        want = np.full((rows.size, det.victims.shape[1]), np.inf)
        for i, b in enumerate(rows):
            if worlds[b].n_victims:
                dist, cres = worlds[b].victim_paths()
                want[i, :worlds[b].n_victims] = geodesic.lookup(dist, cres, poses[b:b + 1, :2])[0]
        np.testing.assert_array_equal(got, want)
