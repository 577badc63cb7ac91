"""Per-slot reset of the onboard estimator and the Mission; the estimator reads no simulator."""

from __future__ import annotations

import ast
import inspect

import numpy as np

import ucmesl_cli.estimation.onboard as robot_module
from tests.sim.helpers import open_loop_actions
from ucmesl_cli.config import load_config
from ucmesl_cli.estimation.onboard import EpisodeSpec, OnboardEstimator, episode_specs
from ucmesl_cli.sim.batch import BatchSim, Sensing
from ucmesl_cli.sim.generate import generate_world

CFG = load_config("smoke", overrides={"episode": {"t_max": 60.0}})


def _actions(steps, n, seed=0):
    return open_loop_actions(steps, n, seed, v=(0.1, 0.5), omega=(-0.6, 0.6))


def test_the_estimator_module_does_not_know_the_simulator():
    tree = ast.parse(inspect.getsource(robot_module))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert "ucmesl_cli.sim.batch" not in imported
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    names |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert not names & {"BatchSim", "sim", "current_dynamic_segments", "scene"}
    params = inspect.signature(OnboardEstimator.__init__).parameters
    assert "sim" not in params and "specs" in params


def test_the_estimator_runs_on_frames_and_specs_alone():
    worlds = [generate_world("rubble", s, CFG) for s in range(2)]
    sensing = Sensing.for_level(CFG, worlds, "low")
    sim = BatchSim(CFG, worlds, sensing=sensing, seed=0)
    specs = episode_specs(CFG, worlds, sensing)
    assert all(isinstance(s, EpisodeSpec) for s in specs)
    est = OnboardEstimator(CFG, specs, sim.angles, seed=0)
    assert not any(isinstance(v, BatchSim) for v in vars(est).values())
    frame = sim.reset()
    est.update(frame, ~frame.done)
    for a in _actions(20, 2):
        obs, g = est.features(frame)
        assert np.isfinite(obs).all() and np.isfinite(g).all()
        active = ~sim.done
        frame = sim.step(a)
        est.update(frame, active)
    assert (est.occ.logodds != 0).any(axis=(1, 2)).all()


def test_estimator_reset_slots_clears_only_those_rows():
    worlds = [generate_world("urban", s, CFG) for s in range(2)]
    sensing = Sensing.for_level(CFG, worlds, "medium")
    sim = BatchSim(CFG, worlds, sensing=sensing, seed=1)
    est = OnboardEstimator(CFG, episode_specs(CFG, worlds, sensing), sim.angles, seed=1)
    frame = sim.reset()
    est.update(frame, ~frame.done)
    for a in _actions(80, 2, seed=4):
        est.features(frame)
        active = ~sim.done
        frame = sim.step(a)
        est.update(frame, active)
    kept = {name: np.array(getattr(est.occ, name)[0], copy=True)
            for name in ("logodds", "cell_h")}
    kept_pose = est.est_pose[0].copy()
    kept_graph = est.slam.kf_count[0]
    new = generate_world("rubble", 7, CFG)
    spec = episode_specs(CFG, [new], Sensing.for_level(CFG, [new], "none"))[0]
    est.reset_slots([1], [spec], [3])
    ny, nx = new.free_mask.shape
    assert tuple(est.occ.shapes[1]) == (ny, nx)
    assert not est.occ.logodds[1].any()
    np.testing.assert_array_equal(est.est_pose[1], new.start_pose)
    assert est.slam.kf_count[1] == 1 and est.slam.loop_closures[1] == 0
    assert np.all(est.victims.v[1] == est.victims.prior)
    assert not est.hazmap.thermal[1].any() and est.hazmap.n_samples[1] == 0
    assert all(c[0] != 1 for c in est.confirmed)
    assert est.max_range[1] == spec.lidar_max_range == 10.0 != est.max_range[0]
    assert est.lidar_noise[1] == spec.lidar_noise
    assert est.slot_steps[1] == 0 and not est.v_hist[1].any()
    for name, before in kept.items():
        np.testing.assert_array_equal(getattr(est.occ, name)[0, :before.shape[0],
                                                              :before.shape[1]], before)
    np.testing.assert_array_equal(est.est_pose[0], kept_pose)
    assert est.slam.kf_count[0] == kept_graph
