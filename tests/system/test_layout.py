"""An episode scores the same, bit for bit, in any chunk layout (docs/deviations.md, "An
episode is the same in any chunk layout").

The same six episodes run alone (six chunks of one), as one batch of six, and as one chunk
refilled through two slots. Each episode has its own sensing conditions (the training
ranges: different FP scales, dropout, noise, comms), so an episode that read anything of its
batch neighbours (their FP scale, their slot, their map cadence, their place in a physics
space) would score differently.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import ucmesl_cli.baselines  # noqa: F401  (registers the frontier-pid kind)
from ucmesl_cli.config import load_config
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.mission.controllers import ControllerSpec
from ucmesl_cli.mission.runner import (
    EPISODE_KEYS,
    ScenarioSet,
    concat,
    make_chunks,
    run_chunk,
)
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.variation import minimal_genome, mutate_add_connection, mutate_add_node

N = 6


def _genomes(cfg, count: int) -> list:
    rng = np.random.default_rng(11)
    tracker = InnovationTracker(OBS_DIM, 2)
    out = []
    for _ in range(count):
        g = minimal_genome(OBS_DIM, 2, tracker, rng, 1.5)
        for _ in range(3):
            g = mutate_add_node(g, tracker, rng)
            g = mutate_add_connection(g, tracker, rng, weight_std=1.5)
        out.append(g)
    return out


def _spec(cfg, kind: str) -> ControllerSpec:
    if kind == "skills":
        return ControllerSpec(kind="skills", genomes=_genomes(cfg, 3),
                              rows=np.arange(N) % 3)
    return ControllerSpec(kind=kind)


@pytest.mark.parametrize("family,kind,t_max", [
    ("rubble", "skills", 40.0),
    ("urban", "frontier-pid", 40.0),
    ("flood", "random", 40.0),
    ("urban", "skills", 25.0),
    ("rubble", "frontier-pid", 25.0),
])
def test_an_episode_scores_the_same_alone_in_a_batch_and_refilled(family, kind, t_max):
    cfg = load_config("smoke", overrides={"episode": {"t_max": t_max}})
    train = ScenarioSet.for_training(cfg, 3, 0, N)
    scen = dataclasses.replace(train, family=family, training=False)
    assert np.unique(scen.sensing.fp_scale).size == N  # neighbours differ

    def layout(size: int, slots: int) -> dict:
        chunks = make_chunks(cfg, scen, _spec(cfg, kind), seed=5, stream=2, chunk_size=size,
                             slots=slots)
        return concat([run_chunk(c) for c in chunks])

    alone = layout(1, 1)
    assert np.ptp(alone["coverage"]) > 0.0 and alone["steps"].min() > 10
    for size, slots in ((N, N), (N, 2)):
        other = layout(size, slots)
        for k in EPISODE_KEYS:
            np.testing.assert_array_equal(other[k], alone[k], err_msg=f"{k}, {size}/{slots}")
