"""The steppable rescue mission: B episodes of simulator + onboard estimation + safety layer.

A :class:`Mission` is what every stage runs (evolution, normalisation, evaluation, selectors,
baselines): ``reset()`` gives the first ``(o_t, g_t)``, ``step(action)`` applies the safety
layer (Sec. 5.5) to the controller's raw action as the last stage before the actuators,
advances the world one control step and folds it into the episode metrics; ``results()``
gives the per-episode metrics. :func:`run_mission` drives it with a
:class:`~ucmesl_cli.mission.controllers.Controller`.

Controllers see only the robot's side: ``o_t``, ``g_t`` and :attr:`Mission.belief` (the
onboard estimator: estimated pose, maps, the last LiDAR scan through :attr:`Mission.scan`).
Ground truth is used only to score (metrics, victim matching).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ucmesl_cli import streams
from ucmesl_cli._jit import njit
from ucmesl_cli.config import Config
from ucmesl_cli.estimation.coverage import coverage
from ucmesl_cli.estimation.onboard import OnboardEstimator, episode_specs
from ucmesl_cli.estimation.victims import match_confirmations, relocate
from ucmesl_cli.mission.metrics import EpisodeAccumulator
from ucmesl_cli.mission.safety import OVERRIDES, SafetyLayer
from ucmesl_cli.sim.batch import BatchSim, Sensing
from ucmesl_cli.sim.frame import SensorFrame
from ucmesl_cli.sim.world import World
from ucmesl_cli.streams import as_episode_seeds

if TYPE_CHECKING:
    from ucmesl_cli.mission.controllers import Controller

MATCH_RADIUS = 1.5
"""A confirmed place counts for a true victim within this many metres (ours; Sec. 5.2.2)."""

TRACE_KEYS = ("t", "true_pose", "est_pose", "g", "raw_action", "action", "trace_pp", "done",
              "emergency_stop", "hazard_cap", "energy_saving", "h_local_hazard")
"""Per-step trace entries (each (T, B, ...)) kept with ``record=True``."""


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
    """Optional per-step trace (T, B, ...) for plots (``TRACE_KEYS``)."""
    robot: OnboardEstimator | None = None
    """The final onboard belief (kept with ``record``, for plots)."""


@dataclass
class Scan:
    """The robot's latest LiDAR scan (what a controller may read besides o_t and g_t)."""

    angles: np.ndarray
    """(R,) ray angles in rad, robot frame."""
    ranges: np.ndarray
    """(B, R) measured ranges in m."""
    missing: np.ndarray
    """(B, R) bool: no return."""
    max_range: np.ndarray
    """(B,) LiDAR range in m."""


