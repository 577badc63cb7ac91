"""Rubble worlds as a hazard-blind explorer meets them: heat pockets and victim distances."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.mission.runner import ScenarioSet
from ucmesl_cli.sim.generate import generate_world
from ucmesl_cli.sim.generate.rubble import VICTIM_START_GAP
from ucmesl_cli.sim.hazards import HazardField


@pytest.fixture(scope="module")
def worlds():
    cfg = load_config("paper")
    seeds = ScenarioSet.for_level(cfg, "rubble", "low", 30).seeds
    return cfg, [generate_world("rubble", s, cfg) for s in seeds]


def test_no_rubble_world_is_mostly_hot(worlds):
    # A robot that explores the whole arena crosses every hot cell: no evaluation world has a
    # third of its free space at c_haz above 0.3 (heat, unstable ground; no plumes in rubble).
    cfg, ws = worlds
    field = HazardField.from_worlds(ws, cfg.hazards)
    shares = []
    for b, w in enumerate(ws):
        iy, ix = np.nonzero(w.free_mask)
        pts = np.column_stack([(ix + 0.5) * w.free_res, (iy + 0.5) * w.free_res])
        shares.append(float((field.cost_at(b, pts, 0.0) > 0.3).mean()))
    assert max(shares) < 1 / 3
    assert max(shares) > 0.05  # the worlds do have hot places


def test_rubble_victims_lie_away_from_the_start(worlds):
    _, ws = worlds
    nearest = np.array([np.hypot(*(w.victims - w.start_pose[:2]).T).min() for w in ws])
    assert (nearest < VICTIM_START_GAP).sum() <= 2
