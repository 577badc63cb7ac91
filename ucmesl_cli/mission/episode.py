"""Running whole episodes: a :class:`~ucmesl_cli.mission.mission.Mission` driven to the end.

:func:`run_episodes` is the short form for a policy function ``policy(obs, g, frame)``;
:func:`~ucmesl_cli.mission.mission.run_mission` drives a Mission with any
:class:`~ucmesl_cli.mission.controllers.Controller`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from ucmesl_cli import seeds
from ucmesl_cli.config import Config
from ucmesl_cli.mission.controllers import FunctionController, RandomController
from ucmesl_cli.mission.mission import MATCH_RADIUS, EpisodeResults, Mission, run_mission
from ucmesl_cli.sim.batch import Sensing
from ucmesl_cli.sim.frame import SensorFrame
from ucmesl_cli.sim.world import World
from ucmesl_cli.streams import RowStreams, as_episode_seeds

Policy = Callable[[np.ndarray, np.ndarray, SensorFrame], np.ndarray]
"""A controller function: (o_t (B, OBS_DIM), g_t (B, 8), frame) -> (B, 2) actions (v, omega).

The frame is the robot's latest SensorFrame; a policy must read only its sensed fields
(LiDAR, odometry, detections, battery, comms), never ``true_*``."""


def random_policy(cfg: Config, seed: int) -> Policy:
    """Uniform random actions (the pilot policy of App. A.1), as a policy function: row ``b``
    acts as the random controller does in episode ``b`` of a Mission with run seed ``seed``."""
    controller = RandomController(cfg)

    def act(obs: np.ndarray, g: np.ndarray, frame: SensorFrame) -> np.ndarray:
        if controller.rng is None:
            controller.rng = RowStreams(as_episode_seeds(seed, obs.shape[0]),
                                        seeds.RANDOM_POLICY)
        return controller.act(obs, g, None)
    return act


def run_episodes(cfg: Config, worlds: Sequence[World], sensing: Sensing, policy: Policy, *,
                 seed: int, ranges: np.ndarray | None = None, blank: Sequence[str] = (),
                 record: bool = False, steps: int | None = None,
                 safety: bool | None = None) -> EpisodeResults:
    """Run B episodes to the end (T_max or early termination) in lockstep.

    Args:
        cfg: resolved config.
        worlds: B ground-truth worlds.
        sensing: their sensing conditions.
        policy: the controller function ``policy(obs, g, frame)``.
        seed: seed of every sensor and estimation draw of this batch.
        ranges: (3, 2) descriptor p1/p99 (default: the config's App. A.1 values).
        blank: ablation groups zeroed in o_t and g_t.
        record: keep a per-step trace (poses, estimates, g_t, actions) for plots.
        steps: stop after this many steps (default: the episode horizon).
        safety: apply the safety layer (default ``cfg.safety.enabled``).

    Returns:
        The per-episode metrics (see :meth:`Mission.results`).
    """
    mission = Mission(cfg, worlds, sensing, seed=seed, ranges=ranges, blank=blank,
                      safety=safety, record=record)
    controller = FunctionController(lambda obs, g, m: policy(obs, g, m.frame),
                                    pass_mission=True)
    return run_mission(mission, controller, steps=steps)


__all__ = ["EpisodeResults", "MATCH_RADIUS", "Policy", "random_policy", "run_episodes"]
