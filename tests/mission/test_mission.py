"""The steppable Mission: reset/step, the safety layer as the last stage, the metrics."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.mission.controllers import (
    ControllerSpec,
    FunctionController,
    build_controller,
)
from ucmesl_cli.mission.episode import random_policy, run_episodes
from ucmesl_cli.mission.mission import Mission, run_mission
from ucmesl_cli.mission.runner import ScenarioSet, make_chunks, run_chunk
from ucmesl_cli.sim.batch import Sensing
from ucmesl_cli.sim.generate import generate_world
from ucmesl_cli.storage.results_file import EPISODE_KEYS

CFG = load_config("smoke", overrides={"episode": {"t_max": 20.0}})


def worlds(n=3, family="rubble"):
    return [generate_world(family, s, CFG) for s in range(n)]


def full_speed(obs, g):
    return np.column_stack([np.full(len(obs), 0.5), np.zeros(len(obs))])


def test_step_before_reset_is_refused():
    w = worlds(1)
    m = Mission(CFG, w, Sensing.for_level(CFG, w, "low"), seed=0)
    with pytest.raises(RuntimeError):
        m.step(np.zeros((1, 2)))


def test_reset_and_step_shapes_and_done():
    w = worlds(2)
    m = Mission(CFG, w, Sensing.for_level(CFG, w, "low"), seed=1)
    obs, g = m.reset()
    assert obs.shape == (2, 132) and g.shape == (2, 8)
    obs, g, done, info = m.step(np.array([[0.2, 0.1], [0.0, 0.0]]))
    assert obs.shape == (2, 132) and done.shape == (2,) and not done.any()
    assert info["action"].shape == (2, 2)
    assert m.t == pytest.approx(CFG.episode.dt)


def test_safety_layer_cannot_be_bypassed_by_the_controller():
    """Whatever a controller asks, the mission drives the safe action."""
    w = worlds(3)
    sensing = Sensing.for_level(CFG, w, "low")
    m = Mission(CFG, w, sensing, seed=2)
    obs, g = m.reset()
    seen_stop = False
    for _ in range(CFG.steps_per_episode):
        from ucmesl_cli.mission.safety import forward_gap

        gap = forward_gap(m.belief.filtered_ranges(m.frame), m.sim.angles, 0.6, 0.4,
                          CFG.safety.d_min)
        hazard = m.belief.hazard.copy()
        obs, g, done, info = m.step(np.tile([[5.0, 3.0]], (3, 1)))
        a = info["action"]
        assert (a[:, 0] <= 0.5 + 1e-12).all() and (np.abs(a[:, 1]) <= 1.0 + 1e-12).all()
        stop = gap < CFG.safety.d_min
        assert (a[stop, 0] == 0.0).all()
        hot = (hazard >= CFG.safety.h_scale) & ~stop
        assert (a[hot, 0] <= 0.5 * (1 - hazard[hot]) + 1e-12).all()
        seen_stop |= bool(stop.any())
        if done.all():
            break
    res = m.results()
    assert seen_stop, "driving flat out for 20 s should meet a wall"
    assert res.metrics["emergency_stop"].sum() > 0
    np.testing.assert_array_equal(
        res.metrics["safety_overrides"],
        res.metrics["emergency_stop"] + res.metrics["hazard_cap"]
        + res.metrics["energy_saving"])


def test_safety_layer_reduces_collisions_of_a_reckless_controller():
    w = worlds(6)
    kw = dict(seed=3)
    on = run_mission(Mission(CFG, w, Sensing.for_level(CFG, w, "none"), safety=True, **kw),
                     FunctionController(full_speed))
    off = run_mission(Mission(CFG, w, Sensing.for_level(CFG, w, "none"), safety=False, **kw),
                      FunctionController(full_speed))
    assert off.metrics["collisions"].sum() > on.metrics["collisions"].sum()
    assert off.metrics["safety_overrides"].sum() == 0


def test_run_episodes_is_run_mission_with_a_function():
    w = worlds(2)
    sensing = Sensing.for_level(CFG, w, "low")
    a = run_episodes(CFG, w, sensing, random_policy(CFG, 4), seed=4)
    b = run_mission(Mission(CFG, w, sensing, seed=4),
                    build_controller(ControllerSpec(kind="random"), CFG, 2))
    for k in ("Q", "rho", "eta", "kappa", "collisions", "steps"):
        np.testing.assert_array_equal(a.metrics[k], b.metrics[k])


def test_run_chunk_returns_every_episode_key_and_is_deterministic():
    sc = ScenarioSet.for_level(CFG, "urban", "medium", 3)
    chunks = make_chunks(CFG, sc, ControllerSpec(kind="random"), seed=7, stream=1)
    a, b = run_chunk(chunks[0]), run_chunk(chunks[0])
    assert set(EPISODE_KEYS) <= set(a)
    for k in EPISODE_KEYS:
        np.testing.assert_array_equal(a[k], b[k])
    assert all(len(a[k]) == len(chunks[0].scenarios) for k in EPISODE_KEYS)


def test_evaluation_scenarios_lie_in_the_evaluation_seed_range():
    sc = ScenarioSet.for_level(CFG, "flood", "high", 4, offset=10)
    assert sc.seeds == [CFG.evaluation.eval_seed_base + 10 + i for i in range(4)]
    train = ScenarioSet.for_training(CFG, 0, 0, 4)
    assert all(s < CFG.evaluation.selector_seed_base for s in train.seeds)
    assert sc.sensing.noise[0] == pytest.approx(max(CFG.degradation.high.range_noise,
                                                       CFG.scenarios.flood.lidar_noise_floor))


def test_a_users_controller_runs_over_a_scenario_set_like_the_built_in_ones():
    """run_controller meets the same worlds and noise as a chunk of the same spec."""
    from ucmesl_cli.mission.controllers import RandomController
    from ucmesl_cli.mission.runner import run_controller

    sc = ScenarioSet.for_level(CFG, "rubble", "low", 2)
    chunk = make_chunks(CFG, sc, ControllerSpec(kind="random"), seed=3, stream=11)[0]
    built_in = run_chunk(chunk)
    mine = run_controller(CFG, RandomController(CFG), sc, seed=3, stream=11)
    for k in ("Q", "rho", "collisions", "coverage", "steps"):
        np.testing.assert_array_equal(mine[k], built_in[k])
    still = run_controller(CFG, lambda obs, g: np.zeros((len(obs), 2)), sc, seed=3, stream=11)
    assert (still["mean_speed"] < 1e-9).all() and still["coverage"].shape == (2,)


def test_scenario_sets_carry_one_sensing_type():
    """A scenario set's conditions are a ``Sensing``: the evaluation level's are
    ``Sensing.for_level`` of its family, the training draws' ``Sensing.from_draws``; subsets
    take their rows."""
    import dataclasses as dc

    sc = ScenarioSet.for_level(CFG, "rubble", "medium", 4)
    ref = Sensing.for_level(CFG, ["rubble"] * 4, "medium")
    assert isinstance(sc.sensing, Sensing) and sc.sensing.outage_rate is None
    for f in dc.fields(Sensing):
        if f.name != "outage_rate":
            np.testing.assert_array_equal(getattr(sc.sensing, f.name), getattr(ref, f.name))
    part = sc.take(np.array([2, 0]))
    np.testing.assert_array_equal(part.sensing.noise, sc.sensing.noise[[2, 0]])
    assert len(sc.subset(1, 3).sensing) == 2
    train = ScenarioSet.for_training(CFG, 0, 0, 3)
    assert isinstance(train.sensing, Sensing) and len(train.sensing) == 3
    assert train.sensing.outage_rate is not None and train.sensing.comms_enabled.dtype == bool
