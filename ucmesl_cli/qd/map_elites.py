"""The MAP-Elites loop of Algorithm 1 (and the single-policy NEAT baseline of Sec. 7.4).

One iteration: choose parents (the initial population while the archive is empty, then the
filled cells), make N_p offspring by NEAT variation, evaluate each on E episodes, and offer
them to the archive. The loop's whole state (archive, population, innovation tracker, random
generator, history) is checkpointed so that a resumed run ends with the same archive as one
that was never interrupted.

``mode="single"`` is the single-policy baseline: the same genomes and evaluation, but one
population that keeps the N_p best genomes by Q, parents drawn from it alone (no diversity).
It is stored in the same archive format: the grid records every evaluated genome by its
descriptor as usual, and the population, best first, is in the loop state.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ucmesl_cli import seeds
from ucmesl_cli.config import Config
from ucmesl_cli.qd.archive import SkillArchive
from ucmesl_cli.skills.genome import Genome
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.variation import minimal_genome, reproduce
from ucmesl_cli.storage.archive_file import HISTORY_COLUMNS, empty_history

METRIC_NAMES = ("S_victim", "S_coverage", "S_energy", "S_collision", "rho_raw", "eta_raw",
                "kappa_raw", "victims", "collisions", "near_misses", "steps", "ttfv", "mean_speed")
"""Per-metric episode means stored beside Q for every elite."""


@dataclass
class Evaluation:
    """What evaluating N genomes on E episodes gives."""

    descriptors: np.ndarray
    """(N, 3) normalised descriptors (mean over episodes)."""
    quality: np.ndarray
    """(N,) Q (mean over episodes)."""
    metrics: dict[str, np.ndarray]
    """Every METRIC_NAMES entry as an (N,) mean."""
    robot_steps: int
    """Simulated control steps, summed over all episodes."""


class Evaluator(Protocol):
    """Evaluates genomes for one iteration (deterministic given cfg, seed and iteration)."""

    def __call__(self, genomes: list[Genome], iteration: int) -> Evaluation: ...


@dataclass
class LoopState:
    """The resumable state of a run."""

    iteration: int = 0
    """Iterations completed."""
    rng: np.random.Generator = field(default_factory=np.random.default_rng)
    """The loop's only source of variation randomness."""
    tracker: InnovationTracker | None = None
    """Global innovation numbers."""
    population: list[Genome] = field(default_factory=list)
    """Initial population (map-elites) or current population (single)."""
    population_q: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Q of the population (single mode; -inf where never evaluated)."""
    history: dict[str, np.ndarray] = field(default_factory=empty_history)
    """QD history columns."""
    evaluations: int = 0
    """Genome evaluations so far."""
    robot_steps: int = 0
    """Robot-steps simulated so far."""
    wall_time: float = 0.0
    """Seconds spent in the loop so far (over every resumed part)."""


class MapElites:
    """Algorithm 1 over an Evaluator.

    Args:
        cfg: resolved config (``neat``, ``map_elites``, ``descriptor``).
        evaluator: evaluates a list of genomes for an iteration.
        n_in: observation size.
        seed: run seed.
        mode: ``"map-elites"`` or ``"single"``.
        archive: a loaded archive to continue (with ``state``), else a new one.
        state: a loaded loop state to continue.
    """

    def __init__(self, cfg: Config, evaluator: Evaluator, *, n_in: int, seed: int,
                 mode: str = "map-elites", archive: SkillArchive | None = None,
                 state: LoopState | None = None) -> None:
        if mode not in ("map-elites", "single"):
            raise ValueError(f"unknown mode {mode!r}; choose map-elites or single")
        self.cfg = cfg
        self.evaluator = evaluator
        self.mode = mode
        self.n_in = n_in
        self.archive = archive or SkillArchive.from_config(cfg, METRIC_NAMES)
        if state is None:
            state = LoopState(rng=seeds.generator(seed, seeds.EVOLUTION))
            state.tracker = InnovationTracker(n_in, 2)
            state.population = [
                minimal_genome(n_in, 2, state.tracker, state.rng, cfg.neat.init_weight_std)
                for _ in range(cfg.neat.population)]
            state.population_q = np.full(len(state.population), -np.inf)
        self.state = state

    # ---------------------------------------------------------------- one iteration
    def _parents(self) -> tuple[list[Genome], np.ndarray]:
        s = self.state
        if self.mode == "single" or self.archive.empty:
            q = np.where(np.isfinite(s.population_q), s.population_q, 0.0)
            return s.population, q
        # Alg. 1 line 7 (uniform) or Sec. 5.3 (quality-proportional): both over filled cells.
        elites = list(self.archive.elites())
        return [e.genome for e in elites], np.array([e.quality for e in elites])

    def step(self) -> dict[str, Any]:
        """Run one iteration; returns its summary."""
        cfg, s = self.cfg, self.state
        t0 = time.perf_counter()
        parents, parent_q = self._parents()
        # Alg. 1 line 5 samples the initial population uniformly; afterwards parents come
        # uniformly (Alg. 1 line 7) or by softmax(Q / tau) (Sec. 5.3), as configured.
        seeding = self.mode == "map-elites" and self.archive.empty
        by_quality = cfg.map_elites.parent_selection == "quality" and not seeding
        temperature = cfg.map_elites.temperature if by_quality else None
        offspring = reproduce(parents, parent_q, cfg.neat.population, cfg.neat, s.tracker,
                              s.rng, temperature=temperature)
        ev = self.evaluator(offspring, s.iteration)
        self.archive.add(offspring, ev.descriptors, ev.quality, ev.metrics)
        if self.mode == "single":
            self._select_single(offspring, ev.quality)
        s.iteration += 1
        s.evaluations += len(offspring)
        s.robot_steps += ev.robot_steps
        s.wall_time += time.perf_counter() - t0
        summary = self.summary()
        if s.iteration % cfg.map_elites.log_every == 0 or s.iteration == 1:
            self._log(summary)
        return summary

    def _select_single(self, offspring: list[Genome], q: np.ndarray) -> None:
        """(mu + lambda) truncation: keep the N_p best of population and offspring by Q."""
        s = self.state
        pool = s.population + offspring
        pool_q = np.concatenate([s.population_q, q])
        order = np.argsort(-pool_q, kind="stable")[: self.cfg.neat.population]
        s.population = [pool[i] for i in order]
        s.population_q = pool_q[order]

    def summary(self) -> dict[str, Any]:
        """Iteration, coverage, QD-score, max/mean Q, evaluations, robot-steps, wall time."""
        s = self.state
        q = self.archive.qualities()
        return {
            "iteration": s.iteration,
            "coverage": self.archive.coverage(),
            "qd_score": self.archive.qd_score(),
            "max_q": float(q.max()) if len(q) else float("nan"),
            "mean_q": float(q.mean()) if len(q) else float("nan"),
            "filled": len(self.archive),
            "evaluations": s.evaluations,
            "robot_steps": s.robot_steps,
            "wall_time": s.wall_time,
        }

    def _log(self, summary: dict[str, Any]) -> None:
        h = self.state.history
        if len(h["iteration"]) and h["iteration"][-1] == summary["iteration"]:
            return
        for col in HISTORY_COLUMNS:
            h[col] = np.append(h[col], summary[col])

    # ---------------------------------------------------------------- the run
    def run(self, until: int, *, on_iteration: Callable[[dict[str, Any]], None] | None = None,
            checkpoint: Callable[[MapElites], None] | None = None, checkpoint_every: int = 0,
            should_stop: Callable[[], bool] | None = None) -> dict[str, Any]:
        """Iterate until ``until`` iterations are complete (a total, not a count to add).

        Args:
            until: total iterations of the run.
            on_iteration: called with each iteration's summary (progress display).
            checkpoint: called with the loop every ``checkpoint_every`` iterations, at the
                end, and when ``should_stop`` turns true.
            checkpoint_every: 0 disables periodic checkpoints.
            should_stop: polled between iterations (signal handling).

        Returns:
            The last summary.
        """
        summary = self.summary()
        while self.state.iteration < until:
            summary = self.step()
            if on_iteration is not None:
                on_iteration(summary)
            if should_stop is not None and should_stop():
                if checkpoint is not None:
                    checkpoint(self)
                return summary
            periodic = checkpoint_every and self.state.iteration % checkpoint_every == 0
            if checkpoint is not None and periodic and self.state.iteration < until:
                checkpoint(self)
        self._log(summary)
        if checkpoint is not None:
            checkpoint(self)
        return summary

    # ---------------------------------------------------------------- persistence
    def loop_state(self) -> dict[str, Any]:
        """The state for ``save_archive``'s ``loop_state`` (JSON- and table-ready)."""
        s = self.state
        return {
            "iteration": int(s.iteration),
            "rng_state": s.rng.bit_generator.state,
            "innovation": s.tracker.state(),
            "population": list(s.population),
            # JSON has no infinities: never-evaluated genomes are stored as null.
            "population_q": [float(x) if np.isfinite(x) else None for x in s.population_q],
            "evaluations": int(s.evaluations),
            "robot_steps": int(s.robot_steps),
            "wall_time": float(s.wall_time),
            "mode": self.mode,
        }

    @staticmethod
    def state_from(loop_state: dict[str, Any], history: dict[str, np.ndarray]) -> LoopState:
        """Rebuild a LoopState from a loaded archive's ``loop_state`` and ``history``."""
        rng = np.random.default_rng()
        rng.bit_generator.state = loop_state["rng_state"]
        pop = list(loop_state.get("population") or [])
        q = np.array([-np.inf if x is None else float(x)
                      for x in loop_state.get("population_q", [None] * len(pop))])
        return LoopState(
            iteration=int(loop_state["iteration"]), rng=rng,
            tracker=InnovationTracker.from_state(loop_state["innovation"]),
            population=pop, population_q=q,
            history={k: np.asarray(v) for k, v in history.items()},
            evaluations=int(loop_state.get("evaluations", 0)),
            robot_steps=int(loop_state.get("robot_steps", 0)),
            wall_time=float(loop_state.get("wall_time", 0.0)))
