"""A goal-follower with a wall-avoider reaches its goals in every family (Sec. 5.1, 5.4.4).

The explorer reference turns toward o_t's goal direction whenever the way ahead is open. With
a goal straight at the target, through walls, it ended 4 of these 12 missions (rubble 2,
urban 2) by the stuck rule; along a grid path to a reachable target it ends none.
"""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.layout import OBS_SLICES
from ucmesl_cli.mission.controllers import FunctionController
from ucmesl_cli.mission.episode import run_mission
from ucmesl_cli.mission.mission import Mission
from ucmesl_cli.mission.reference import explorer_policy
from ucmesl_cli.sim.batch import STUCK, Sensing
from ucmesl_cli.sim.generate import generate_world

FAMILIES = ("rubble", "flood", "urban")


@pytest.mark.slow
def test_an_explorer_reaches_its_goals_in_every_family():
    cfg = load_config("quick", overrides={"episode": {"t_max": 300.0}})
    worlds = [generate_world(f, 3_000_000_000 + i, cfg) for f in FAMILIES for i in range(4)]
    mission = Mission(cfg, worlds, Sensing.for_level(cfg, worlds, "low"), seed=11)
    policy = explorer_policy()
    n = len(worlds)
    # Steps with a goal, and 2 s spans that start with one: does the robot move on (it
    # drives 0.8 m in 2 s, the goal's look-ahead) or stall?
    goal_steps = np.zeros(n)
    aims: list[tuple[np.ndarray, np.ndarray]] = []
    reached = np.zeros(n)
    tried = np.zeros(n)

    def act(obs, g, m):
        live = ~m.frame.done
        goal = obs[:, OBS_SLICES["goal"]]
        has = live & (np.hypot(goal[:, 0], goal[:, 1]) > 0.5)
        goal_steps[:] += has
        aims.append((m.frame.true_pose[:, :2].copy(), has.copy()))
        if len(aims) > 20:
            pos0, had = aims.pop(0)
            moved = np.linalg.norm(m.frame.true_pose[:, :2] - pos0, axis=1)
            tried[:] += had & live
            reached[:] += had & live & (moved > 0.4)
        return policy(obs, g, m.frame)

    res = run_mission(mission, FunctionController(act, pass_mission=True))
    m = res.metrics
    fam = np.array([w.family for w in worlds])
    for f in FAMILIES:
        rows = fam == f
        # No mission ends by the stuck rule ...
        assert (m["termination"][rows] != STUCK).all(), (f, m["termination"][rows])
        # ... the goal was there to follow ...
        assert (goal_steps[rows] > 0.25 * m["steps"][rows]).all(), (f, goal_steps[rows])
        # ... and was followed: over most 2 s spans the robot moved on by half the look-ahead.
        assert reached[rows].sum() > 0.6 * tried[rows].sum(), (f, reached[rows] / tried[rows])
