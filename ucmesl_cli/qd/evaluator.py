"""Evaluating genomes (and pilot random policies) on batches of rescue episodes.

Built on the general chunked runner of :mod:`ucmesl_cli.mission.runner`: an
iteration's episodes are cut into chunks of ``compute.chunk`` episodes, each run on
``compute.batch`` slots that take the next pending episode as soon as one ends. Every episode
draws from streams seeded by (run seed, iteration, its index) alone, and the layout depends on
the config only, so serial, process and Ray backends and any worker count give the same
numbers.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ucmesl_cli import seeds
from ucmesl_cli.config import Config
from ucmesl_cli.mission.controllers import ControllerSpec
from ucmesl_cli.mission.metrics import descriptor_ranges
from ucmesl_cli.mission.runner import (
    MissionChunk,
    ScenarioSet,
    concat,
    make_chunks,
    run_chunks,
    training_scenario_seeds,
    training_world_config,
)
from ucmesl_cli.parallel.executors import Executor
from ucmesl_cli.qd.map_elites import METRIC_NAMES, Evaluation
from ucmesl_cli.sim.batch import STUCK
from ucmesl_cli.skills.genome import Genome

PILOT_STREAM = seeds.PILOT
"""Stream of the pilot episodes' seeds (never an evolution iteration)."""

__all__ = ["GenomeEvaluator", "PILOT_STREAM", "pilot_descriptors", "scenario_seeds",
           "skill_episode_config",
           "training_world_config"]


def full_batches(cfg: Config) -> dict[str, int]:
    """``make_chunks`` options that keep every batch full: chunks of ``compute.chunk``
    episodes (at least a batch) on ``compute.batch`` slots, a finished episode's slot taking
    the chunk's next pending episode. The layout comes from the config alone, never from the
    backend or the number of workers."""
    return {"chunk_size": max(cfg.compute.batch, cfg.compute.chunk), "slots": cfg.compute.batch}


def skill_episode_config(cfg: Config) -> Config:
    """The config a genome's (and the pilot's) episodes run with: ``cfg`` with its episode
    length set to ``map_elites.episode_t_max`` when that is > 0, else ``cfg`` itself."""
    t_max = cfg.map_elites.episode_t_max
    if t_max <= 0 or t_max == cfg.episode.t_max:
        return cfg
    return dataclasses.replace(cfg, episode=dataclasses.replace(cfg.episode, t_max=t_max))


def scenario_seeds(cfg: Config, seed: int, iteration: int, count: int,
                   base: int | None = None) -> list[int]:
    """``count`` scenario seeds of an iteration inside the training range (App. A.6)."""
    return training_scenario_seeds(cfg, seed, iteration, count, base)


class GenomeEvaluator:
    """Alg. 1 lines 10-13: every offspring on the same E episodes of its iteration.

    Args:
        cfg: resolved config.
        seed: run seed.
        ranges: (3, 2) descriptor p1/p99 used for normalisation.
        executor: where chunks run.
    """

    def __init__(self, cfg: Config, *, seed: int, ranges: np.ndarray,
                 executor: Executor) -> None:
        self.cfg = skill_episode_config(cfg)
        self.cfg_json = self.cfg.to_json()
        self.seed = int(seed)
        self.ranges = np.asarray(ranges, dtype=np.float64)
        self.executor = executor

    def chunks(self, genomes: list[Genome], iteration: int) -> list[MissionChunk]:
        """The iteration's work, genome-major (row ``g * E + e``), cut into batches."""
        cfg = self.cfg
        e = cfg.map_elites.episodes_per_eval
        scenarios = ScenarioSet.for_training(cfg, self.seed, iteration, e)
        rows_g = np.repeat(np.arange(len(genomes)), e)
        rows_e = np.tile(np.arange(e), len(genomes))
        spec = ControllerSpec(kind="skills", genomes=list(genomes), rows=rows_g)
        return make_chunks(cfg, scenarios.take(rows_e), spec, seed=self.seed, stream=iteration,
                           cfg_json=self.cfg_json, ranges=self.ranges,
                           safety=cfg.safety.in_evolution,
                           **full_batches(cfg))

    def __call__(self, genomes: list[Genome], iteration: int) -> Evaluation:
        results = run_chunks(self.executor, self.chunks(genomes, iteration))
        per = concat(results)
        e = self.cfg.map_elites.episodes_per_eval
        n = len(genomes)

        def mean(key: str) -> np.ndarray:
            # Rows are genome-major: genome g's E episodes are rows g*E .. g*E + E - 1.
            return per[key].reshape(n, e).mean(axis=1)

        ttfv = per["ttfv"].reshape(n, e)
        found = np.isfinite(ttfv)
        ttfv_mean = np.where(found.any(axis=1),
                             np.where(found, ttfv, 0.0).sum(axis=1) / np.maximum(
                                 found.sum(axis=1), 1), np.nan)
        metrics = {
            "S_victim": mean("S_victim"), "S_coverage": mean("S_coverage"),
            "S_energy": mean("S_energy"), "S_collision": mean("S_collision"),
            "rho_raw": mean("rho"), "eta_raw": mean("eta"), "kappa_raw": mean("kappa"),
            "victims": mean("victims"), "collisions": mean("collisions"),
            "near_misses": mean("near_misses"), "steps": mean("steps"), "ttfv": ttfv_mean,
            "mean_speed": mean("mean_speed"),
            "stuck_rate": (per["termination"] == STUCK).astype(np.float64).reshape(n, e).mean(
                axis=1),
        }
        assert set(metrics) == set(METRIC_NAMES)
        descriptors = np.clip(np.column_stack(
            [mean("rho_norm"), mean("eta_norm"), mean("kappa_norm")]), 0.0, 1.0)
        return Evaluation(descriptors=descriptors, quality=mean("Q"), metrics=metrics,
                          robot_steps=int(sum(r["robot_steps"] for r in results)))


def pilot_descriptors(cfg: Config, *, seed: int, episodes: int,
                      executor: Executor, progress=None) -> np.ndarray:
    """Raw (rho, eta, kappa) of ``episodes`` uniform-random-policy episodes (App. A.1).

    The pilot runs under the same conditions as evolution (training scenarios of their own,
    the safety layer as ``cfg.safety.in_evolution`` says).

    Returns:
        (episodes, 3) raw descriptors.
    """
    cfg = skill_episode_config(cfg)
    scenarios = ScenarioSet.for_training(cfg, seed, PILOT_STREAM, episodes)
    chunks = make_chunks(cfg, scenarios, ControllerSpec(kind="random"), seed=seed,
                         stream=PILOT_STREAM, ranges=descriptor_ranges(cfg.descriptor),
                         safety=cfg.safety.in_evolution,
                         **full_batches(cfg))
    per = concat(run_chunks(executor, chunks, progress=progress))
    return np.column_stack([per["rho"], per["eta"], per["kappa"]])
