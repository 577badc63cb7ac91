"""The simulated mission scores what controllers do (calibration, docs/deviations.md).

Each test runs the real episode engine with a reference controller
(``ucmesl_cli.mission.reference``) and pins one calibrated behaviour.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.system.conftest import mission_config, open_room
from ucmesl_cli.estimation.onboard import OnboardEstimator, episode_specs
from ucmesl_cli.layout import G_INDEX
from ucmesl_cli.mission.episode import run_episodes
from ucmesl_cli.mission.reference import driver_policy, explorer_policy, spin_policy
from ucmesl_cli.sim.batch import HAZARD, BatchSim, Sensing
from ucmesl_cli.sim.frame import DET_COLUMNS, DET_CONFIDENCE, DET_MODALITY, DET_RANGE, MOD_THERMAL
from ucmesl_cli.sim.generate import generate_world


def recording(policy, key: str):
    """``policy`` that also keeps the per-step g_t entry ``key`` of the live episodes."""
    seen: list[np.ndarray] = []

    def act(obs, g, frame):
        seen.append(np.where(frame.done, np.nan, g[:, G_INDEX[key]]))
        return policy(obs, g, frame)
    return act, seen


def test_a_robot_that_stays_put_confirms_nothing():
    # Victims are in other rooms; clutter fools one modality at a time (Sec. 5.2.2).
    cfg = mission_config(120.0)
    worlds = [generate_world("rubble", 2_000_000_000 + i, cfg) for i in range(4)]
    res = run_episodes(cfg, worlds, Sensing.for_level(cfg, worlds, "high"), spin_policy(),
                       seed=7)
    assert res.metrics["false_confirmations"].sum() == 0
    assert res.metrics["victims"].sum() == 0


def test_near_misses_do_not_depend_on_the_sensing_level_in_open_space():
    # Nothing within 4 m: a near miss could only come from LiDAR noise.
    cfg = mission_config(30.0)
    worlds = [open_room(cfg) for _ in range(4)]
    counts = {}
    for level in ("none", "high"):
        res = run_episodes(cfg, worlds, Sensing.for_level(cfg, worlds, level), spin_policy(),
                           seed=3)
        counts[level] = res.metrics["near_misses"]
    assert counts["none"].sum() == 0
    assert counts["high"].sum() == 0


def test_flood_episodes_do_not_end_on_water_alone():
    # A budget scaled to the short horizon: water depth alone would use it up.
    cfg = mission_config(100.0, episode={"hazard_budget": 15.0, "stuck_time": 30.0})
    worlds = [generate_world("flood", 2_000_000_000 + i, cfg) for i in range(4)]
    res = run_episodes(cfg, worlds, Sensing.for_level(cfg, worlds, "low"), driver_policy(),
                       seed=5)
    assert (res.metrics["termination"] == HAZARD).sum() <= 1


def test_h_t_reaches_h_crit_in_a_strong_heat_pocket():
    cfg = mission_config(40.0)
    # The broadest and hottest pocket of the rubble family.
    radius = cfg.scenarios.rubble.heat_radius[1]
    peak = cfg.scenarios.rubble.heat_intensity[1]
    world = open_room(cfg, width=14.0, height=14.0, start=(7.0, 7.0, 0.0),
                      heat_pockets=[[7.0, 7.0, radius, peak]])
    policy, h = recording(spin_policy(), "hazard")
    run_episodes(cfg, [world], Sensing.for_level(cfg, [world], "none"), policy, seed=1)
    assert np.nanmax(np.array(h)) >= cfg.selector.h_crit


def test_victim_likelihood_falls_without_detections():
    cfg = mission_config(20.0)
    world = open_room(cfg)
    sim = BatchSim(cfg, [world], sensing=Sensing.for_level(cfg, [world], "low"), seed=0)
    robot = OnboardEstimator(cfg, episode_specs(cfg, sim.worlds, sim.sensing), sim.angles,
                             seed=0)
    frame = sim.reset()
    robot.update(frame, ~sim.done)
    # One thermal detection 2 m ahead raises v there.
    det = np.zeros((1, DET_COLUMNS))
    det[0, DET_MODALITY], det[0, DET_RANGE], det[0, DET_CONFIDENCE] = MOD_THERMAL, 2.0, 0.85
    robot.victims.update(robot.est_pose, det)
    before = robot.victims.v_max(robot.est_pose, radius=3.0)[0]
    for _ in range(100):
        frame = sim.step(np.zeros((1, 2)))
        robot.update(frame, ~sim.done)
    after = robot.victims.v_max(robot.est_pose, radius=3.0)[0]
    assert before > 2 * cfg.maps.victim_prior
    assert after < 0.5 * before


def test_pose_uncertainty_feature_spans_its_range_and_rises_with_degradation():
    cfg = mission_config(60.0, episode={"stuck_time": 30.0})
    worlds = [generate_world(f, 2_000_000_000 + i, cfg) for f in ("rubble", "flood")
              for i in range(3)]
    final = {}
    for level in ("none", "high"):
        policy, tr = recording(driver_policy(), "pose_trace")
        run_episodes(cfg, worlds, Sensing.for_level(cfg, worlds, level), policy, seed=2)
        final[level] = np.nanmax(np.array(tr), axis=0)
    assert final["high"].mean() > final["none"].mean()
    assert final["high"][3:].mean() - final["none"][:3].mean() > 0.3


@pytest.mark.slow
def test_an_explorer_brings_h_global_under_the_search_threshold():
    cfg = mission_config(600.0, episode={"stuck_time": 30.0})
    worlds = [generate_world(f, 2_000_000_000 + i, cfg) for f in ("rubble", "flood", "urban")
              for i in range(2)]
    policy, h = recording(explorer_policy(), "h_global")
    # What is pinned is the map: can exploring bring H_global down? The safety layer is off, as
    # in the calibration probes; behind it this simple explorer, which steers at its goal
    # whatever is in the way, stalls in clutter (docs/calibration.md).
    run_episodes(cfg, worlds, Sensing.for_level(cfg, worlds, "low"), policy, seed=4,
                 safety=False)
    lowest = np.nanmin(np.array(h), axis=0)
    fam = np.array([w.family for w in worlds])
    for f in ("rubble", "flood", "urban"):
        assert lowest[fam == f].min() < cfg.selector.h_search, f


def test_reference_controllers_run_through_the_chunk_runner():
    """The registered kinds are the reference policies: a still robot never moves."""
    from ucmesl_cli.config import load_config
    from ucmesl_cli.mission.controllers import ControllerSpec
    from ucmesl_cli.mission.runner import ScenarioSet, make_chunks, run_chunk

    cfg = load_config("smoke")
    sc = ScenarioSet.for_level(cfg, "rubble", "low", 2)
    still = run_chunk(make_chunks(cfg, sc, ControllerSpec(kind="still"), seed=0, stream=0)[0])
    spin = run_chunk(make_chunks(cfg, sc, ControllerSpec(kind="spin", params={"omega": 0.8}),
                                 seed=0, stream=0)[0])
    assert (still["mean_speed"] < 1e-9).all()
    assert (spin["mean_speed"] < 1e-9).all() and (spin["S_energy"] > still["S_energy"]).all()


def test_negative_evidence_does_not_cross_a_wall():
    # A wall 1.5 m ahead of a robot that never detects anything: the cells in front of it lose
    # victim likelihood, the cells behind it (as far away as the thermal and visual ranges
    # reach) keep nearly all of theirs: only the acoustic sensor hears through walls, weakly.
    cfg = mission_config(20.0)
    world = open_room(cfg, width=12.0, height=10.0, start=(4.0, 5.0, 0.0),
                      walls=[(5.5, 0.15, 5.7, 9.85)])
    sim = BatchSim(cfg, [world], sensing=Sensing.for_level(cfg, [world], "none"), seed=0)
    robot = OnboardEstimator(cfg, episode_specs(cfg, sim.worlds, sim.sensing), sim.angles,
                             seed=0)
    frame = sim.reset()
    robot.update(frame, ~sim.done)
    for _ in range(100):
        frame = sim.step(np.zeros((1, 2)))
        robot.update(frame, ~sim.done)
    prior = np.log(cfg.maps.victim_prior / (1 - cfg.maps.victim_prior))
    res = robot.victims.res
    drop = {name: prior - robot.victims.log_odds[0, int(5.0 / res), int(x / res)]
            for name, x in (("front", 5.0), ("behind", 6.5), ("farther", 8.0))}
    assert drop["front"] > 0.3
    assert 0.0 <= drop["behind"] < 0.2 * drop["front"]
    assert 0.0 <= drop["farther"] < 0.2 * drop["front"]


def test_a_real_victim_confirmed_through_a_drifting_map_is_found_not_false():
    # The robot's pose estimate is 2.5 m off (a stand-in for the drift of a long flood or
    # urban mission) while it watches a victim 2.5 m ahead: the place in its map lands 2.5 m
    # from the victim, the place relative to the robot does not. The metrics count the victim
    # as found, not as a false confirmation.
    from ucmesl_cli.estimation.victims import match_confirmations
    from ucmesl_cli.mission.controllers import FunctionController
    from ucmesl_cli.mission.mission import MATCH_RADIUS, Mission, run_mission

    n = 3
    cfg = mission_config(20.0)
    worlds = [open_room(cfg, start=(3.0, 5.0, 0.0), victims=[[5.5, 5.0]]) for _ in range(n)]
    mission = Mission(cfg, worlds, Sensing.for_level(cfg, worlds, "none"), seed=4)
    slam_step = mission.belief.slam.step

    def drifted_step(*args, **kwargs):
        est, *rest = slam_step(*args, **kwargs)
        return (est + np.array([0.0, 2.5, 0.0]), *rest)

    mission.belief.slam.step = drifted_step
    res = run_mission(mission, FunctionController(lambda obs, g: np.zeros((n, 2))))
    in_map = match_confirmations(mission.belief.confirmed, [w.victims for w in worlds],
                                 MATCH_RADIUS)
    assert (in_map.n_false >= 1).all()  # the map places are off
    assert (res.metrics["victims"] == 1).all()
    assert (res.metrics["false_confirmations"] == 0).all()
