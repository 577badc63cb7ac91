"""What the quality objective rewards: Q must rank fixed controllers as a rescuer would.

On whole 600 s missions with the safety layer and every termination rule on, in every
family, on worlds of a seed range no stage uses: both controllers that move and rescue
(Frontier+PID and the exploring reference controller) score above both that do not (a robot
spinning in place and one standing still), and of the two rescuers the one that finds
clearly more victims scores higher. Spinning against standing still is left open: both find
next to nothing, and under the paper's weights spinning's extra coverage about pays for its
energy (docs/results.md). ``benchmarks/rank_controllers.py`` prints every score.
"""

from __future__ import annotations

import numpy as np
import pytest

import ucmesl_cli.baselines  # noqa: F401  (registers the frontier-pid kind)
from ucmesl_cli.config import FAMILIES, load_config
from ucmesl_cli.mission.controllers import ControllerSpec, build_controller
from ucmesl_cli.mission.mission import Mission, run_mission
from ucmesl_cli.sim.batch import STUCK, Sensing
from ucmesl_cli.sim.generate import generate_world

PROBE_SEED_BASE = 3_000_000_000
"""World seeds above the training, selector and evaluation ranges (as the benchmark's)."""
WORLDS = 3
ORDER = ("frontier-pid", "explorer", "spin", "still")
RESCUERS = ("frontier-pid", "explorer")
IDLE = ("spin", "still")
CLEARLY_MORE = 0.5
"""Victims per mission by which one rescuer must beat the other for Q to have to agree."""


@pytest.fixture(scope="module")
def scores():
    cfg = load_config("quick", overrides={"episode": {"t_max": 600.0}})
    worlds = [generate_world(f, PROBE_SEED_BASE + i, cfg) for f in FAMILIES
              for i in range(WORLDS)]
    family = np.array([w.family for w in worlds])
    out = {}
    for name in ORDER:
        mission = Mission(cfg, worlds, Sensing.for_level(cfg, worlds, "low"), seed=11)
        out[name] = run_mission(mission, build_controller(ControllerSpec(name), cfg,
                                                          len(worlds))).metrics
    return family, out


@pytest.mark.slow
@pytest.mark.parametrize("family_name", FAMILIES)
def test_q_ranks_the_rescuers_above_the_idle_and_by_victims_between_them(scores, family_name):
    family, out = scores
    sel = family == family_name
    q = {name: float(out[name]["Q"][sel].mean()) for name in ORDER}
    victims = {name: float(out[name]["victims"][sel].mean()) for name in ORDER}
    assert min(q[n] for n in RESCUERS) > max(q[n] for n in IDLE), (q, victims)
    a, b = sorted(RESCUERS, key=lambda n: victims[n], reverse=True)
    if victims[a] - victims[b] >= CLEARLY_MORE:
        assert q[a] > q[b], (q, victims)


@pytest.mark.slow
def test_standing_still_is_stuck_terminated_and_scores_no_collision_term(scores):
    _, out = scores
    still = out["still"]
    assert np.all(still["termination"] == STUCK)
    assert np.all(still["S_collision"] == 0.0)
    # the still robot visits no place: its eta over the path is 0, the grid's lowest bin
    assert np.all(still["eta"] == 0.0)
    # every controller that moves reaches eta above it
    for name in ("frontier-pid", "explorer"):
        assert np.all(out[name]["eta"] > 0.0)
