"""The four presets, each a nested dict of overrides on the dataclass defaults.

* ``smoke``: a whole episode batch in seconds; for tests.
* ``quick``: the README's main job; minutes on a 2-core machine (60 s training episodes).
* ``lab``: the paper's 600 s missions for the selector, the RL baselines and evaluation,
  skills scored on 60 s episodes; the whole study takes 3-3.5 hours on a 2-core machine
  (docs/performance.md, "The lab study").
* ``paper``: the paper's numbers (a cluster job).

``load_config`` (``config/io.py``) applies a preset's overrides to ``Config(preset=name)``
with the coercion of a TOML file; the method's numbers are the paper's at every preset, only
budgets, episode lengths and machine settings change.
"""

from __future__ import annotations

from typing import Any

PRESETS = ("smoke", "quick", "lab", "paper")
"""The preset names, smallest first."""

PRESET_OVERRIDES: dict[str, dict[str, Any]] = {
    "paper": {},
    "quick": {
        "episode": {"t_max": 60.0},
        "neat": {"population": 32},
        "map_elites": {"iterations": 200, "episodes_per_eval": 2, "log_every": 1,
                       "checkpoint_every": 20, "reevaluations": 8},
        "descriptor": {"pilot_episodes": 64},
        "selector": {"total_steps": 4096, "n_steps": 512, "batch_size": 128,
                     "n_envs": 4, "checkpoint_every": 1024},
        "baselines": {"ppo_steps": 20_000, "sac_steps": 10_000, "n_envs": 4, "ppo_n_steps": 256,
                      "sac_buffer_size": 20_000, "checkpoint_every": 2_048},
        "evaluation": {"seeds": 4, "evolution_runs": 1},
        "compute": {"batch": 32},
    },
    "lab": {
        # The paper's 600 s missions for the selector, RL training and evaluation; skills are
        # scored on 60 s episodes, as at quick (a skill acts for a dwell period, not a
        # mission; docs/deviations.md "Skill episodes"), which buys 400 iterations in
        # the time 160 of 600 s took. 3-3.5 hours on 2 cores (README "Presets").
        "neat": {"population": 64},
        "map_elites": {"iterations": 400, "episodes_per_eval": 2, "log_every": 1,
                       "checkpoint_every": 10, "reevaluations": 16, "episode_t_max": 60.0},
        "descriptor": {"pilot_episodes": 64},
        "selector": {"total_steps": 65_536, "n_steps": 512, "batch_size": 256,
                     "n_envs": 4, "checkpoint_every": 8192},
        # PPO runs ~750 and SAC ~140-220 steps/s here: 300k and 100k took 6.8 and 7.6 min,
        # and the 8 environments finish 600 s missions (53 and 16; 20k SAC steps made none).
        "baselines": {"ppo_steps": 300_000, "sac_steps": 100_000, "n_envs": 8,
                      "ppo_n_steps": 256, "sac_buffer_size": 100_000, "checkpoint_every": 8_192},
        "evaluation": {"seeds": 10, "evolution_runs": 1},
        "compute": {"batch": 32, "chunk": 64},
    },
    "smoke": {
        "episode": {"t_max": 5.0},
        "neat": {"population": 4},
        "map_elites": {"iterations": 3, "episodes_per_eval": 2, "log_every": 1,
                       "checkpoint_every": 1},
        "descriptor": {"pilot_episodes": 8},
        "selector": {"total_steps": 64, "n_steps": 16, "batch_size": 8, "n_epochs": 1,
                     "decision_period": 0.2, "n_envs": 2, "checkpoint_every": 16},
        "baselines": {"ppo_steps": 256, "sac_steps": 128, "n_envs": 2, "ppo_n_steps": 32,
                      "ppo_batch_size": 32, "ppo_n_epochs": 1, "sac_buffer_size": 1_000,
                      "sac_batch_size": 32, "sac_learning_starts": 32, "checkpoint_every": 64},
        "evaluation": {"seeds": 2, "evolution_runs": 1, "t_max": 3.0},
        "compute": {"batch": 4, "workers": 1},
    },
}
"""Each preset's overrides, applied to ``Config(preset=name)`` by ``load_config``."""