class Mission:
    """B rescue episodes stepped in lockstep, with the safety layer as the last stage.

    Args:
        cfg: resolved config.
        worlds: B ground-truth worlds.
        sensing: their sensing conditions.
        seed: the episodes' seeds, (B,), or one run seed (episode ``b`` of this Mission, counting
            the ones ``reset_slots`` starts, then gets ``episode_seeds(seed, 0, b, 1)``). Every
            sensor and estimation draw of an episode comes from streams keyed by its seed alone
            (:mod:`ucmesl_cli.streams`): its result does not depend on the batch or slot.
        ranges: (3, 2) descriptor p1/p99 (default: the config's App. A.1 values).
        blank: ablation groups zeroed in o_t and g_t (Table 3).
        safety: apply the safety layer (default ``cfg.safety.enabled``).
        record: keep a per-step trace for plots.
    """

    def __init__(self, cfg: Config, worlds: Sequence[World], sensing: Sensing, *,
                 seed: int | np.ndarray,
                 ranges: np.ndarray | None = None, blank: Sequence[str] = (),
                 safety: bool | None = None, record: bool = False) -> None:
        self.cfg = cfg
        self.worlds = list(worlds)
        self._seed_base = int(seed) if np.ndim(seed) == 0 else None
        episodes = as_episode_seeds(seed, len(self.worlds))
        self.sim = BatchSim(cfg, self.worlds, sensing=sensing, seed=episodes)
        self.belief = OnboardEstimator(cfg, episode_specs(cfg, self.worlds, sensing),
                                       self.sim.angles, seed=episodes, blank=blank)
        self.n = n = self.sim.n
        self._started = n
        """Episodes this Mission has started (numbers the default seeds of reset_slots)."""
        self._ranges = ranges
        self._attach_scoring(np.arange(n))
        use_safety = cfg.safety.enabled if safety is None else bool(safety)
        self.safety = (SafetyLayer(cfg.safety, cfg.robot, self.sim.angles)
                       if use_safety else None)
        start = np.array([w.start_pose[:2] for w in self.worlds])
        self._acc = EpisodeAccumulator.from_config(n, cfg, ranges=ranges, start=start)
        self.overrides = {k: np.zeros(n, dtype=np.int64) for k in OVERRIDES}
        """Steps on which each safety override changed the action, per episode."""
        self.switches = np.zeros(n, dtype=np.int64)
        """Skill switches per episode, as reported by the controller (``note_switches``)."""
        self.scored: list[tuple[int, float, float, float]] = []
        """Confirmed places moved to the world by the true pose (``victims.relocate``): what
        the metrics and rewards match against the true victims."""
        self.record = record
        self._trace: dict[str, list[np.ndarray]] = {k: [] for k in TRACE_KEYS}
        self.frame: SensorFrame | None = None
        self.robot_steps = 0
        self._t0 = 0.0
        self.obs: np.ndarray | None = None
        self.g: np.ndarray | None = None
        self._filtered: np.ndarray | None = None
        """The de-noised ranges of ``frame`` (computed once; the safety layer and the
        near-miss clearance both read them)."""
        self.flags: dict[str, np.ndarray] | None = None
        """The safety overrides of the last step, (B,) bool per kind (None before one)."""

    def _attach_scoring(self, rows: np.ndarray) -> None:
        """Let the occupancy grid keep the coverage counters of ``rows`` against the true
        free space (scoring only: the estimator itself never reads it)."""
        for b in np.asarray(rows, dtype=np.int64).tolist():
            self.belief.occ.set_free_mask(b, self.worlds[b].free_mask)

    # ------------------------------------------------------------------ the robot's side
    @property
    def done(self) -> np.ndarray:
        """(B,) bool: the episode has ended (time up or an early termination)."""
        return self.sim.done

    @property
    def episode_seeds(self) -> np.ndarray:
        """(B,) uint64 seed of each slot's current episode."""
        return self.sim.episode_seeds

    @property
    def t(self) -> np.ndarray:
        """(B,) each episode's own clock in s."""
        return self.sim.t.copy()

    @property
    def scan(self) -> Scan:
        """The latest LiDAR scan as the robot measured it."""
        f = self._frame()
        return Scan(angles=f.lidar_angles, ranges=f.lidar_ranges, missing=f.lidar_missing,
                    max_range=f.lidar_max_range)

    def _frame(self) -> SensorFrame:
        if self.frame is None:
            raise RuntimeError("Mission.reset() must be called before stepping")
        return self.frame

    # ------------------------------------------------------------------ API
    def reset(self) -> tuple[np.ndarray, np.ndarray]:
        """Start the B episodes; the first o_t (B, OBS_DIM) and g_t (B, 8)."""
        if self.frame is not None:
            raise RuntimeError("a Mission runs its episodes once; build a new one")
        self._t0 = time.perf_counter()
        self.frame = self.sim.reset()
        self.belief.update(self.frame, ~self.sim.done)
        self.scored = relocate(self.belief.confirmed, self.belief.est_pose, self.frame.true_pose)
        self._filtered = self.belief.filtered_ranges(self.frame)
        self.obs, self.g = self.belief.features(self.frame)
        return self.obs, self.g

    def safe_action(self, action: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The safety layer's output for raw ``action`` (B, 2) at the current step."""
        a = np.asarray(action, dtype=np.float64).reshape(self.n, 2)
        if self.safety is None:
            return a, {k: np.zeros(self.n, dtype=bool) for k in OVERRIDES}
        f = self._frame()
        out = self.safety.apply(a, ranges=self._filtered,
                                max_range=f.lidar_max_range, hazard=self.belief.hazard,
                                battery=f.battery)
        return out.action, out.flags

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                dict[str, Any]]:
        """Apply the safety layer to ``action`` (B, 2), advance one control step.

        Returns:
            o_t (B, OBS_DIM), g_t (B, 8), done (B,) and an info dict: the safe ``action``
            (B, 2), the override ``flags`` (B,) per kind, ``collided`` (B,), the
            ``confirmations`` made this step as (b, x, y, t) tuples, and ``true_hazard``
            (B,) c_haz (for rewards).
        """
        self._frame()
        raw = np.asarray(action, dtype=np.float64).reshape(self.n, 2)
        safe, flags = self.safe_action(raw)
        self.flags = flags
        active = ~self.sim.done
        o, (k0, k1, k2) = self.overrides, OVERRIDES
        n_active = _tally(active, flags[k0], flags[k1], flags[k2], o[k0], o[k1], o[k2])
        n_confirmed = len(self.belief.confirmed)
        hazard_before = self.belief.hazard
        f = self.sim.step(safe)
        self.frame = f
        self.belief.update(f, active)
        new = relocate(self.belief.confirmed[n_confirmed:], self.belief.est_pose, f.true_pose)
        self.scored += new
        # A finished episode's scan stands still (BatchSim), and so does its filtered copy
        # (filtered in place: the last step's filtered ranges are no longer read).
        self._filtered = (self.belief.filtered_ranges(f) if n_active == self.n else
                          self.belief.filtered_ranges(f, rows=np.flatnonzero(active),
                                                      out=self._filtered))
        self.robot_steps += n_active
        self._acc.add(f.true_hazard, self.belief.h_local, f.true_pose[:, :2], self.sim.v,
                      self.sim.omega, self.belief.clearance(f, self._filtered), f.collided,
                      active)
        if self.record:
            for k, v in (("t", f.t), ("true_pose", f.true_pose),
                         ("est_pose", self.belief.est_pose), ("g", self.g),
                         ("raw_action", raw), ("action", safe),
                         ("trace_pp", self.belief.slam.trace_pp()), ("done", self.sim.done),
                         ("h_local_hazard", hazard_before), *flags.items()):
                self._trace[k].append(np.array(v, copy=True))
        self.obs, self.g = self.belief.features(f)
        return self.obs, self.g, self.sim.done.copy(), {
            "action": safe, "flags": flags, "collided": f.collided.copy(),
            "confirmations": new, "true_hazard": f.true_hazard}

    def note_switches(self, switched: np.ndarray) -> None:
        """Count a skill switch for the episodes where ``switched`` (B,) is True."""
        self.switches += np.asarray(switched, dtype=bool) & ~self.sim.done

    def reset_slots(self, rows: Sequence[int] | np.ndarray, worlds: Sequence[World],
                    sensing_rows: Sensing, episode_seeds: np.ndarray | Sequence[int] | None = None,
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Start new episodes in the slots ``rows`` (one world, sensing row and seed each).

        ``episode_seeds`` None numbers the new episodes on after the ones this Mission has
        started (only for a Mission built from one run seed).

        The simulator, the onboard estimator, the safety layer's committed turns, the
        episode metrics, override and switch counts of those rows start from zero; the
        other rows go on untouched. Collect a finished slot's metrics with
        :meth:`results` (``rows``) first. Not available with ``record`` (the trace is one
        episode per slot).

        Returns:
            The new episodes' first o_t (k, OBS_DIM) and g_t (k, 8), in ``rows`` order.
        """
        self._frame()
        if self.record:
            raise RuntimeError("a recording Mission keeps one episode per slot; "
                               "reset_slots is not available with record=True")
        idx = np.asarray(rows, dtype=np.int64).reshape(-1)
        worlds = list(worlds)
        if episode_seeds is None:
            if self._seed_base is None:
                raise ValueError("reset_slots needs episode_seeds for a Mission built from "
                                 "per-episode seeds")
            new_seeds = streams.episode_seeds(self._seed_base, 0, self._started, idx.size)
        else:
            new_seeds = as_episode_seeds(np.asarray(episode_seeds), idx.size)
        self._started += idx.size
        frame = self.sim.reset_slots(idx, worlds, sensing_rows, new_seeds)
        for b, w in zip(idx.tolist(), worlds, strict=True):
            self.worlds[b] = w
        self.belief.reset_slots(idx, episode_specs(self.cfg, worlds, sensing_rows), new_seeds)
        self._attach_scoring(idx)
        gone = set(idx.tolist())
        self.scored = [c for c in self.scored if c[0] not in gone]
        fresh = np.zeros(self.n, dtype=bool)
        fresh[idx] = True
        n_confirmed = len(self.belief.confirmed)
        self.belief.start_slots(frame, fresh)
        self.scored += relocate(self.belief.confirmed[n_confirmed:], self.belief.est_pose,
                                frame.true_pose)
        self.frame = frame
        self._filtered = self.belief.filtered_ranges(frame, rows=idx, out=self._filtered.copy())
        obs, g = self.belief.features(frame)
        self.obs[idx], self.g[idx] = obs[idx], g[idx]
        start = np.array([w.start_pose[:2] for w in worlds]).reshape(idx.size, 2)
        self._acc.assign_rows(idx, EpisodeAccumulator.from_config(
            idx.size, self.cfg, ranges=self._ranges, start=start))
        for count in self.overrides.values():
            count[idx] = 0
        self.switches[idx] = 0
        if self.safety is not None:
            self.safety.reset(idx)
        if self.flags is not None:
            for hit in self.flags.values():
                hit[idx] = False
        return self.obs[idx].copy(), self.g[idx].copy()

    def coverage(self) -> np.ndarray:
        """(B,) S_coverage (Sec. 5.2.2): the share of the true free cells the belief knows."""
        return coverage(self.belief.occ, [w.free_mask for w in self.worlds])

    def results(self, rows: Sequence[int] | np.ndarray | None = None) -> EpisodeResults:
        """Per-episode metrics of the episodes so far (normally called at the end).

        Args:
            rows: only these slots' episodes (e.g. finished ones about to be reset), in
                this order; ``robot_steps`` then counts their steps only.
        """
        cfg = self.cfg
        match = match_confirmations(self.scored, [w.victims for w in self.worlds],
                                    MATCH_RADIUS)
        victim_times = [ft[np.isfinite(ft)] for ft in match.found_time]
        metrics = self._acc.finish(victim_times, self.coverage())
        metrics["false_confirmations"] = match.n_false.astype(np.float64)
        duration = np.maximum(np.asarray(metrics["steps"], dtype=np.float64), 1.0) * cfg.episode.dt
        metrics["mean_speed"] = self._acc.path_length / duration
        metrics["termination"] = self.sim.reason.astype(np.float64)
        metrics["hazard"] = metrics["rho"].copy()
        metrics["coverage"] = metrics["S_coverage"].copy()
        for k, count in self.overrides.items():
            metrics[k] = count.astype(np.float64)
        metrics["safety_overrides"] = sum(c for c in self.overrides.values()).astype(np.float64)
        metrics["switches_per_min"] = self.switches / (duration / 60.0)
        timings: dict[str, Any] = {**self.sim.timings, **self.belief.timings,
                                   "total": time.perf_counter() - self._t0}
        if rows is not None:
            idx = np.asarray(rows, dtype=np.int64).reshape(-1)
            metrics = {k: np.asarray(v)[idx].copy() for k, v in metrics.items()}
            return EpisodeResults(metrics=metrics, robot_steps=int(metrics["steps"].sum()),
                                  timings=timings)
        trace = ({k: np.array(v) for k, v in self._trace.items() if v} if self.record else None)
        return EpisodeResults(metrics=metrics, robot_steps=self.robot_steps, timings=timings,
                              trace=trace, robot=self.belief if self.record else None)


@njit(cache=True)
def _tally(active, f0, f1, f2, c0, c1, c2):  # pragma: no cover
    """``c_k += f_k & active`` for the three override kinds; returns ``active.sum()``."""
    n_active = 0
    for b in range(active.size):
        if active[b]:
            n_active += 1
            c0[b] += f0[b]
            c1[b] += f1[b]
            c2[b] += f2[b]
    return n_active


def run_mission(mission: Mission, controller: Controller,
                steps: int | None = None) -> EpisodeResults:
    """Run ``mission`` with ``controller`` to the end (or ``steps`` control steps)."""
    horizon = mission.cfg.steps_per_episode if steps is None else int(steps)
    obs, g = mission.reset()
    controller.reset(mission)
    for _ in range(horizon):
        action = controller.act(obs, g, mission)
        obs, g, done, _ = mission.step(action)
        if done.all():
            break
    return mission.results()


__all__ = ["EpisodeResults", "MATCH_RADIUS", "Mission", "Scan", "run_mission"]
