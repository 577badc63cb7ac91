"""Named seed streams: every random draw derives from (seed, purpose, index...).

One home for the stream tags so that no two purposes share a stream by accident and a
reader can see at once which draws a seed controls. The numeric tags are part of the
results (changing one changes every draw of its purpose).

Scenario seeds (which world is generated) come from disjoint ranges per stage (App. A.6):
``SEED_SPAN``-wide ranges starting at ``cfg.evaluation.*_seed_base``.
"""

from __future__ import annotations

import numpy as np

SEED_SPAN = 1_000_000_000
"""Width of each disjoint scenario-seed range (App. A.6: training, selector, evaluation)."""

SIMULATOR = 0x5E
"""An episode's sensor noise, detector and comms streams (``ucmesl_cli.streams``)."""
ESTIMATOR = 0xE5
"""An episode's estimation-noise streams (scan matching, semantic labels)."""
RANDOM_POLICY = 0xA1
"""The uniform random pilot policy (App. A.1)."""
EVOLUTION = 0xE1
"""The MAP-Elites loop's variation draws."""
CMA_ME = 0xC3AE
"""The CMA-ME emitters' draws (``map_elites.emitter = "cma-me"``)."""
TRAINING_SENSING = 0x5E45
"""The Sec. 5.3 sensing randomisation of an iteration's episodes."""
PILOT = 0xA1A1A1
"""Stream of the pilot episodes (never an evolution iteration)."""
EVALUATION = 0xE7A1
"""Stream of the episode seeds of evaluation missions."""
CONTROLLER = 0xC0
"""A controller's own draws (random elite choice, stochastic policies)."""
RANDOM_ELITE = 0xE7E1
"""Which archive elite each evaluation episode of the random-elite method runs."""
BOOTSTRAP = 0xB007
"""Resampling of the bootstrap confidence intervals of the result tables."""
RL_SCENARIOS = 0x7A1
"""End-to-end RL training: each sub-mission's scenarios (family, world seed inside the training
range, sensing) and mission seeds, one generator per sub-mission."""
RL_TRAINING = 0x7A2
"""End-to-end RL training: the learner's own draws (network init, exploration noise)."""
SELECTOR_TRAINING = 0x5E1EC7
"""Learned-selector training: scenario and mission seeds of each training episode."""
SELECTOR_SENSING = 0x5E1E5E
"""Learned-selector training: the Sec. 5.3 sensing draws of each training episode."""
SELECTOR_STICKY = 0x571C
"""Learned-selector training: the sticky-action coin (p_stay)."""


def sequence(seed: int, purpose: int, *index: int) -> np.random.SeedSequence:
    """The SeedSequence of ``purpose`` under run ``seed`` (and optional indices)."""
    return np.random.SeedSequence([int(seed), *(int(i) for i in index), int(purpose)])


def generator(seed: int, purpose: int, *index: int) -> np.random.Generator:
    """A Generator on the stream ``(seed, *index, purpose)``."""
    return np.random.default_rng(sequence(seed, purpose, *index))
