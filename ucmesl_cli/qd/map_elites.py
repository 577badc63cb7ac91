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
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.qd.archive import SkillArchive
from ucmesl_cli.qd.es_emitter import WeightEmitters
from ucmesl_cli.skills.genome import Genome
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.variation import minimal_genome, reproduce
from ucmesl_cli.storage.archive_file import HISTORY_COLUMNS, Archive, empty_history
from ucmesl_cli.storage.elites import Elite, EliteGrid

METRIC_NAMES = ("S_victim", "S_coverage", "S_energy", "S_collision", "rho_raw", "eta_raw",
                "kappa_raw", "victims", "collisions", "near_misses", "steps", "ttfv", "mean_speed",
                "stuck_rate")
"""Per-metric episode means an evaluator gives for every genome (``stuck_rate``: the share of
its episodes the stuck rule ended)."""

LOOP_METRICS = ("episodes", "generation")
"""Per-elite values the loop keeps: episodes its means are over (E, more once re-evaluated)
and its generation (0 for a random genome, a parent's + 1 for a child; the larger parent's
after crossover)."""

ARCHIVE_METRICS = METRIC_NAMES + LOOP_METRICS
"""Every metric stored beside Q for an elite of a run's archive."""

EXTRA_HISTORY = ("accepted", "reevaluated", "mean_episodes", "mean_generation",
                 "mean_hidden", "mean_connections")
