"""Frontier+PID in whole missions: it explores far more than a robot that stays put or spins."""

from __future__ import annotations

import numpy as np
import pytest

import ucmesl_cli.baselines  # noqa: F401  (registers the frontier-pid kind)
from ucmesl_cli.config import load_config
from ucmesl_cli.mission.controllers import ControllerSpec, FunctionController, build_controller
from ucmesl_cli.mission.mission import Mission, run_mission
from ucmesl_cli.sim.batch import Sensing
from ucmesl_cli.sim.generate import generate_world


def still(obs, g):
    return np.zeros((len(obs), 2))


def spin(obs, g):
    return np.column_stack([np.zeros(len(obs)), np.ones(len(obs))])


def run(cfg, worlds, controller):
    """Final coverage, final H_global (g[:, 1]) and collisions of each episode."""
    mission = Mission(cfg, worlds, Sensing.for_level(cfg, worlds, "low"), seed=7)
    res = run_mission(mission, controller)
    return res.metrics["coverage"], mission.g[:, 1].copy(), res.metrics["collisions"]


def compare(cfg, worlds):
    ctrl = build_controller(ControllerSpec("frontier-pid"), cfg, len(worlds))
    ours = run(cfg, worlds, ctrl)
    refs = [run(cfg, worlds, FunctionController(f)) for f in (still, spin)]
    return ours, refs


def test_frontier_pid_out_explores_standing_still_in_a_short_mission():
    cfg = load_config("smoke", overrides={"episode": {"t_max": 30.0}})
    worlds = [generate_world("rubble", 3, cfg)]
    (cov, h, col), refs = compare(cfg, worlds)
    for ref_cov, ref_h, _ in refs:
        assert cov[0] > ref_cov[0] + 0.05
        assert h[0] < ref_h[0]
    assert col.sum() == 0


@pytest.mark.slow
def test_frontier_pid_explores_rubble_and_urban_worlds():
    cfg = load_config("smoke", overrides={"episode": {"t_max": 120.0}})
    worlds = ([generate_world("rubble", s, cfg) for s in range(3)]
              + [generate_world("urban", s, cfg) for s in range(2)])
    (cov, h, col), refs = compare(cfg, worlds)
    for ref_cov, ref_h, _ in refs:
        assert cov.mean() > ref_cov.mean() + 0.15
        assert (cov > ref_cov).all()
        assert h.mean() < ref_h.mean() - 0.1
        assert (h < ref_h).all()
    assert col.sum() <= 1
