"""The one episode engine: simulator + onboard estimation + a controller + accumulators.

Every stage (evolution, normalisation, evaluation, benchmarks) runs episodes through
:func:`run_episodes` and differs only in the controller it plugs in and the seeds it draws.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ucmesl_cli.config import Config
from ucmesl_cli.estimation.victims import match_confirmations
from ucmesl_cli.qd.descriptors import EpisodeAccumulator
from ucmesl_cli.runtime.robot import OnboardEstimator
from ucmesl_cli.sim.batch import BatchSim, Sensing
from ucmesl_cli.sim.frame import SensorFrame
from ucmesl_cli.sim.world import World

Policy = Callable[[np.ndarray, np.ndarray, SensorFrame], np.ndarray]
"""A controller: (o_t (B, OBS_DIM), g_t (B, 8), frame) -> (B, 2) actions (v, omega)."""

MATCH_RADIUS = 1.5
"""A confirmed place counts for a true victim within this many metres (ours; Sec. 5.2.2)."""


@dataclass
class EpisodeResults:
    """Per-episode outcomes of a batch."""

    metrics: dict[str, np.ndarray]
    """(B,) arrays: raw and normalised descriptors, S_* terms, Q, victims, TTFV, ..."""
    robot_steps: int
    """Control steps simulated, summed over episodes (finished episodes stop counting)."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds per component (simulator and estimation)."""
    trace: dict[str, np.ndarray] | None = None
    """Optional per-step trace (T, B, ...) for plots."""
    robot: OnboardEstimator | None = None
    """The final onboard belief (kept with ``record``, for plots)."""


def random_policy(cfg: Config, seed: int) -> Policy:
    """Uniform random actions (the pilot policy of App. A.1)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xA1]))

    def act(obs: np.ndarray, g: np.ndarray, frame: SensorFrame) -> np.ndarray:
        n = obs.shape[0]
        return np.column_stack([rng.uniform(0.0, cfg.robot.v_max, n),
                                rng.uniform(-cfg.robot.omega_max, cfg.robot.omega_max, n)])
    return act


def run_episodes(cfg: Config, worlds: Sequence[World], sensing: Sensing, policy: Policy, *,
                 seed: int, ranges: np.ndarray | None = None, blank: Sequence[str] = (),
                 record: bool = False, steps: int | None = None) -> EpisodeResults:
    """Run B episodes to the end (T_max or early termination) in lockstep.

    Args:
        cfg: resolved config.
        worlds: B ground-truth worlds.
        sensing: their sensing conditions.
        policy: the controller.
        seed: seed of every sensor and estimation draw of this batch.
        ranges: (3, 2) descriptor p1/p99 (default: the config's App. A.1 values).
        blank: ablation groups zeroed in o_t and g_t.
        record: keep a per-step trace (poses, estimates, g_t, actions) for plots.
        steps: stop after this many steps (default: the episode horizon).

    Returns:
        The per-episode metrics (see :meth:`EpisodeAccumulator.finish`) plus
        ``false_confirmations`` and ``mean_speed``.
    """
    sim = BatchSim(cfg, worlds, sensing=sensing, seed=seed)
    robot = OnboardEstimator(cfg, sim, seed=seed, blank=blank)
    n = sim.n
    start = np.array([w.start_pose[:2] for w in worlds])
    acc = EpisodeAccumulator.from_config(n, cfg, ranges=ranges, start=start)
    horizon = cfg.steps_per_episode if steps is None else int(steps)
    trace: dict[str, list[np.ndarray]] = {k: [] for k in (
        "t", "true_pose", "est_pose", "g", "action", "trace_pp", "done")}
    t0 = time.perf_counter()
    frame = sim.reset()
    robot.update(frame, ~sim.done)
    robot_steps = 0
    for _ in range(horizon):
        obs, g = robot.features(frame)
        action = np.asarray(policy(obs, g, frame), dtype=np.float64)
        active = ~sim.done
        frame = sim.step(action)
        robot.update(frame, active)
        robot_steps += int(active.sum())
        acc.add(frame.true_hazard, robot.h_local, frame.true_pose[:, :2], sim.v, sim.omega,
                robot.clearance(frame), frame.collided, active)
        if record:
            for k, v in (("t", np.full(n, frame.t)), ("true_pose", frame.true_pose),
                         ("est_pose", robot.est_pose), ("g", g), ("action", action),
                         ("trace_pp", robot.slam.trace_pp()), ("done", sim.done)):
                trace[k].append(np.array(v, copy=True))
        if sim.done.all():
            break
    match = match_confirmations(robot.confirmed, [w.victims for w in worlds], MATCH_RADIUS)
    victim_times = [ft[np.isfinite(ft)] for ft in match.found_time]
    metrics = acc.finish(victim_times, robot.coverage())
    metrics["false_confirmations"] = match.n_false.astype(np.float64)
    duration = np.maximum(np.asarray(metrics["steps"], dtype=np.float64), 1.0) * cfg.episode.dt
    metrics["mean_speed"] = acc.path_length / duration
    metrics["termination"] = sim.reason.astype(np.float64)
    timings: dict[str, Any] = {**sim.timings, **robot.timings,
                               "total": time.perf_counter() - t0}
    return EpisodeResults(metrics=metrics, robot_steps=robot_steps, timings=timings,
                          trace={k: np.array(v) for k, v in trace.items()} if record else None,
                          robot=robot if record else None)