"""History columns logged beside ``HISTORY_COLUMNS``: offspring the archive took this
iteration, elites re-evaluated, and the archive's mean episodes per elite, generation, hidden
nodes and enabled connections."""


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
    population_generation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Generation of each population member (0 for the random initial genomes)."""
    history: dict[str, np.ndarray] = field(default_factory=empty_history)
    """QD history columns."""
    evaluations: int = 0
    """Genome evaluations so far."""
    robot_steps: int = 0
    """Robot-steps simulated so far."""
    wall_time: float = 0.0
    """Seconds spent in the loop so far (over every resumed part)."""
    es_state: dict[str, Any] | None = None
    """The CMA-ME emitters' state (``map_elites.emitter = "cma-me"``), else None."""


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
                 mode: str = "map-elites", archive: EliteGrid | Archive | None = None,
                 state: LoopState | None = None) -> None:
        if mode not in ("map-elites", "single"):
            raise ValueError(f"unknown mode {mode!r}; choose map-elites or single")
        self.cfg = cfg
        self.evaluator = evaluator
        self.mode = mode
        self.n_in = n_in
        if archive is not None and not isinstance(archive, SkillArchive):
            archive = SkillArchive.of(archive)  # a loaded archive file's elites
        self.archive = archive or SkillArchive.from_config(cfg, ARCHIVE_METRICS)
        missing = set(ARCHIVE_METRICS) - set(self.archive.metric_names)
        if missing:
            raise UcmeslError(f"the archive lacks the loop's metric(s) "
                              f"{', '.join(sorted(missing))}: it was written by an older "
                              "ucmesl and cannot be resumed; start a new run")
        if state is None:
            state = LoopState(rng=seeds.generator(seed, seeds.EVOLUTION))
            state.tracker = InnovationTracker(n_in, 2)
            state.population = [
                minimal_genome(n_in, 2, state.tracker, state.rng, cfg.neat.init_weight_std,
                               cfg.neat.init_connection_fraction)
                for _ in range(cfg.neat.population)]
            state.population_q = np.full(len(state.population), -np.inf)
            state.population_generation = np.zeros(len(state.population))
        self.state = state
        self.es: WeightEmitters | None = None
        if mode == "map-elites" and cfg.map_elites.emitter == "cma-me":
            # The fixed topology: App. A.4's minimal genome, fully connected (its weights are
            # the emitters' to choose; the throw-away generator leaves the loop's untouched).
            template = minimal_genome(n_in, 2, state.tracker, np.random.default_rng(0),
                                      cfg.neat.init_weight_std, 1.0)
            self.es = WeightEmitters(cfg, self.archive, template,
                                     seeds.sequence(seed, seeds.CMA_ME))
            if state.es_state is not None:
                self.es.load_state(state.es_state)
        elif state.es_state is not None:
            raise UcmeslError("the archive was evolved with map_elites.emitter = cma-me; "
                              "resume it with the same setting")

    # ---------------------------------------------------------------- one iteration
    def _parents(self) -> tuple[list[Genome], np.ndarray, np.ndarray]:
        """Parent genomes, their Q and their generations."""
        s = self.state
        if self.mode == "single" or self.archive.empty:
            q = np.where(np.isfinite(s.population_q), s.population_q, 0.0)
            return s.population, q, s.population_generation
        # Alg. 1 line 7 (uniform) or Sec. 5.3 (quality-proportional): both over filled cells.
        elites = list(self.archive.elites())
        return ([e.genome for e in elites], np.array([e.quality for e in elites]),
                np.array([e.metrics["generation"] for e in elites]))

    def _revisits(self) -> list[Elite]:
        """The elites to evaluate again this iteration: ``map_elites.reevaluations`` of them,
        those with the fewest episodes first and, among those, the highest Q first (the
        elites a selector would run, and the likeliest to owe their Q to luck); remaining ties
        go to the lower cell."""
        r = self.cfg.map_elites.reevaluations
        if r <= 0 or self.mode == "single" or self.archive.empty:
            return []
        elites = list(self.archive.elites())
        episodes = np.array([e.metrics["episodes"] for e in elites])
        quality = np.array([e.quality for e in elites])
        order = np.lexsort((-quality, episodes))[:r]
        return [elites[i] for i in np.sort(order)]

    def step(self) -> dict[str, Any]:
        """Run one iteration; returns its summary."""
        cfg, s = self.cfg, self.state
        t0 = time.perf_counter()
        parents, parent_q, parent_gen = self._parents()
        # Alg. 1 line 5 samples the initial population uniformly; afterwards parents come
        # uniformly (Alg. 1 line 7) or by softmax(Q / tau) (Sec. 5.3), as configured.
        seeding = self.mode == "map-elites" and self.archive.empty
        by_quality = cfg.map_elites.parent_selection == "quality" and not seeding
        temperature = cfg.map_elites.temperature if by_quality else None
        if self.es is not None:
            offspring, generation = self.es.ask()
        else:
            lineage: list[tuple[int, int]] = []
            offspring = reproduce(parents, parent_q, cfg.neat.population, cfg.neat, s.tracker,
                                  s.rng, temperature=temperature, lineage=lineage)
            generation = np.array([1.0 + max(parent_gen[i], parent_gen[j])
                                   for i, j in lineage])
        revisit = self._revisits()
        # Offspring and re-evaluated elites run on the same E episodes of the iteration
        # (common random worlds), so they are compared on equal terms.
        ev = self.evaluator(offspring + [e.genome for e in revisit], s.iteration)
        n = len(offspring)
        e = float(cfg.map_elites.episodes_per_eval)
        if revisit:
            self._reevaluate(revisit, ev, n, e)
        metrics = {k: v[:n] for k, v in ev.metrics.items()}
        metrics["episodes"] = np.full(n, e)
        metrics["generation"] = generation
        status = self.archive.add(offspring, ev.descriptors[:n], ev.quality[:n], metrics)
        if self.es is not None:
            self.es.tell(ev.quality[:n], ev.descriptors[:n], status,
                         self.archive.last_add_value)
        if self.mode == "single":
            self._select_single(offspring, ev.quality[:n], generation)
        s.iteration += 1
        s.evaluations += len(offspring) + len(revisit)
        s.robot_steps += ev.robot_steps
        s.wall_time += time.perf_counter() - t0
        summary = self.summary()
        summary["accepted"] = int(np.count_nonzero(status))
        summary["reevaluated"] = len(revisit)
        if s.iteration % cfg.map_elites.log_every == 0 or s.iteration == 1:
            self._log(summary)
        return summary

    def _reevaluate(self, revisit: list[Elite], ev: Evaluation, first: int,
                    episodes: float) -> None:
        """Fold a new evaluation of each revisited elite into its running means.

        Q, the descriptor and every metric become the episode-weighted mean of the old
        estimate (over its ``episodes``) and the new one (over E); an elite whose mean
        descriptor has left its cell moves and competes in its new cell
        (:meth:`SkillArchive.update`). Re-evaluation after Justesen et al. (2019) and Flageat
        & Cully (2020): a lucky first evaluation does not keep its cell for ever.
        """
        n = len(revisit)
        old = np.array([el.metrics["episodes"] for el in revisit])
        w_old = old / (old + episodes)
        w_new = 1.0 - w_old

        def fold(before: np.ndarray, after: np.ndarray) -> np.ndarray:
            mixed = w_old * before + w_new * after
            # ttfv is NaN where no victim was found: the other estimate stands alone.
            return np.where(np.isnan(before), after, np.where(np.isnan(after), before, mixed))

        rows = slice(first, first + n)
        metrics = {}
        for name in METRIC_NAMES:
            metrics[name] = fold(np.array([el.metrics[name] for el in revisit]),
                                 ev.metrics[name][rows])
        metrics["episodes"] = old + episodes
        metrics["generation"] = np.array([el.metrics["generation"] for el in revisit])
        descriptors = np.clip(
            w_old[:, None] * np.array([el.descriptor for el in revisit])
            + w_new[:, None] * ev.descriptors[rows], 0.0, 1.0)
        quality = w_old * np.array([el.quality for el in revisit]) + w_new * ev.quality[rows]
        self.archive.update([el.index for el in revisit], [el.genome for el in revisit],
                            descriptors, quality, metrics)

    def _select_single(self, offspring: list[Genome], q: np.ndarray,
                       generation: np.ndarray) -> None:
        """(mu + lambda) truncation: keep the N_p best of population and offspring by Q."""
        s = self.state
        pool = s.population + offspring
        pool_q = np.concatenate([s.population_q, q])
        pool_gen = np.concatenate([s.population_generation, generation])
        order = np.argsort(-pool_q, kind="stable")[: self.cfg.neat.population]
        s.population = [pool[i] for i in order]
        s.population_q = pool_q[order]
        s.population_generation = pool_gen[order]

    def summary(self) -> dict[str, Any]:
        """Iteration, coverage, QD-score, max/mean Q, evaluations, robot-steps, wall time."""
        s = self.state
        # One ordered read of the archive serves every figure (Q in cell order, so the
        # QD-score is the same float as SkillArchive.qd_score()).
        arrays = self.archive.as_arrays() if len(self.archive) else None
        q = arrays["quality"] if arrays is not None else np.zeros(0)
        extra = {"accepted": 0, "reevaluated": 0, "mean_episodes": float("nan"),
                 "mean_generation": float("nan"), "mean_hidden": float("nan"),
                 "mean_connections": float("nan")}
        if arrays is not None:
            extra["mean_episodes"] = float(arrays["metrics"]["episodes"].mean())
            extra["mean_generation"] = float(arrays["metrics"]["generation"].mean())
            extra["mean_hidden"] = float(np.mean([g.n_hidden for g in arrays["genomes"]]))
            extra["mean_connections"] = float(np.mean([g.n_enabled
                                                       for g in arrays["genomes"]]))
        return {
            "iteration": s.iteration,
            "coverage": self.archive.coverage(),
            "qd_score": float(np.sum(q)),
            "max_q": float(q.max()) if len(q) else float("nan"),
            "mean_q": float(q.mean()) if len(q) else float("nan"),
            "filled": len(self.archive),
            "evaluations": s.evaluations,
            "robot_steps": s.robot_steps,
            "wall_time": s.wall_time,
            **extra,
        }

    def _log(self, summary: dict[str, Any]) -> None:
        h = self.state.history
        if len(h["iteration"]) and h["iteration"][-1] == summary["iteration"]:
            return
        rows = len(h["iteration"])
        for col in EXTRA_HISTORY:
            if col not in h:  # a history begun before the column existed
                h[col] = np.full(rows, np.nan)
        for col in (*HISTORY_COLUMNS, *EXTRA_HISTORY):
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
            "population_generation": [float(x) for x in s.population_generation],
            "evaluations": int(s.evaluations),
            "robot_steps": int(s.robot_steps),
            "wall_time": float(s.wall_time),
            "mode": self.mode,
            **({"es_state": self.es.state()} if self.es is not None else {}),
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
            population_generation=np.array(loop_state.get("population_generation",
                                                          [0.0] * len(pop)), dtype=np.float64),
            history={k: np.asarray(v) for k, v in history.items()},
            evaluations=int(loop_state.get("evaluations", 0)),
            robot_steps=int(loop_state.get("robot_steps", 0)),
            wall_time=float(loop_state.get("wall_time", 0.0)),
            es_state=loop_state.get("es_state"))
